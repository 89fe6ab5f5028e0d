"""Paper-scale checks: minutes each, run on demand with `make test-slow` (not in CI)."""

import uuid

import mlflow
import pytest

from daqn import pipeline
from daqn.commands import random_play
from tests.conftest import make_cfg

pytestmark = [pytest.mark.slow, pytest.mark.integration]


def first_and_last(store, result, metric):
    history = mlflow.MlflowClient(store).get_metric_history(result["run_id"], metric)
    return history[0].value, history[-1].value


@pytest.mark.parametrize("pretrain", ["none", "all"])
def test_cartpole_paper_protocol_learns_to_balance(store, pretrain):
    result = pipeline.run_job(
        make_cfg(f"pretrain={pretrain}", f"tracking.uri={store}", f"tracking.experiment=slow-{uuid.uuid4().hex[:6]}")
    )
    start, end = first_and_last(store, result, "eval/reward")
    assert end > 2 * start  # 3k DQN steps take the greedy policy well past its untrained return


def test_reduced_rps_protocol_beats_chance(store):
    result = pipeline.run_job(
        make_cfg(
            "preset=rps_small", "pretrain=background", f"tracking.uri={store}", f"tracking.experiment=slow-{uuid.uuid4().hex[:6]}"
        )
    )
    start, end = first_and_last(store, result, "eval/win_ratio")
    assert end > start + 0.1


def test_reduced_breakout_protocol_beats_random_play(store):
    """About 20 minutes on one core: daqn-all on `preset=atari_small` against a random policy scored the same way
    (holding LEFT scores about 10 on these test games; the README's table sets the methods beside it)."""
    cfg = make_cfg("preset=atari_small", "seed=0", f"tracking.uri={store}", f"tracking.experiment=slow-{uuid.uuid4().hex[:6]}")
    result = pipeline.run_job(cfg)
    random = random_play.run(cfg)[random_play.RANDOM]["eval/reward"]
    assert result["eval/reward"] > 2 * random
