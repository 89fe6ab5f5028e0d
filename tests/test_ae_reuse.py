"""Auto-encoder reuse never returns a stale model: everything that changes its weights is in its key."""

import shutil
import uuid

import mlflow
import numpy as np
import pytest

from daqn import envs, pipeline, pretraining
from daqn.corpora import Corpus
from daqn.data import mnist, synthetic
from tests.conftest import ROOT, TINY, make_cfg
from tests.test_rps import SMALL, write_photo


def key(*overrides):
    cfg = make_cfg(*overrides)
    return pretraining.cache_key(cfg, Corpus.of(cfg.pretrain).fingerprint(envs.plugin(cfg.env)))


def test_key_is_stable_and_ignores_only_the_reuse_switch():
    assert key() == key() == key("autoencoder.reuse=false")
    assert key() != key("autoencoder.epochs=3") != key("seed=1")
    assert key() != key("semantics.init=torch")  # the initialisation changes the weights
    assert key() == key("semantics.sampling=uniform")  # DQN-only options do not


def test_key_follows_the_contents_of_a_photo_folder(tmp_path):
    root = tmp_path / "photos"
    for c, name in enumerate(["rock", "paper", "scissors"]):
        for k in range(3):
            write_photo(root / name / f"{k}.png", (60 * c, 80, 200))
    folder = [*SMALL, f"env.images.path={root}", "pretrain=all"]
    before = key(*folder)
    assert key(*folder) == before
    write_photo(root / "rock" / "3.png", (10, 10, 10))  # a new photo
    added = key(*folder)
    write_photo(root / "rock" / "0.png", (0, 0, 0), size=(80, 80))  # a changed one
    assert len({before, added, key(*folder)}) == 3


def test_key_follows_the_mnist_file(tmp_path):
    copy = tmp_path / "mnist.npz"
    shutil.copy(mnist.location(None), copy)
    corpus = [*SMALL, "pretrain=mnist", f"pretrain.file={copy}"]
    before = key(*corpus)
    with open(copy, "ab") as f:
        f.write(b"\0")  # same path, same name, other content
    assert key(*corpus) != before


def test_key_follows_the_image_generator_version(monkeypatch):
    before = key(*SMALL)
    monkeypatch.setattr(synthetic, "VERSION", synthetic.VERSION + 1)
    assert key(*SMALL) != before


@pytest.fixture
def code_copy(tmp_path, monkeypatch):
    """Point the code fingerprint at a copy of the package, to change it without touching ours."""
    package = tmp_path / "daqn"
    shutil.copytree(ROOT / "daqn", package, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(pretraining, "PACKAGE", package)
    pretraining.code_digest.cache_clear()
    yield package
    pretraining.code_digest.cache_clear()


def test_key_follows_the_code_of_networks_auto_encoder_and_data(code_copy):
    package = code_copy
    keys = [key()]
    for source in ("nets/layers.py", "corpora.py", "pretraining.py", "optim.py", "data/imageset.py", "envs/cartpole.py"):
        with open(package / source, "a") as f:
            f.write("\n# changed\n")
        pretraining.code_digest.cache_clear()  # a new process would read the changed code
        keys.append(key())
    assert len(set(keys)) == len(keys)
    with open(package / "sheet.py", "a") as f:  # code that cannot change an auto-encoder
        f.write("\n# changed\n")
    pretraining.code_digest.cache_clear()
    assert key() == keys[-1]


@pytest.mark.integration
def test_changed_code_trains_a_new_auto_encoder_instead_of_reusing(store, code_copy):
    # resume=false: the same config runs again (by default a finished run is not repeated)
    common = [*TINY, "resume=false", f"tracking.uri={store}", f"tracking.experiment=test-stale-{uuid.uuid4().hex[:8]}"]
    first, again = pipeline.run_job(make_cfg(*common)), pipeline.run_job(make_cfg(*common))
    with open(code_copy / "nets" / "networks.py", "a") as f:
        f.write("\n# changed\n")
    pretraining.code_digest.cache_clear()
    changed = pipeline.run_job(make_cfg(*common))
    client = mlflow.MlflowClient(store)
    tags = [client.get_run(r["run_id"]).data.tags for r in (first, again, changed)]
    assert [t["pretrain_reused"] for t in tags] == ["false", "true", "false"]
    assert tags[0]["pretrain_run_id"] == tags[1]["pretrain_run_id"] != tags[2]["pretrain_run_id"]
    assert np.isfinite(changed["eval/reward"])
