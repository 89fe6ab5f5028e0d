"""A method is one value: every transfer mode, freeze and objective gets its own name, and a frozen
transfer never merges with the fine-tuned one in the analysis."""

import itertools
import uuid

import mlflow
import pytest
from omegaconf import OmegaConf

from daqn import pipeline
from daqn.study.naming import Method, Names
from tests.conftest import CONF, TINY, make_cfg, options


def test_every_transfer_mode_freeze_and_objective_is_a_method_of_its_own():
    names = {}
    for transfer, freeze, objective in itertools.product(options("transfer"), (False, True), [None, *options("objective")]):
        section = OmegaConf.merge(OmegaConf.load(CONF / "transfer" / f"{transfer}.yaml"), {"freeze": freeze})
        method = Method.of(True, "all", None if objective == "ae" else objective, section)
        names.setdefault(method.name, set()).add((section.depth, freeze, objective or "ae"))
    assert all(len(chosen) == 1 for chosen in names.values()), {k: v for k, v in names.items() if len(v) > 1}
    assert {"daqn-all", "daqn-all-frozen", "first-layer-all", "first-layer-all-frozen+vae"} <= set(names)
    assert Method.of(False, "none", "vae", make_cfg("transfer=frozen").transfer).name == "dqn"  # nothing to freeze


def test_a_frozen_transfer_is_a_variant_apart_in_a_sweep_of_transfer_modes():
    fine, frozen = (Method.of(True, "all", None, make_cfg(f"transfer={t}").transfer) for t in ("all", "frozen"))
    swept = ["transfer", "seed"]
    labels = {Names.of(m, 0, swept, [f"transfer={t}", "seed=0"]).variant for m, t in ((fine, "all"), (frozen, "frozen"))}
    assert labels == {"daqn-all", "daqn-all-frozen"}
    assert fine.tags()["frozen"] == "false"
    assert frozen.tags() == {"method": "daqn-all-frozen", "transfer": "all", "frozen": "true"}


@pytest.mark.integration
def test_a_frozen_run_beside_fine_tuned_ones_is_reported_as_its_own_method(store, tmp_path):
    from analysis import report

    experiment = f"test-frozen-{uuid.uuid4().hex[:8]}"
    where = [*TINY, "pretrain=all", f"tracking.uri={store}", f"tracking.experiment={experiment}"]
    for transfer in ("transfer=all", "transfer.freeze=true"):
        pipeline.run_job(make_cfg(*where, transfer))
    pipeline.run_job(make_cfg(*where, "pretrain=none"))
    results, _ = report.report(mlflow.MlflowClient(store), report.Query([experiment], {}), tmp_path)
    assert sorted(results.variant) == ["daqn-all", "daqn-all-frozen", "dqn"]
    assert set(results.seeds) == {1}  # neither counted as a re-run of the other
