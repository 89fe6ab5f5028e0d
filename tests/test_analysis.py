import importlib
import time

import mlflow
import numpy as np
import pandas as pd
import pytest
from mlflow.artifacts import list_artifacts
from scipy import stats as scipy_stats

from analysis import frame, report, stats, tuning, verdict
from daqn.tracking import sweep, ui

STEPS = [0, 100, 200]
SHAPES = {"dqn": [0.0, 50.0, 100.0], "daqn-all": [0.0, 100.0, 150.0]}  # per-step base value
SEEDS = 5


PROTOCOL = "p" * 20


def add_run(client, experiment, method, seed, values, steps=STEPS, protocol=PROTOCOL, parent=None, **tags):
    """A finished DQN run with `values` at `steps`, a member of sweep `parent` if given."""
    tags = {"stage": "dqn", "method": method, "env": "cartpole", "seed": str(seed), "protocol": protocol} | tags
    if parent:
        tags[sweep.member_tag(parent)] = "member"
    run = client.create_run(experiment, run_name=f"{method}-seed{seed}", tags=tags).info.run_id
    for step, value in zip(steps, values, strict=True):
        client.log_metric(run, "eval/reward", value, step=step)
    client.set_terminated(run)
    return run


@pytest.fixture(scope="module")
def synthetic_store(tmp_path_factory):
    """A store with a sweep parent and known curves: value = base(step) + seed."""
    uri = f"sqlite:///{tmp_path_factory.mktemp('analysis') / 'mlflow.db'}"
    client = mlflow.MlflowClient(uri)
    experiment = client.create_experiment("daqn-cartpole")
    parent = client.create_run(experiment, run_name="sweep", tags={"stage": "sweep"}).info.run_id
    for method, base in SHAPES.items():
        for seed in range(SEEDS):
            add_run(client, experiment, method, seed, [b + seed for b in base], parent=parent, sweep_id="s1")
    failed = client.create_run(
        experiment, tags={"stage": "dqn", "method": "dqn", "env": "cartpole", "seed": "9", "sweep_id": "s1"}
    )
    client.log_metric(failed.info.run_id, "eval/reward", 1e6, step=200)
    client.set_terminated(failed.info.run_id, "FAILED")
    return uri, parent


def test_frame_is_tidy_and_holds_finished_runs_only(synthetic_store):
    uri, _ = synthetic_store
    data = frame.load(uri, ["daqn-cartpole"], sweep_id="s1")
    assert list(data.columns) == frame.COLUMNS
    assert len(data) == len(SHAPES) * SEEDS * len(STEPS)
    row = data[(data.method == "daqn-all") & (data.seed == 3) & (data.step == 200)]
    assert row.value.tolist() == [153.0]
    with pytest.raises(SystemExit, match="no MLflow experiment named 'nope'"):
        frame.load(uri, ["nope"])


def test_interval_statistics(synthetic_store):
    uri, _ = synthetic_store
    tables = stats.curves(frame.load(uri, ["daqn-cartpole"]), "eval/reward")
    step, values = stats.value_at(tables["dqn"], 200)
    mean, low, high = stats.mean_ci(values)
    assert (step, mean) == (200, np.mean(values))
    assert values.min() < low < mean < high < values.max()  # a real interval: neither collapsed nor the data's range
    t_half_width = scipy_stats.t.ppf(0.975, len(values) - 1) * scipy_stats.sem(values)
    assert (high - low) / 2 == pytest.approx(t_half_width)  # Student's t over the seeds
    assert stats.iqm(values) == pytest.approx(scipy_stats.trim_mean(values, 0.25))
    _, better = stats.value_at(tables["daqn-all"], 200)
    assert stats.probability_of_improvement_ci(better, values) == (1.0, 1.0, 1.0)  # every pair improves: no doubt left
    point, low, high = stats.probability_of_improvement_ci(values + 2, values)  # overlapping samples
    assert point == pytest.approx(np.mean([(x > y) + 0.5 * (x == y) for x in values + 2 for y in values]))
    assert 0 < low < point < high <= 1
    assert stats.probability_of_improvement(values, values) == pytest.approx(0.5)
    # paired by seed: each seed of daqn-all is 50 above the same seed of dqn, whatever the spread between seeds
    assert stats.paired_difference_ci(values, better) == (50.0, 50.0, 50.0, SEEDS)


