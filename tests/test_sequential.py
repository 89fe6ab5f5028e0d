"""Sequential studies, checked by simulation (thousands of studies, no RL) and end to end (a tiny
sweep that stops when it has decided, a finished study that grows by more seeds)."""

import json
import uuid

import mlflow
import numpy as np
import pandas as pd
import pytest
import yaml
from omegaconf import OmegaConf
from scipy import stats as scipy_stats

from analysis import sequential, stats, verdict
from analysis.sequential import Design, Sequential
from daqn.errors import ConfigError
from daqn.study import naming, plan, sweep_run
from daqn.tracking import sweep, ui
from tests.conftest import TINY
from tests.jobs import run_cli

STUDIES = 20000
ERROR = 2 * np.sqrt(0.05 * 0.95 / STUDIES)  # two standard errors of a simulated 5% rate


def naive(differences: np.ndarray, looks: list[int]) -> np.ndarray:
    """Per study: whether a fixed 95% t interval, tested again after every batch, ever excludes 0."""
    claimed = np.zeros(len(differences), bool)
    for n in looks:
        part = differences[:, :n]
        t = part.mean(axis=1) / (part.std(axis=1, ddof=1) / np.sqrt(n))
        claimed |= np.abs(t) > scipy_stats.t.isf(0.025, n - 1)
    return claimed


@pytest.mark.parametrize("spending", plan.SPENDING)
def test_under_no_effect_a_sequential_study_claims_a_difference_at_most_5_percent_of_the_time_and_naive_retesting_more(spending):
    design = Design(batch=5, max_seeds=40, spending=spending)
    differences = np.random.default_rng(7).normal(0.0, 3.0, size=(STUDIES, design.max_seeds))
    claimed, used = sequential.simulate(design, differences)
    assert claimed.mean() <= 0.05 + ERROR
    assert naive(differences, design.planned).mean() > 0.05 + 3 * ERROR  # the check can fail: re-testing inflates it
    assert (used[~claimed] == design.max_seeds).all()  # with no margin, only a difference stops a study early


def test_boundaries_spend_the_error_the_spending_function_says_at_each_look():
    design = Design(batch=10, max_seeds=40)
    looks = design.planned
    bounds = design.bounds(looks)
    differences = np.random.default_rng(4).normal(size=(STUDIES, 40))  # other draws than the calibration's
    crossed = np.stack([np.abs(d.mean(axis=1)) / (d.std(axis=1, ddof=1) / np.sqrt(n)) >= b
                        for n, b in zip(looks, bounds, strict=True) for d in [differences[:, :n]]], axis=1)  # fmt: skip
    first = np.where(crossed.any(axis=1), crossed.argmax(axis=1), -1)
    for k, n in enumerate(looks):
        simulated = np.mean((first >= 0) & (first <= k))
        assert simulated == pytest.approx(sequential.spent(n / 40, "obrien_fleming"), abs=ERROR)
    assert list(bounds) == sorted(bounds, reverse=True)  # O'Brien-Fleming: hardest to cross early


def test_at_the_fixed_studys_detectable_effect_the_sequential_study_keeps_most_of_its_power_with_fewer_seeds():
    design = Design(batch=5, max_seeds=40)
    effect = stats.detectable(3.0, design.max_seeds)  # 80% power for a fixed 40-seed study
    differences = np.random.default_rng(11).normal(effect, 3.0, size=(STUDIES, design.max_seeds))
    claimed, used = sequential.simulate(design, differences)
    assert 0.75 <= claimed.mean() <= stats.POWER + ERROR
    assert used.mean() < 0.8 * design.max_seeds  # it stops early when it sees the difference


