"""The robot's camera side of the game.

python -m daqn.camera capture --source 0 --out photos/     labelled photos into rock/ paper/ scissors/ background/
python -m daqn.camera play --model RUN_ID --source 0        a trained policy picks its hand for every live frame

A source is a camera index, a video file or a stream URL (anything cv2.VideoCapture opens).
"""

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from daqn import nets
from daqn.data.images import CLASSES, HANDS, square_rgb
from daqn.nets import QNetwork


def open_source(source: str) -> cv2.VideoCapture:
    capture = cv2.VideoCapture(int(source) if source.isdigit() else source)
    if not capture.isOpened():
        raise SystemExit(f"cannot open video source {source!r} (a camera index, a video file or a stream URL)")
    return capture


def capture(args: argparse.Namespace) -> dict[str, int]:
    """Grab `per_class` frames for each class in turn, after a countdown, into OUT/<class>/."""
    source = open_source(args.source)
    counts = {}
    for name in args.classes:
        folder = Path(args.out) / name
        folder.mkdir(parents=True, exist_ok=True)
        for remaining in range(args.countdown, 0, -1):
            print(f"{name}: starting in {remaining}…", flush=True)
            time.sleep(1)
        saved = len(list(folder.glob("*.png")))
        for k in range(args.per_class):
            ok, frame = source.read()
            if not ok:
                raise SystemExit(f"the source ran out of frames after {k} {name} image(s)")
            cv2.imwrite(str(folder / f"{name}-{saved + k:05d}.png"), frame)
            time.sleep(args.interval)
        counts[name] = saved + args.per_class
        print(f"{name}: {counts[name]} image(s) in {folder}", flush=True)
    source.release()
    return counts


def load_policy(model: str, tracking_uri: str | None) -> QNetwork:
    """A Q-network from a qnetwork.pt file or from the `qnetwork.pt` artifact of an MLflow run."""
    path = Path(model)
    if not path.is_file():
        import mlflow

        from daqn.tracking import tracking_uri as resolve_uri

        path = Path(mlflow.artifacts.download_artifacts(run_id=model, artifact_path="qnetwork.pt",
                                                        tracking_uri=resolve_uri(tracking_uri)))
    return nets.load_policy(path)


@torch.no_grad()
def play(args: argparse.Namespace) -> list[tuple[str, float]]:
    """For every frame: the chosen hand and the decision latency; optionally an annotated video."""
    qnet = load_policy(args.model, args.tracking_uri)
    size = qnet.obs_shape[0]
    source = open_source(args.source)
    writer, decisions = None, []
    while args.max_frames is None or len(decisions) < args.max_frames:
        ok, frame = source.read()
        if not ok:
            break
        start = time.perf_counter()
        obs = torch.from_numpy(square_rgb(frame, size)).unsqueeze(0)
        hand = HANDS[int(qnet(obs).argmax(dim=1))]
        latency_ms = (time.perf_counter() - start) * 1000
        decisions.append((hand, latency_ms))
        print(f"frame {len(decisions)}: robot plays {hand} ({latency_ms:.2f} ms)", flush=True)
        if args.save:
            cv2.putText(frame, f"{hand} {latency_ms:.1f} ms", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 255, 0), 2)
            if writer is None:
                h, w = frame.shape[:2]
                writer = cv2.VideoWriter(args.save, cv2.VideoWriter_fourcc(*"MJPG"), 10, (w, h))
            writer.write(frame)
    source.release()
    if writer is not None:
        writer.release()
    if decisions:
        latencies = np.array([d[1] for d in decisions])
        print(f"{len(decisions)} frames, median decision latency {np.median(latencies):.2f} ms", flush=True)
    return decisions


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="python -m daqn.camera", description=__doc__.splitlines()[0])
    commands = top.add_subparsers(dest="command", required=True)
    cap = commands.add_parser("capture", help="take labelled photos into the folder layout env.images.path reads")
    cap.add_argument("--source", default="0", help="camera index, video file or URL (default 0)")
    cap.add_argument("--out", required=True, help="folder to fill with one sub-folder per class")
    cap.add_argument("--classes", nargs="+", default=list(CLASSES), choices=CLASSES)
    cap.add_argument("--per-class", type=int, default=100)
    cap.add_argument("--countdown", type=int, default=3, help="seconds before each class starts")
    cap.add_argument("--interval", type=float, default=0.1, help="seconds between frames")
    cap.set_defaults(run=capture)
    ply = commands.add_parser("play", help="a trained policy picks its hand on live frames")
    ply.add_argument("--model", required=True, help="an MLflow run id (its qnetwork.pt) or a qnetwork.pt file")
    ply.add_argument("--source", default="0")
    ply.add_argument("--tracking-uri", default=None, help="MLflow store of the run (default: $MLFLOW_TRACKING_URI or mlruns/)")
    ply.add_argument("--save", default=None, help="write the frames with the chosen hand overlaid to this .avi")
    ply.add_argument("--max-frames", type=int, default=None)
    ply.set_defaults(run=play)
    return top


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    args.run(args)


if __name__ == "__main__":
    main(sys.argv[1:])