def test_steps_to_threshold_are_read_between_evaluations_and_speedups_pair_seeds(synthetic_store):
    uri, _ = synthetic_store
    tables = stats.curves(frame.load(uri, ["daqn-cartpole"]), "eval/reward")
    # mean curves over seeds (base + 2): dqn 2, 52, 102; daqn 2, 102, 152; 99 lies between two evaluations of each
    dqn_steps = 100 + (99 - 52) / (102 - 52) * 100
    daqn_steps = 0 + (99 - 2) / (102 - 2) * 100
    assert stats.steps_to_ci(tables["dqn"], 99.0)[0] == pytest.approx(dqn_steps)
    assert stats.steps_to_ci(tables["daqn-all"], 99.0)[0] == pytest.approx(daqn_steps)
    assert stats.steps_to(tables["dqn"], 1e9) == np.inf
    # the speed-up pairs seeds: each seed's own crossing (its rising curve inverted), the ratio per seed, their
    # geometric mean, a t interval on the log ratios
    own = {m: np.array([np.interp(99.0, row, t.columns) for _, row in t.iterrows()]) for m, t in tables.items()}
    logs = np.log(own["dqn"]) - np.log(own["daqn-all"])
    half = scipy_stats.t.ppf(0.975, len(logs) - 1) * scipy_stats.sem(logs)
    fast = stats.paired_speedup(tables["dqn"], tables["daqn-all"], 99.0)
    assert (fast.value, fast.low, fast.high) == pytest.approx(np.exp([logs.mean(), logs.mean() - half, logs.mean() + half]))
    assert (fast.pairs, fast.baseline_reached, fast.variant_reached) == (SEEDS, SEEDS, SEEDS) and not fast.censored()


def test_a_seed_that_never_reaches_the_threshold_counts_at_its_last_step_and_is_counted():
    steps = [0, 100, 200, 300]
    baseline = pd.DataFrame([[0, 5, 10, 20], [0, 2, 4, 6], [0, 1, 2, 3]], columns=steps)  # the last two never reach 10
    variant = pd.DataFrame([[0, 10, 20, 30], [0, 5, 10, 20], [0, 1, 2, 3]], columns=steps)  # the last one never does
    fast = stats.paired_speedup(baseline, variant, 10.0)
    assert (fast.pairs, fast.baseline_reached, fast.variant_reached) == (3, 1, 2) and fast.censored()
    assert fast.log_ratios == pytest.approx(np.log([200 / 100, 300 / 200, 300 / 300]))  # censored at step 300
    row = {"speedup": fast.value, "speedup_low": fast.low, "speedup_high": fast.high, "speedup_pairs": 3, "reached": 2,
           "baseline_reached": 1, "threshold": 10.0, "baseline": "dqn"}  # fmt: skip
    assert "reached by 2 of 3 seeds, dqn's by 1: the others count at their last step" in verdict.speedup_clause(row)


def test_numbers_are_rounded_to_what_the_interval_supports():
    assert stats.decimals(12.0) == 0 and stats.decimals(0.04) == 3 and stats.decimals(1.5) == 1
    assert stats.decimals(float("nan"), 210.5) == 0 and stats.decimals(float("nan"), 0.93) == 3
    # a bootstrap of equal values leaves a spread of rounding error: no spread, not 17 decimals
    assert stats.decimals(5.6e-17, 0.4) == stats.decimals(float("nan"), 0.4) == 3
    assert verdict.interval(235.17000000000002, 220.4, 249.9, 10) == "235 [220, 250]"
    assert verdict.interval(235.17000000000002, 220.4, 249.9, 3) == "235"  # too few seeds: no interval