def test_equivalence_is_claimed_for_no_effect_and_seldom_for_an_effect_at_the_margin():
    design = Design(batch=5, max_seeds=40, margin=3.0)
    rng = np.random.default_rng(5)
    at_margin = rng.normal(3.0, 3.0, size=(STUDIES, design.max_seeds))
    none = rng.normal(0.0, 3.0, size=(STUDIES, design.max_seeds))
    claimed, used = sequential.simulate(design, at_margin)
    equivalent_at_margin = (~claimed & (used < design.max_seeds)).mean()
    _, used_none = sequential.simulate(design, none)
    assert equivalent_at_margin <= 0.05 + ERROR  # "equivalent" when the true difference is the margin: rare
    assert (used_none < design.max_seeds).mean() > 0.5  # under no effect most studies stop early, as equivalent


def test_a_repeated_interval_is_wider_than_the_fixed_one_at_an_early_look():
    design = Design(batch=5, max_seeds=40)
    differences = np.random.default_rng(2).normal(1.0, 2.0, size=10)
    _, low, high = design.interval(differences, [5, 10])
    _, fixed_low, fixed_high = stats.mean_ci(differences)
    assert low < fixed_low and high > fixed_high


def test_a_sequential_study_that_ended_before_its_first_look_is_read_as_a_fixed_one():
    base = pd.Series(np.arange(6.0))
    tables = {"dqn": pd.DataFrame({100: base}), "daqn-all": pd.DataFrame({100: base + np.array([3.0, 1.0, 2.0, 4.0, 2.5, 3.5])})}
    study = verdict.Study("p", "cartpole", "eval/reward", tables, 100, None, "none",
                          sequential=Sequential(Design(batch=5, max_seeds=40), looks=[]))  # fmt: skip
    row = verdict.compare(study).set_index("variant").loc["daqn-all"]
    assert (row.diff_low, row.diff_high) == stats.mean_ci(tables["daqn-all"][100] - base)[1:]


def sweep_args(store, experiment, tmp_path, *extra):
    return ["-m", "env=cartpole", *TINY, "arm=dqn,first_layer_all", f"tracking.uri={store}",
            f"tracking.experiment={experiment}", f"hydra.sweep.dir={tmp_path}", *extra]  # fmt: skip


def parent_of(client, experiment):
    runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'sweep'")
    assert len(runs) == 1
    return runs[0]


@pytest.mark.integration
def test_a_sequential_sweep_stops_at_the_first_look_that_decides_and_its_verdict_says_so(store, tmp_path):
    experiment = f"test-seq-{uuid.uuid4().hex[:8]}"
    out = run_cli(*sweep_args(store, experiment, tmp_path, "study.until=decided", "study.batch=5", "study.max_seeds=10",
                              "analysis.margin=1000"))  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    client = mlflow.MlflowClient(store)
    parent = parent_of(client, experiment)
    members = client.search_runs([parent.info.experiment_id], sweep.member_filter(parent.info.run_id))
    assert sorted(int(m.data.tags["seed"]) for m in members) == sorted([*range(5)] * 2)  # one batch: decided there
    assert parent.info.run_name == "sweep-arm"  # named after what it compares
    recorded = json.loads(parent.data.tags[plan.SEQUENTIAL_TAG])
    assert recorded["looks"] == [5] and recorded["stopped"] == "decided"
    description = parent.data.tags[ui.DESCRIPTION]
    assert "equivalent to dqn within ±1000 (O'Brien–Fleming, 1 look)" in description
    assert "stopped after 5 seeds of at most 10: every variant decided" in description
    metrics = parent.data.metrics  # the interval beside its point, for the runs table
    assert metrics["first-layer-all/diff_lo"] <= metrics["first-layer-all/diff_vs_dqn"] <= metrics["first-layer-all/diff_hi"]


