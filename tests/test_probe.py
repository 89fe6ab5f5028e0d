import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig

from daqn.commands import probe
from daqn.data import synthetic
from tests.conftest import CONF


def test_linear_probe_reads_out_separable_features_and_not_noise():
    rng = np.random.default_rng(0)
    labels = rng.integers(3, size=300)
    informative = torch.from_numpy(np.eye(3)[labels] + rng.normal(0, 0.1, (300, 3)))
    noise = torch.from_numpy(rng.normal(size=(300, 3)))
    assert probe.probe_accuracy(informative[:200], labels[:200], informative[200:], labels[200:]) == 1.0
    assert probe.probe_accuracy(noise[:200], labels[:200], noise[200:], labels[200:]) < 0.6


def test_edge_coherence_is_high_for_an_oriented_edge_and_low_for_noise():
    edge = torch.zeros(1, 3, 5, 5)
    edge[..., :, 3:] = 1.0  # a vertical edge
    noise = torch.from_numpy(np.random.default_rng(0).normal(size=(64, 3, 5, 5)))
    assert probe.edge_coherence(edge) > 0.99
    assert probe.edge_coherence(noise) < 0.5


def test_render_mask_marks_the_hand_and_background_has_none():
    scenes = [synthetic.make_scene(0, k, 48) for k in range(2)]
    rgb, mask = synthetic.render_with_mask(0, 1, 0, 48, scenes)
    assert rgb.shape == (48, 48, 3) and 0.02 < mask.mean() < 0.8
    assert np.array_equal(rgb, synthetic.render(0, 1, 0, 48, scenes))  # the mask does not change the image
    assert not synthetic.render_with_mask(0, 3, 3, 48, scenes)[1].any()


def test_probe_command_measures_every_corpus_and_writes_its_report(tmp_path):
    out = tmp_path / "out"
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            config_name="probe",
            return_hydra_config=True,
            overrides=[
                f"probe.out={out}",
                "probe.corpora=[none,background,mnist]",
                "env.image_size=36",
                "env.images.count=80",
                "env.images.workers=1",
                f"env.images.cache={tmp_path}",
                "autoencoder.epochs=1",
                "pretrain.samples=64",
            ],
        )
        HydraConfig.instance().set_config(cfg)  # what a Hydra app sets before calling its task
        try:
            results = probe.run(cfg)
        finally:
            HydraConfig.instance().cfg = None  # no stale job state for the in-process jobs of later tests
    assert set(results) == {"none", "background", "mnist", "pixels"}
    assert all(0 <= r["probe_acc"] <= 1 and r["recon_mse"] > 0 for k, r in results.items() if k != "pixels")
    assert results["mnist"]["feature_norm"] > 0 and 0 <= results["pixels"]["skin_scene"] <= 1
    assert (out / "filters.png").stat().st_size > 0 and "| mnist |" in (out / "probe.md").read_text()