def test_report_of_a_sweep_gives_the_verdict_first_and_logs_it_to_the_parent(synthetic_store, tmp_path):
    uri, parent = synthetic_store
    results = report.main(
        ["--experiment", "daqn-cartpole", "--parent", parent, "--threshold", "99", "--out", str(tmp_path), "--tracking-uri", uri]
    )
    assert {p.name for p in tmp_path.iterdir()} >= {
        "curves.png", "curves.pdf", "aggregates.png", "verdict.md", "results.md", "results.csv", "runs.csv"
    }  # fmt: skip
    by_variant = results.set_index("variant")
    per_seed = [(100 + (99 - 50 - s) / 50 * 100) / (99 - s) for s in range(SEEDS)]  # seed s's curve is base + s
    assert by_variant.loc["daqn-all", "speedup"] == pytest.approx(np.exp(np.mean(np.log(per_seed))))
    assert by_variant.loc["daqn-all", "diff"] == 50.0 and by_variant.loc["daqn-all", "pairs"] == SEEDS
    assert by_variant.loc["dqn", "paper"] == 176.8  # the paper's number sits beside ours
    text = (tmp_path / "verdict.md").read_text()
    assert "daqn-all vs dqn: +50.0 [50.0, 50.0] reward at step 200 over 5 seeds: better than dqn" in text
    table = (tmp_path / "results.md").read_text()
    assert "| daqn-all | 5 |" in table and "189.6 @ 3000" in table
    logged = {a.path for a in list_artifacts(run_id=parent, artifact_path="analysis", tracking_uri=uri)}
    assert {"analysis/curves.png", "analysis/aggregates.png", "analysis/results.md"} <= logged
    stored = mlflow.MlflowClient(uri).get_run(parent).data
    assert stored.tags[ui.DESCRIPTION].startswith("**Verdict**") and stored.metrics["daqn-all/seeds"] == SEEDS
    experiment_id = mlflow.MlflowClient(uri).get_run(parent).info.experiment_id
    for figure in ("curves.png", "aggregates.png"):  # each figure one click from the verdict
        assert ui.artifact_link(experiment_id, parent, f"analysis/{figure}") in stored.tags[ui.DESCRIPTION]
    assert stored.metrics["daqn-all/eval/reward"] == pytest.approx(np.mean([150 + s for s in range(SEEDS)]))  # exact, not rounded


def test_an_experiment_wide_report_writes_nothing_into_a_sweep(synthetic_store, tmp_path):
    uri, parent = synthetic_store
    before = mlflow.MlflowClient(uri).get_run(parent).data
    report.main(["--experiment", "daqn-cartpole", "--out", str(tmp_path), "--tracking-uri", uri])
    after = mlflow.MlflowClient(uri).get_run(parent).data
    assert (after.tags, after.metrics) == (before.tags, before.metrics)
    assert (tmp_path / "verdict.md").is_file()


@pytest.fixture
def fresh_store(own_store):
    uri = own_store
    client = mlflow.MlflowClient(uri)
    experiment = client.create_experiment("daqn-cartpole")
    parent = client.create_run(experiment, run_name="sweep", tags={"stage": "sweep"}).info.run_id
    return uri, client, experiment, parent


def test_a_rerun_seed_counts_once_and_the_report_says_which_it_used(fresh_store, tmp_path):
    _, client, experiment, parent = fresh_store
    for seed in range(2):
        add_run(client, experiment, "dqn", seed, [10.0 + seed], steps=[100], parent=parent)
        add_run(client, experiment, "daqn-all", seed, [20.0 + seed], steps=[100], parent=parent)
    time.sleep(0.01)
    newest = add_run(client, experiment, "dqn", 1, [30.0], steps=[100], parent=parent)  # resume=false ran seed 1 again
    results, text = report.report(client, report.Query(["daqn-cartpole"], {"parent": parent}), tmp_path)
    by_variant = results.set_index("variant")
    assert by_variant.loc["dqn", "seeds"] == 2 and by_variant.loc["dqn", "mean"] == np.mean([10.0, 30.0])
    assert f"dqn seed 1 ran 2 times (protocol {PROTOCOL[:8]}); the newest, {newest}, is used" in text
    assert "too few seeds for an interval" in text and "[" not in text.split("\n")[1]