@pytest.mark.integration
def test_a_finished_study_grows_by_more_seeds_under_the_same_parent_and_refuses_another_protocol(store, tmp_path):
    experiment = f"test-extend-{uuid.uuid4().hex[:8]}"
    first = run_cli(*sweep_args(store, experiment, tmp_path / "a", "arm=dqn", "seed=0,1"))
    assert first.returncode == 0, first.stderr[-3000:]
    client = mlflow.MlflowClient(store)
    parent = parent_of(client, experiment)
    grown = run_cli(*sweep_args(store, experiment, tmp_path / "b", "arm=dqn", "seed=1,2", f"study.extend={parent.info.run_id}"))
    assert grown.returncode == 0, grown.stderr[-3000:]
    assert "already finished" in grown.stdout  # seed 1: reused
    after = parent_of(client, experiment)  # still one parent
    members = client.search_runs([after.info.experiment_id], sweep.member_filter(after.info.run_id))
    assert sorted(int(m.data.tags["seed"]) for m in members) == [0, 1, 2]
    assert after.info.status == "FINISHED" and "- **grown** " in after.data.tags[ui.DESCRIPTION]
    assert after.data.metrics["dqn/seeds"] == 3  # its verdict recomputed over every seed
    jobs = sweep.jobs_of(client, after.info.run_id)  # the first sweep's jobs and the extension's, seed 1 once
    assert sorted(m.info.run_id for m in members) == sorted(run_id for _, run_id, _ in jobs)
    assert [job for job, _, _ in jobs] == [0, 1, 2] and after.data.tags["jobs"] == "3: 2 ran, 1 reused (jobs.csv)"
    task = [a for a in sweep_args(store, experiment, tmp_path / "c", "arm=dqn", "seed=3", "train.steps=60") if a != "-m"]
    composed = OmegaConf.create({"hydra": {"sweeper": {"params": {}}, "overrides": {"task": task}}})
    given = naming.sweep_overrides(composed, swept_only=False)
    with pytest.raises(ConfigError) as refused:
        sweep_run.extension(client, parent.info.run_id, given)
    assert str(refused.value) == (
        f"study.extend={parent.info.run_id} ran another protocol, and only seeds may be added to it: "
        "train.steps: 60 here, 40 in the study"
    )
    with pytest.raises(ConfigError, match="that run is a dqn run, not a sweep's parent"):
        sweep_run.extension(client, members[0].info.run_id, given)
    for aside in ("threads=1", "resume=false", "video.record=true", "compile_optimizer=true"):  # no part of a run's identity
        other = [a for a in sweep_args(store, experiment, tmp_path / "d", "arm=dqn", "seed=3", aside) if a != "-m"]
        composed = OmegaConf.create({"hydra": {"sweeper": {"params": {}}, "overrides": {"task": other}}})
        assert sweep_run.extension(client, parent.info.run_id, naming.sweep_overrides(composed, swept_only=False)) is not None


def study_config(*overrides: str):
    study = {"extend": None, "until": None, "batch": 5, "max_seeds": 40, "spending": "obrien_fleming"}
    analysis = {"effect": None, "margin": None}
    config = OmegaConf.create({"study": study, "analysis": analysis, "hydra": {"overrides": {"task": []}}})
    for override in overrides:
        key, _, value = override.partition("=")
        if key == "seed":
            config.hydra.overrides.task.append(override)
        else:
            OmegaConf.update(config, key, yaml.safe_load(value))
    return config


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["study.until=decided", "study.max_seeds=3"], "study.max_seeds=3 is below the first batch (study.batch=5)"),
        (["study.until=decided", "analysis.margin=0"], "analysis.margin=0: it must be a positive difference in the metric"),
        (["analysis.effect=0"], "analysis.effect=0: it must be a positive difference in the metric"),
        (["analysis.effect=0.9x"], "analysis.effect=0.9x: a speed-up is a ratio above 1, e.g. analysis.effect=1.25x"),
        (["analysis.threshold=fast"], "analysis.threshold=fast: it must be a number in the metric"),
        (["study.until=always"], "study.until=always; valid: decided"),
        (["study.until=decided", "study.spending=linear"], "study.spending=linear; valid: obrien_fleming, pocock"),
        (["study.until=decided", "seed=0,1"], "study.until=decided draws the seeds itself"),
    ],
)
def test_a_bad_study_setting_names_itself_and_what_is_valid(overrides, message):
    with pytest.raises(ConfigError) as refused:
        sweep_run.study_tags(study_config(*overrides))
    assert str(refused.value).startswith(message)


