import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
import torch

from daqn.camera import play
from daqn.camera.__main__ import main as camera
from daqn.data import imageset, synthetic
from daqn.data.classes import HANDS
from daqn.data.photos import square_rgb
from daqn.nets import QNetwork
from daqn.policy.files import save_policy
from tests.conftest import CEILING, make_cfg


def read_frames(path):
    capture, frames = cv2.VideoCapture(str(path)), []
    while (frame := capture.read())[0]:
        frames.append(cv2.cvtColor(frame[1], cv2.COLOR_BGR2RGB))
    return frames


def write_video(path, frames):
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (w, h))
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def test_capture_from_a_video_file_fills_the_class_folders(tmp_path, capsys):
    frames, _ = synthetic.generate(12, 80, seed=0, workers=1)
    video = write_video(tmp_path / "camera.avi", list(frames))
    counts = camera(
        [
            "capture",
            "--source",
            str(video),
            "--out",
            str(tmp_path / "photos"),
            "--per-class",
            "3",
            "--countdown",
            "0",
            "--interval",
            "0",
        ]
    )
    assert counts == {"rock": 3, "paper": 3, "scissors": 3, "background": 3}
    assert "scissors: 3 image(s)" in capsys.readouterr().out
    cfg = make_cfg("env=rps", f"env.images.path={tmp_path / 'photos'}", f"env.images.cache={tmp_path / 'cache'}")
    loaded = imageset.load(cfg.env.images, 36)  # what capture writes is what the folder loader reads
    assert np.bincount(loaded.labels).tolist() == [3, 3, 3, 3]


def test_play_prints_a_hand_and_latency_per_frame_and_saves_the_overlay(tmp_path, capsys):
    network = make_cfg("env=rps").env.network
    qnet = QNetwork(network, (36, 36, 3), 3)
    model = save_policy(qnet, network, tmp_path / "qnetwork.pt")
    frames, _ = synthetic.generate(5, 90, seed=1, workers=1)
    video = write_video(tmp_path / "live.avi", list(frames))
    out = tmp_path / "played.avi"
    decisions = camera(["play", "--model", str(model), "--source", str(video), "--save", str(out)])
    qnet.eval()
    expected = [
        HANDS[int(qnet(torch.from_numpy(square_rgb(cv2.cvtColor(f, cv2.COLOR_RGB2BGR), 36))[None]).argmax())]
        for f in read_frames(video)
    ]
    assert [hand for hand, _ in decisions] == expected  # the policy's own choice on each frame
    printed = capsys.readouterr().out
    assert "frame 5: robot plays" in printed and "median decision latency" in printed
    assert cv2.VideoCapture(str(out)).read()[0]


def test_play_latency_times_the_decision(tmp_path, monkeypatch):
    class Slow(torch.nn.Module):
        obs_shape = (36, 36, 3)

        def forward(self, obs):
            time.sleep(0.02)
            return torch.tensor([[0.0, 1.0, 0.0]])

    monkeypatch.setattr(play, "fetch_policy", lambda model, uri: Slow())
    frames, _ = synthetic.generate(3, 40, seed=2, workers=1)
    decisions = camera(["play", "--model", "any", "--source", str(write_video(tmp_path / "v.avi", list(frames)))])
    assert [hand for hand, _ in decisions] == ["paper"] * 3
    assert all(20 <= ms < 1000 for _, ms in decisions)  # the 20 ms decision is in the measured time


@pytest.mark.integration
def test_sheet_command_writes_a_png(tmp_path):
    path = tmp_path / "sheet.png"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "daqn.commands.sheet",
            f"sheet.out={path}",
            "sheet.per_class=2",
            "env.image_size=36",
            "env.images.count=40",
            "env.images.workers=1",
            f"env.images.cache={tmp_path / 'cache'}",
            f"hydra.run.dir={tmp_path / 'hydra'}",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=CEILING,
    )
    assert done.returncode == 0, done.stderr
    assert f"contact sheet written to {path}" in done.stdout
    picture = cv2.imread(str(path))
    assert picture.shape == (4 * 36, 90 + 2 * 36, 3)


def test_play_takes_the_runs_and_models_uris_of_a_logged_policy(store, tmp_path):
    import mlflow

    from daqn.policy import mlflow_model as models

    network = make_cfg("env=rps").env.network
    qnet = QNetwork(network, (36, 36, 3), 3).eval()
    client = mlflow.MlflowClient(store)
    experiment_id = client.create_experiment(f"camera-{time.time_ns()}")
    run_id = client.create_run(experiment_id).info.run_id
    frames, _ = synthetic.generate(4, 36, seed=2, workers=1)
    weights = save_policy(qnet, network, tmp_path / "qnetwork.pt")
    model_uri = models.log_policy(
        store, experiment_id, run_id, qnet, np.asarray(frames[:2]), list(HANDS), "dqn-seed0", 0, weights
    )
    video = write_video(tmp_path / "live.avi", list(frames))
    expected = [HANDS[int(qnet(torch.from_numpy(square_rgb(cv2.cvtColor(f, cv2.COLOR_RGB2BGR), 36))[None]).argmax())]
                for f in read_frames(video)]  # fmt: skip
    for uri in (f"runs:/{run_id}/dqn-seed0", model_uri):
        decisions = camera(["play", "--model", uri, "--source", str(video), "--tracking-uri", store])
        assert [hand for hand, _ in decisions] == expected
    # a folder of photos is a source too, read in name order; the overlay fits a 36-px frame
    photos = tmp_path / "photos"
    photos.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(photos / f"{i:02d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    (photos / "notes.txt").write_text("not a photo")
    saved = tmp_path / "played.avi"
    decisions = camera(["play", "--model", model_uri, "--source", str(photos), "--tracking-uri", store, "--save", str(saved)])
    from_folder = [HANDS[int(qnet(torch.from_numpy(square_rgb(cv2.imread(str(p)), 36))[None]).argmax())]
                   for p in sorted(photos.glob("*.png"))]  # fmt: skip
    assert [hand for hand, _ in decisions] == from_folder and saved.is_file()


def test_the_play_overlay_fits_a_small_frame():
    from daqn.camera.play import overlay

    frame = np.zeros((120, 120, 3), np.uint8)
    overlay(frame, "scissors 12.3 ms")
    green = np.flatnonzero(frame[:, :, 1].max(axis=0))
    assert green.size and green.max() < 120 - 2  # the text ends inside the frame, not cut at its edge