def test_protocols_are_never_averaged_together(fresh_store, tmp_path):
    _, client, experiment, parent = fresh_store
    for seed in range(2):
        add_run(client, experiment, "dqn", seed, [100.0], steps=[500], parent=parent)
    smoke = add_run(client, experiment, "dqn", 0, [1.0], steps=[300], protocol="q" * 20)
    client.log_param(smoke, "train.steps", "300")
    with pytest.raises(SystemExit, match=r"mixes 2 protocols.*pppppppp \(2 runs.*qqqqqqqq \(1 run: train.steps=300.*--protocol"):
        report.report(client, report.Query(["daqn-cartpole"], {}), tmp_path)
    results, _ = report.report(client, report.Query(["daqn-cartpole"], {"protocol": PROTOCOL}), tmp_path)
    assert results.set_index("variant").loc["dqn", "mean"] == 100.0  # the smoke test's 1.0 is not in it


def test_a_study_without_dqn_takes_the_experiments_dqn_runs_of_its_protocol_or_says_how_to_add_them(fresh_store, tmp_path):
    _, client, experiment, parent = fresh_store
    for seed in range(2):
        run = add_run(client, experiment, "daqn-background", seed, [0.9], steps=[500], parent=parent)
        client.log_param(run, "overrides", f"env=rps preset=rps_small pretrain=background seed={seed}")
    _, text = report.report(client, report.Query(["daqn-cartpole"], {"parent": parent}), tmp_path)
    assert "`python run.py env=rps preset=rps_small pretrain=none -m seed=0,1`" in text
    baseline = [add_run(client, experiment, "dqn", seed, [0.8], steps=[500]) for seed in range(2)]
    add_run(client, experiment, "dqn", 0, [0.1], steps=[500], protocol="q" * 20)  # another protocol: not a baseline
    results, text = report.report(client, report.Query(["daqn-cartpole"], {"parent": parent}), tmp_path)
    assert results.set_index("variant").loc["daqn-background", "diff"] == pytest.approx(0.1)
    assert f"seed 0: {baseline[0]}" in text and "from outside this study" in text


def test_an_experiment_wide_report_compares_only_the_seeds_both_sides_have_and_says_how_to_add_the_rest(fresh_store, tmp_path):
    _, client, experiment, _ = fresh_store
    for seed in range(3):  # daqn-background on seeds 0-2, dqn on seed 0 and on seed 5, which no variant has
        run = add_run(client, experiment, "daqn-background", seed, [0.9 + seed / 10], steps=[500])
        client.log_param(run, "overrides", f"env=rps preset=rps_small pretrain=background seed={seed}")
    for seed in (0, 5):
        add_run(client, experiment, "dqn", seed, [0.8 + seed / 10], steps=[500])
    results, text = report.report(client, report.Query(["daqn-cartpole"], {}), tmp_path)
    rows = results.set_index("variant")
    assert rows.loc["daqn-background", "seeds"] == 1 and rows.loc["dqn", "seeds"] == 1  # seed 0 alone, on both sides
    assert rows.loc["daqn-background", "mean"] == pytest.approx(0.9) and rows.loc["dqn", "mean"] == pytest.approx(0.8)
    assert "seeds 1, 2 have no dqn run of this protocol, so 2 seeds left out of the comparison" in text
    assert "`python run.py env=rps preset=rps_small pretrain=none -m seed=1,2`" in text
    assert "dqn's seed 5 left out: no variant has it" in text
    # one pair: the difference alone, no interval and no P(improvement), in the table and the summary metrics
    assert "| daqn-background | 1 | 0.900 | 0.900 | +0.100 | – |" in (tmp_path / "results.md").read_text()


def test_the_verdict_says_when_a_variant_never_reaches_the_threshold_that_dqn_reaches(fresh_store, tmp_path):
    _, client, experiment, parent = fresh_store
    for seed in range(SEEDS):
        add_run(client, experiment, "dqn", seed, [seed, 50.0 + seed, 100.0 + seed], parent=parent)
        add_run(client, experiment, "daqn-all", seed, [seed, 10.0 + seed, 20.0 + seed], parent=parent)
    results, text = report.report(client, report.Query(["daqn-cartpole"], {"parent": parent}), tmp_path)
    reached = results.set_index("variant").loc["dqn", "steps_to"]
    assert np.isfinite(reached) and results.set_index("variant").loc["daqn-all", "steps_to"] == np.inf
    level = verdict.RELATIVE_THRESHOLD * (100.0 + np.mean(range(SEEDS)))  # the default: 90% of the best final mean
    assert f"; never reaches the threshold {level:.1f} (dqn does, at step {reached:,.0f})" in text


