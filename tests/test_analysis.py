import mlflow
import numpy as np
import pytest
from mlflow.artifacts import list_artifacts
from scipy import stats as scipy_stats

from analysis import frame, report, stats

STEPS = [0, 100, 200]
SHAPES = {"dqn": [0.0, 50.0, 100.0], "daqn-all": [0.0, 100.0, 150.0]}  # per-step base value
SEEDS = 5


@pytest.fixture(scope="module")
def synthetic_store(tmp_path_factory):
    """A store with a sweep parent and known curves: value = base(step) + seed."""
    uri = f"sqlite:///{tmp_path_factory.mktemp('analysis') / 'mlflow.db'}"
    client = mlflow.MlflowClient(uri)
    experiment = client.create_experiment("daqn-cartpole")
    parent = client.create_run(experiment, run_name="sweep", tags={"stage": "sweep"}).info.run_id
    for method, base in SHAPES.items():
        for seed in range(SEEDS):
            tags = {
                "stage": "dqn",
                "method": method,
                "env": "cartpole",
                "seed": str(seed),
                "sweep_id": "s1",
                "mlflow.parentRunId": parent,
            }
            run = client.create_run(experiment, run_name=f"{method}-seed{seed}", tags=tags).info.run_id
            for step, value in zip(STEPS, base, strict=False):
                client.log_metric(run, "eval/reward", value + seed, step=step)
            client.set_terminated(run)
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
    assert 0.3 < (high - low) / (2 * t_half_width) < 1.2  # a percentile bootstrap is narrower than t at n=5, not wildly
    assert stats.iqm(values) == pytest.approx(scipy_stats.trim_mean(values, 0.25))
    _, better = stats.value_at(tables["daqn-all"], 200)
    assert stats.probability_of_improvement_ci(better, values) == (1.0, 1.0, 1.0)  # every pair improves: no doubt left
    point, low, high = stats.probability_of_improvement_ci(values + 2, values)  # overlapping samples
    assert point == pytest.approx(np.mean([(x > y) + 0.5 * (x == y) for x in values + 2 for y in values]))
    assert 0 < low < point < high <= 1
    assert stats.probability_of_improvement(values, values) == pytest.approx(0.5)


def test_steps_to_threshold_and_speedup(synthetic_store):
    uri, _ = synthetic_store
    tables = stats.curves(frame.load(uri, ["daqn-cartpole"]), "eval/reward")
    # mean curves: dqn 2, 52, 102; daqn 2, 102, 152 -> 99 is reached at 200 and 100
    assert stats.steps_to_ci(tables["dqn"], 99.0)[0] == 200
    assert stats.steps_to_ci(tables["daqn-all"], 99.0)[0] == 100
    assert stats.speedup_ci(tables["dqn"], tables["daqn-all"], 99.0) == (2.0, 2.0, 2.0)
    assert stats.steps_to(tables["dqn"], 1e9) == np.inf
    assert np.isnan(stats.speedup_ci(tables["dqn"], tables["daqn-all"], 1e9)[0])


def test_report_writes_figures_and_tables_and_logs_them_to_the_parent(synthetic_store, tmp_path):
    uri, parent = synthetic_store
    results = report.main(
        ["--experiment", "daqn-cartpole", "--sweep-id", "s1", "--threshold", "99", "--out", str(tmp_path), "--tracking-uri", uri]
    )
    assert {p.name for p in tmp_path.iterdir()} >= {"curves.png", "curves.pdf", "results.md", "results.csv", "runs.csv"}
    by_method = results.set_index("method")
    assert by_method.loc["daqn-all", "speedup"] == 2.0
    assert by_method.loc["dqn", "paper"] == 176.8  # the paper's number sits beside ours
    table = (tmp_path / "results.md").read_text()
    assert "| daqn-all | 5 |" in table and "189.6 @ 3000" in table
    logged = {a.path for a in list_artifacts(run_id=parent, artifact_path="analysis", tracking_uri=uri)}
    assert "analysis/curves.png" in logged and "analysis/results.md" in logged


def test_preexperiment_runs_feed_the_classifier_table(tmp_path):
    from hydra import compose, initialize_config_dir

    from analysis import classifier
    from daqn import preexperiment
    from tests.conftest import CONF

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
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


def test_ablation_variants_of_one_method_stay_apart(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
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
    by_variant = results.set_index("method")
    assert by_variant.loc["daqn-all[pretrain.samples=100]", "mean"] == 11.0
    assert by_variant.loc["daqn-all[pretrain.samples=10000]", "mean"] == 91.0
    assert by_variant.loc["daqn-all[pretrain.samples=100]", "paper"] == 189.6  # the method's paper number


def test_variant_label_comes_from_what_the_sweep_varies():
    from hydra import compose, initialize_config_dir

    from daqn.tracking.naming import sweep_overrides, variant_name
    from tests.conftest import CONF

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["sweeps=ablation_corpus_size"], return_hydra_config=True)
    swept = sorted(sweep_overrides(cfg))
    assert swept == ["pretrain.samples", "seed"]
    job = ["sweeps=ablation_corpus_size", "threads=1", "pretrain.samples=100", "seed=3"]
    assert variant_name("daqn-all", swept, job) == "daqn-all[pretrain.samples=100]"
    assert variant_name("dqn", ["arm", "seed"], ["arm=dqn", "seed=0"]) == "dqn"  # methods and seeds: the method
