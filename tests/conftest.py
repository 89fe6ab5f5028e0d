from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from daqn.cli import prepare_configs

prepare_configs()  # as every command does before Hydra reads conf/
ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"

# Small enough for seconds per job, large enough to exercise every stage.
TINY = [
    "train.steps=40",
    "train.log_every=10",
    "eval.every=20",
    "eval.episodes=3",
    "pretrain.samples=64",
    "autoencoder.epochs=2",
    "agent.warmup=5",
]


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def make_cfg(*overrides: str) -> DictConfig:
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


@pytest.fixture(scope="session")
def store(tmp_path_factory) -> str:
    """One SQLite MLflow store for the session (creating one costs seconds); tests use own experiments."""
    path = tmp_path_factory.mktemp("mlruns") / "mlflow.db"
    return f"sqlite:///{path}"