@pytest.mark.integration
def test_preexperiment_runs_feed_the_classifier_table(own_store, tmp_path):
    from hydra import compose, initialize_config_dir

    from analysis import classifier
    from daqn.commands import preexperiment
    from tests.conftest import CONF

    uri = own_store
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            config_name="preexperiment",
            overrides=[
                "env.image_size=36",
                "env.images.count=40",
                "env.images.workers=1",
                f"env.images.cache={tmp_path}",
                "classifier.networks=[i,iii]",
                "classifier.epochs=1",
                "classifier.trials=2",
                f"tracking.uri={uri}",
            ],
        )
    results = preexperiment.run(cfg)
    assert set(results) == {"i", "iii"} and all(len(v) == 2 for v in results.values())
    table = classifier.main(["--out", str(tmp_path / "out"), "--tracking-uri", uri]).set_index("network")
    assert table.loc["iii", "accuracy"] == pytest.approx(np.mean(results["iii"]))
    assert table.loc["iii", "paper"] == 97.8 and table.loc["i", "trials"] == 2
    assert "| iii | 2 |" in (tmp_path / "out" / "classifier.md").read_text()


def test_ablation_variants_of_one_method_stay_apart(own_store, tmp_path):
    uri = own_store
    client = mlflow.MlflowClient(uri)
    experiment = client.create_experiment("daqn-cartpole")
    for samples, value in [(100, 10.0), (10000, 90.0)]:
        for seed in range(3):
            tags = {
                "stage": "dqn",
                "method": "daqn-all",
                "variant": f"daqn-all[pretrain.samples={samples}]",
                "env": "cartpole",
                "seed": str(seed),
                "sweep_id": "ablation",
            }
            run = client.create_run(experiment, tags=tags).info.run_id
            client.log_metric(run, "eval/reward", value + seed, step=3000)
            client.set_terminated(run)
    results = report.main(["--experiment", "daqn-cartpole", "--out", str(tmp_path / "out"), "--tracking-uri", uri])
    by_variant = results.set_index("variant")
    assert by_variant.loc["daqn-all[pretrain.samples=100]", "mean"] == 11.0
    assert by_variant.loc["daqn-all[pretrain.samples=10000]", "mean"] == 91.0
    assert by_variant.loc["daqn-all[pretrain.samples=100]", "paper"] == 189.6  # the method's paper number


def test_variant_label_comes_from_what_the_sweep_varies():
    from hydra import compose, initialize_config_dir

    from daqn.study.naming import sweep_overrides, variant_name
    from tests.conftest import CONF

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["sweeps=ablation_corpus_size"], return_hydra_config=True)
    swept = sorted(sweep_overrides(cfg))
    assert swept == ["pretrain.samples", "seed"]
    job = ["sweeps=ablation_corpus_size", "threads=1", "pretrain.samples=100", "seed=3"]
    assert variant_name("daqn-all", swept, job) == "daqn-all[pretrain.samples=100]"
    assert variant_name("dqn", ["arm", "seed"], ["arm=dqn", "seed=0"]) == "dqn"  # methods and seeds: the method


def test_the_bootstrap_resamples_runs_within_each_task_keeps_pairs_together_and_never_draws_padding():
    rng = np.random.default_rng(3)
    two_tasks = np.stack([np.zeros(6), np.ones(6)], axis=1)  # runs × tasks: one task all 0, the other all 1
    assert stats.bootstrap((two_tasks,), np.nanmean) == (0.5, 0.5, 0.5)  # drawn within tasks: every resample holds both
    padded = np.stack([rng.normal(size=6), np.r_[rng.normal(size=4), np.nan, np.nan]], axis=1)  # a task with 4 runs
    assert stats.bootstrap((padded,), lambda x: np.isnan(x[:, 1]).sum()) == (2.0, 2.0, 2.0)  # padding stays padding
    assert stats.bootstrap((padded,), lambda x: np.isnan(x[:, 0]).sum()) == (0.0, 0.0, 0.0)
    x = rng.normal(size=8)
    both = np.stack([x, x + 1.0], axis=-1)[:, None]  # two methods on the same seeds: one array, seeds drawn together
    assert stats.bootstrap((both,), lambda b: np.mean(b[:, 0, 1] - b[:, 0, 0])) == pytest.approx((1.0, 1.0, 1.0))
    apart = stats.bootstrap((x[:, None], x[:, None] + 1.0), lambda a, b: np.mean(b) - np.mean(a))
    assert apart[2] - apart[1] > 0.5  # drawn apart, the same difference is uncertain
    assert stats.bootstrap((x[:1, None],), np.nanmean) == (x[0], x[0], x[0])  # one run: no interval
    ragged = np.stack([x, np.r_[x[:1], [np.nan] * 7]], axis=1)  # a second task with one run so far
    _, low, high = stats.bootstrap((ragged,), lambda r: np.nanmean(r[:, 0]))
    assert low < high  # the task with runs to draw from still gives the interval its spread


