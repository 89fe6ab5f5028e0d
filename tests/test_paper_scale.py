"""Paper-scale checks: minutes each, run on demand with `make test-slow` (not in CI)."""

import uuid

import mlflow
import pytest

from daqn import pipeline
from tests.conftest import make_cfg

pytestmark = pytest.mark.slow


def first_and_last(store, result, metric):
    history = mlflow.MlflowClient(store).get_metric_history(result["run_id"], metric)
    return history[0].value, history[-1].value


@pytest.mark.parametrize("pretrain", ["none", "all"])
def test_cartpole_paper_protocol_learns_to_balance(store, pretrain):
    result = pipeline.run(
        make_cfg(f"pretrain={pretrain}", f"tracking.uri={store}", f"tracking.experiment=slow-{uuid.uuid4().hex[:6]}")
    )
    start, end = first_and_last(store, result, "eval/reward")
    assert end > 2 * start  # 3k DQN steps take the greedy policy well past its untrained return


def test_reduced_rps_protocol_beats_chance(store):
    result = pipeline.run(
        make_cfg(
            "preset=rps_small", "pretrain=background", f"tracking.uri={store}", f"tracking.experiment=slow-{uuid.uuid4().hex[:6]}"
        )
    )
    start, end = first_and_last(store, result, "eval/win_ratio")
    assert end > start + 0.1