@pytest.mark.integration
def test_a_bad_study_setting_is_one_error_line_before_any_job_runs(store, tmp_path):
    experiment = f"test-bad-{uuid.uuid4().hex[:8]}"
    out = run_cli(*sweep_args(store, experiment, tmp_path, "arm=dqn", "study.until=decided", "study.max_seeds=3"))
    assert out.returncode == 2
    assert out.stderr.strip().splitlines()[-1] == "error: study.max_seeds=3 is below the first batch (study.batch=5)"
    assert "DQN step" not in out.stdout
    assert mlflow.MlflowClient(store).get_experiment_by_name(experiment) is None  # nothing stored


def speedup_studies(studies: int, seeds: int, speed: float, rng: np.random.Generator) -> np.ndarray:
    """Each simulated study's per-seed log ratios as the verdict computes them (stats.paired_speedup on curves
    that rise linearly to the threshold at each seed's step), seeds paired by a shared difficulty."""
    steps = np.linspace(0, 2000, 41)
    rows = []
    for _ in range(studies):
        difficulty = rng.normal(0.0, 0.4, seeds)
        base, ours = (np.exp(np.log(400.0) + difficulty + rng.normal(0.0, 0.3, seeds)) / s for s in (1.0, speed))
        tables = [pd.DataFrame(np.minimum(np.outer(1 / c, steps), 1.5), columns=steps) for c in (base, ours)]
        rows.append(stats.paired_speedup(*tables, 1.0).log_ratios)
    return np.stack(rows)


def test_a_sequential_speed_up_study_claims_a_speed_up_at_most_5_percent_of_the_time_when_there_is_none():
    studies = 6000  # through the verdict's own estimator: the 5% bound to within 0.6 points
    design = Design(batch=5, max_seeds=30, on="speedup", margin=float(np.log(1.1)))
    none = speedup_studies(studies, design.max_seeds, 1.0, np.random.default_rng(3))
    claimed, _ = sequential.simulate(design, none)
    assert claimed.mean() <= 0.05 + 2 * np.sqrt(0.05 * 0.95 / studies)
    faster = speedup_studies(studies // 4, design.max_seeds, 1.5, np.random.default_rng(4))
    claimed, used = sequential.simulate(design, faster)
    assert claimed.mean() > 0.9 and used.mean() < design.max_seeds  # a real 1.5x speed-up is found, and early


def test_a_speed_up_margin_makes_a_speed_up_study_and_the_verdict_decides_on_the_speed_up():
    config = study_config("study.until=decided", "analysis.margin=1.1x")
    design = plan.sequential_design(config)
    assert design["on"] == "speedup" and design["margin"] == pytest.approx(np.log(1.1))
    with pytest.raises(ConfigError, match=r"analysis.margin=0.9x: a speed-up's margin is a ratio above 1"):
        plan.sequential_design(study_config("study.until=decided", "analysis.margin=0.9x"))
    steps = np.linspace(0, 2000, 41)
    rng = np.random.default_rng(5)
    crossings = np.exp(np.log(400.0) + rng.normal(0.0, 0.3, 10))
    tables = {name: pd.DataFrame(np.minimum(np.outer(speed / crossings, steps), 1.5), columns=steps)
              for name, speed in (("dqn", 1.0), ("daqn-all", 2.0))}  # fmt: skip
    study = verdict.Study("p", "cartpole", "eval/reward", tables, 2000, 1.0, "given",
                          sequential=Sequential(Design.from_tag(design), [5, 10]))  # fmt: skip
    (row,) = [r for r in verdict.compare(study).to_dict("records") if r["variant"] == "daqn-all"]
    assert row["decided_on"] == "speedup" and row["decision"] == "difference" and row["speedup"] == pytest.approx(2.0)
    assert "× as fast to 1.00" in verdict.speedup_clause(row) and "): faster" in verdict.speedup_clause(row)