def test_a_verdict_on_an_env_of_several_games_names_the_game():
    from analysis import words

    assert words.env_name("minatar", "space_invaders") == "MinAtar Space Invaders"
    assert words.env_name("cartpole", None) == words.env_name("cartpole") == "CartPole"


@pytest.mark.parametrize("module", ["analysis.report", "analysis.games", "analysis.classifier"])
def test_an_analysis_commands_help_gives_its_whole_description(module, capsys):
    command = importlib.import_module(module)
    with pytest.raises(SystemExit):
        command.main(["--help"])
    last = command.__doc__.strip().splitlines()[-1].strip()
    assert last in capsys.readouterr().out  # the docstring to its end, not its first line cut mid-sentence


def test_a_verdict_names_the_machine_its_runs_ran_on_and_warns_when_they_are_several():
    class Stored:  # what the analysis reads of an MLflow run: its tags
        def __init__(self, **tags):
            self.data = type("Data", (), {"tags": tags})()

    xeon = {"machine.cpu": "Intel Xeon", "machine.isa": "AVX512"}
    assert report.machines_line([Stored(**xeon), Stored(**xeon)]) == "ran on Intel Xeon (AVX512)"
    mixed = report.machines_line([Stored(**xeon), Stored(**xeon), Stored(**{"machine.cpu": "AMD EPYC", "machine.isa": "AVX2"})])
    assert mixed.startswith("warning: the runs come from 2 machines")
    assert "Intel Xeon (AVX512) (2 runs); AMD EPYC (AVX2) (1 run)" in mixed
    assert report.machines_line([Stored()]) == "ran on not recorded"  # runs from before the tags


def test_the_aggregates_figure_leads_with_the_paired_difference_in_titled_panels_naming_each_variants_seeds():
    import pandas as pd

    from analysis import figures

    base = pd.Series(np.linspace(100.0, 150.0, 6))
    tables = {"dqn": pd.DataFrame({3000: base}), "daqn-all": pd.DataFrame({3000: base + np.array([9.0, 1, 4, 6, 2, 5])})}
    study = verdict.Study("p", "cartpole", "eval/reward", tables, 3000, None, "none")
    study.results = verdict.compare(study)
    fig = figures.aggregates_figure(study)
    titles = [axis.get_title() for axis in fig.axes]
    assert titles == [  # each panel names the interval it draws: the difference's is t, as in the table
        "paired difference from dqn (t interval)",
        "interquartile mean (BCa bootstrap)",
        "P(variant > dqn) (BCa bootstrap)",
    ]
    assert {t.get_text() for t in fig.axes[0].get_yticklabels()} == {"dqn (6 seeds)", "daqn-all (6 seeds)"}
    difference = study.results.set_index("variant").loc["daqn-all", "diff"]
    assert difference in {x for line in fig.axes[0].get_lines() for x in line.get_xdata()}  # drawn where computed


def test_the_papers_stars_at_one_step_stand_apart_and_stars_past_the_curves_are_left_out():
    from analysis import figures

    rows = [{"variant": "dqn", "paper_step": 3000.0, "paper": 176.8},
            {"variant": "daqn-all", "paper_step": 3000.0, "paper": 189.6},
            {"variant": "first-layer-all", "paper_step": 9000.0, "paper": 150.0}]  # fmt: skip
    stars = figures.star_positions(rows, last=3000.0)
    assert [variant for variant, _, _ in stars] == ["dqn", "daqn-all"]  # 9000 is past the curves' last step
    (_, x_dqn, y_dqn), (_, x_daqn, y_daqn) = stars
    assert x_dqn != x_daqn and (x_dqn + x_daqn) / 2 == 3000.0 and (y_dqn, y_daqn) == (176.8, 189.6)


def row(pairs: int, low: float, high: float) -> dict:
    return {"variant": "daqn-all", "baseline": "dqn", "pairs": pairs, "diff_low": low, "diff_high": high}


def test_whether_tuning_changed_the_conclusion_is_not_told_from_seeds_too_few_for_an_interval():
    """Under 5 test seeds the verdict gives no interval, so neither side is "no difference": the line says the
    seeds cannot tell, even where a t interval over them could be computed."""
    few = tuning.changes(pd.DataFrame([row(3, -0.01, 0.04)]), pd.DataFrame([row(3, -0.02, 0.03)]))
    assert f"at the defaults {verdict.UNDECIDED}; each at its best {verdict.UNDECIDED}" in few
    assert "cannot be told from these seeds" in few and "held" not in few
    enough = tuning.changes(pd.DataFrame([row(20, -81.0, -10.0)]), pd.DataFrame([row(20, 10.0, 45.0)]))
    assert "at the defaults better; each at its best worse: the conclusion changed" in enough
    same = tuning.changes(pd.DataFrame([row(20, -32.0, 34.0)]), pd.DataFrame([row(20, -39.0, 7.0)]))
    assert "at the defaults no difference; each at its best no difference: the conclusion held" in same


def test_the_speed_up_threshold_is_the_papers_on_rps_given_or_relative_and_never_at_the_random_floor():
    from types import SimpleNamespace

    from daqn.study import naming, plan
    from tests.conftest import make_cfg

    assert plan.threshold(make_cfg("analysis.threshold=195")) == 195  # what a sweep records as given: the user's only
    assert plan.threshold(make_cfg("env=rps")) is None and plan.threshold(make_cfg("env=cartpole")) is None
    assert plan.PAPER_THRESHOLDS["rps"] == 0.9  # "about 2.5x faster to 90% wins"
    table = pd.DataFrame([[0.3, 0.8, 0.95]], columns=[0, 100, 200])
    assert verdict.threshold_for({"dqn": table}, 200, None, "rps") == (0.9, "the paper's")
    level, how = verdict.threshold_for({"dqn": table}, 200, None, "cartpole")
    assert level == pytest.approx(verdict.RELATIVE_THRESHOLD * 0.95) and "best variant's mean" in how
    runs = [SimpleNamespace(data=SimpleNamespace(metrics={naming.random_metric("eval/reward"): 0.34}))]
    with pytest.raises(SystemExit, match=r"threshold 0.3 is at or below the random policy's eval/reward \(0.34"):
        report.above_floor(0.3, "given", runs, "eval/reward")
    assert report.above_floor(0.9, "the paper's", runs, "eval/reward") == (0.9, "the paper's")  # above chance: measured
    level, how = report.above_floor(0.3, "90% of the best variant's mean at step 40", runs, "eval/reward")
    assert level is None and how.startswith("none: 90% of the best variant's mean at step 40, 0.3, is at or below")


def test_a_speed_up_effect_sizes_the_study_on_the_log_ratios():
    logs = np.log([1.11, 1.24, 1.07, 0.88, 1.75, 1.3, 0.95, 1.2])
    spread = logs.std(ddof=1)
    row = {"speedup": float(np.exp(logs.mean())), "speedup_low": 0.9, "speedup_high": 1.6, "speedup_pairs": len(logs),
           "reached": len(logs), "baseline_reached": len(logs), "threshold": 0.9, "baseline": "dqn",
           "speedup_detectable": float(np.exp(stats.detectable(spread, len(logs)))), "speedup_wanted": 1.25,
           "speedup_seeds_for": stats.seeds_for(np.log(1.25), spread)}  # fmt: skip
    text = verdict.speedup_clause(row)
    assert f"{stats.seeds_for(np.log(1.25), spread)} seeds would detect 1.25×" in text
    assert f"the study could detect {np.exp(stats.detectable(spread, len(logs))):.2f}× (80% power)" in text
    assert report.effects("1.25x") == {"speedup_effect": 1.25} and report.effects("10") == {"effect": 10.0}


def test_the_curve_band_is_the_tables_own_t_interval_of_the_mean_at_each_step():
    table = pd.DataFrame({0: [0.0, 1.0, 2.0, 3.0, 4.0], 100: [5.0, 9.0, 6.0, 8.0, 7.0]})
    mean, low, high = stats.curve_band(table)
    for k, step in enumerate(table.columns):
        assert (mean[k], low[k], high[k]) == pytest.approx(stats.mean_ci(table[step]))


def test_the_experiments_description_lists_its_studies_newest_first_and_leaves_a_hand_edited_one_alone(fresh_store, tmp_path):
    from daqn.study import record
    from daqn.tracking.store import Store

    uri, client, experiment, first = fresh_store
    record.present_experiment(Store(client, experiment, uri), "daqn-cartpole", "eval/reward")
    time.sleep(0.01)  # the second study starts later: it is the newer
    second = client.create_run(experiment, run_name="sweep-later", tags={"stage": "sweep"}).info.run_id
    for parent, gain in ((first, 50.0), (second, -50.0)):
        for seed in range(SEEDS):
            add_run(client, experiment, "dqn", seed, [100.0 + seed], steps=[100], parent=parent)
            add_run(client, experiment, "daqn-all", seed, [100.0 + gain + seed * 1.5], steps=[100], parent=parent)
        report.sweep_report(client, parent, "daqn-cartpole", tmp_path / parent)
    description = client.get_experiment(experiment).tags[ui.DESCRIPTION]
    opening, _, rest = description.partition("\n\n")
    assert opening.startswith("Newest verdict: daqn-all: worse than dqn ([sweep-later](")
    assert rest.index("[sweep-later]") < rest.index("[sweep]") < rest.index(record.ABOUT)  # newest first, then the about
    gained = 50.0 + np.mean([0.5 * seed for seed in range(SEEDS)])  # the first study's paired difference
    assert f"- daqn-all vs dqn: {gained:+.2f} [" in rest and f"reward at step 100, {SEEDS} seeds: better than dqn" in rest
    assert ui.run_link(experiment, first) in rest and "Methods side by side" in rest
    shown = {key for key in client.get_experiment(experiment).tags if not key.startswith("mlflow.")}  # the list's Tags column
    assert record.unsigned(description) is not None and shown == set()  # signed within the text, no tag of its own
    for edited in ("Our lab's notes on this experiment.", description.replace("worse than dqn", "worse, we think")):
        client.set_experiment_tag(experiment, ui.DESCRIPTION, edited)  # written anew, or edited in place
        report.sweep_report(client, second, "daqn-cartpole", tmp_path / "again")
        assert client.get_experiment(experiment).tags[ui.DESCRIPTION] == edited


def test_the_experiments_index_leaves_out_its_oldest_studies_where_the_description_would_pass_mlflows_limit(fresh_store):
    from mlflow.utils.validation import MAX_EXPERIMENT_TAG_VAL_LENGTH

    from daqn.study import record

    _, client, experiment, first = fresh_store
    parents = [first]
    for n in range(1, record.SHOWN_STUDIES):
        time.sleep(0.01)  # each started later: the newer
        parents.append(client.create_run(experiment, run_name=f"sweep-{n}", tags={"stage": "sweep"}).info.run_id)
    long_lines = [f"- a game's verdict {k}: " + "x" * 90 for k in range(70)]  # a multi-game study's ~7,000 characters
    for parent in parents:
        record.index_study(client, experiment, parent, "calls", long_lines)
    description = client.get_experiment(experiment).tags[ui.DESCRIPTION]
    assert len(description) <= MAX_EXPERIMENT_TAG_VAL_LENGTH and record.unsigned(description) is not None
    listed = [p for p in parents if ui.run_link(experiment, p) in description]
    assert listed and listed == parents[-len(listed) :] and len(listed) < len(parents)  # the newest kept, the oldest out
