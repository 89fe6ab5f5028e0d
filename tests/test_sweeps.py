"""End to end, a study: multiruns under one parent run, failing and reused jobs, killed sweeps adopted again."""

import json
import re
import subprocess
import sys
import time
import uuid
from pathlib import Path

import mlflow
import numpy as np
import pytest
from mlflow.entities import ViewType

from analysis import stats, verdict
from daqn.study import record, sweep_run
from daqn.tracking import sweep, ui
from tests import warm
from tests.conftest import CEILING, ROOT, TINY, make_cfg
from tests.jobs import alive, held_job, run_cli, workers_of

pytestmark = pytest.mark.integration  # jobs in processes, sweeps, servers


def test_multirun_sweep_puts_every_job_under_one_parent_run_and_counts_the_jobs_it_reused(store, tmp_path):
    experiment = f"test-sweep-{uuid.uuid4().hex[:8]}"
    common = ["env=cartpole", "pretrain=none", *TINY, f"tracking.uri={store}", f"tracking.experiment={experiment}"]
    earlier = run_cli(*common, "seed=0", "semantics=keras_rl", f"hydra.run.dir={tmp_path / 'single'}")
    assert earlier.returncode == 0, earlier.stderr[-3000:]
    out = run_cli(*common, "-m", "seed=0,1", "semantics=keras_rl,standard", f"hydra.sweep.dir={tmp_path}")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "already finished" in out.stdout  # the earlier job: found, not run again
    client = mlflow.MlflowClient(store)
    runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    parents = [r for r in runs if r.data.tags.get("stage") == "sweep"]
    children = [r for r in runs if r.data.tags.get("stage") == "dqn"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    parent = parents[0]
    assert sorted(r.info.run_name for r in children) == ["dqn-seed0", "dqn-seed0", "dqn-seed1", "dqn-seed1"]
    # every job's run is a member, the reused one too, labelled as this sweep labels its variant
    member, label = sweep.member_tag(parent.info.run_id), sweep.variant_tag(parent.info.run_id)
    assert all(r.data.tags.get(member) == "member" for r in children)
    assert sorted(r.data.tags[label] for r in children) == sorted(["dqn[semantics=keras_rl]", "dqn[semantics=standard]"] * 2)
    jobs = sweep.jobs_of(client, parent.info.run_id)
    assert sorted(how for _, _, how in jobs) == ["ran", "ran", "ran", "reused"]
    assert {run_id for _, run_id, _ in jobs} == {r.info.run_id for r in children}
    assert parent.data.tags["jobs"] == "4: 3 ran, 1 reused (jobs.csv)" and not any(k.startswith("job.") for k in parent.data.tags)
    # the method stays derived; what the sweep varies besides seeds labels the variant the analysis groups by
    assert {r.data.tags["method"] for r in children} == {"dqn"}
    ran_here = [r for r in children if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert len(ran_here) == 3 and {r.data.tags["sweep_id"] for r in ran_here} == {parent.data.tags["sweep_id"]}
    assert "the sweep's parent run, mlflow ui --backend-store-uri" in out.stdout and "workflowType=machine_learning" in out.stdout
    # a line per job as it ends, counted; each job's own lines in its log
    counted = [line for line in out.stdout.splitlines() if re.match(r"\[\d/4\] dqn(\[semantics=\w+\])? seed \d: ", line)]
    assert sorted(line[:5] for line in counted) == ["[1/4]", "[2/4]", "[3/4]", "[4/4]"], out.stdout[-3000:]
    assert sum("at DQN step 40" in (tmp_path / str(n) / "run.log").read_text() for n in range(4)) == 3  # one reused

    # the parent carries the study: the verdict first, overrides as params, the analysis, per-variant summaries
    assert parent.data.params["seed"] == "0,1" and parent.data.params["semantics"] == "keras_rl,standard"
    assert parent.data.params["train.steps"] == "40"
    description = parent.data.tags[ui.DESCRIPTION]
    assert description.startswith("_2 protocols, each compared on its own") and "**Verdict**" in description
    assert "`seed` over 0,1, `semantics` over keras_rl,standard" in description
    assert {a.path for a in client.list_artifacts(parent.info.run_id, "analysis")} >= {
        "analysis/curves-" + children[0].data.tags["protocol"][:8] + ".png",
        "analysis/verdict.md",
        "analysis/results.md",
        "analysis/results.csv",
    }
    for variant in ("dqn[semantics=keras_rl]", "dqn[semantics=standard]"):
        name = verdict.metric_name(variant)
        assert parent.data.metrics[f"{name}/seeds"] == 2  # the reused seed counts
        finals = [r.data.metrics["eval/reward"] for r in children if r.data.tags[label] == variant]
        rounded = round(np.mean(finals), stats.decimals(float("nan"), np.mean(finals)))  # 2 seeds: no interval
        assert parent.data.metrics[f"{name}/eval/reward"] == pytest.approx(rounded)
    assert "the sweep's parent run, " in out.stdout and "\nVerdict on CartPole" in out.stdout  # plain text on a terminal
    assert "**" not in out.stdout.partition("\nVerdict on")[2].partition("The table, figures")[0]
    # the experiment opens as a runs table, with a saved view comparing methods, linked from its description
    experiment = client.get_experiment(parent.info.experiment_id)
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    view = json.loads(experiment.tags[ui.view_tag(record.VIEW_KEY)])
    assert view["searchFilter"] == "tags.stage = 'dqn' and tags.replicate = 'newest'"
    assert [key["groupByData"] for key in view["groupBy"]["groupByKeys"]] == ["protocol", "variant"]
    assert "metrics.`eval/reward`" in view["selectedColumns"]
    assert ui.experiment_link(experiment.experiment_id, viewStateShareKey=record.VIEW_KEY) in experiment.tags[ui.DESCRIPTION]


def test_paper_sweep_definition_runs_every_arm_in_parallel_and_survives_a_failing_job(store, tmp_path):
    experiment = f"test-sweepdef-{uuid.uuid4().hex[:8]}"
    out = run_cli(
        "-m",
        "sweeps=cartpole_paper",
        "launch.parallel=2",  # a failing job in a worker process, as the paper sweep runs them
        "seed=0",
        "agent.lr=0.001,-1",
        *TINY,
        f"tracking.uri={store}",
        f"tracking.experiment={experiment}",
        f"hydra.sweep.dir={tmp_path}",
    )
    assert out.returncode == 1  # the jobs with a negative learning rate fail, one line each …
    failed_lines = [line for line in out.stderr.splitlines() if line.startswith("error: job #")]
    assert len(failed_lines) == 3 and all("agent.lr=-1" in line and "it must not be negative" in line for line in failed_lines)
    assert "Traceback" not in out.stderr
    client = mlflow.MlflowClient(store)
    runs = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    dqn_runs = [r for r in runs if r.data.tags.get("stage") == "dqn"]
    assert sorted(r.data.tags["method"] for r in dqn_runs) == ["daqn-all", "dqn", "first-layer-all"]  # … the others run …
    assert {r.info.status for r in dqn_runs} == {"FINISHED"} and {r.data.params["agent.lr"] for r in dqn_runs} == {"0.001"}
    assert len([r for r in runs if r.data.tags.get("stage") == "autoencoder"]) == 1  # … the refused jobs trained nothing …
    parent = next(r for r in runs if r.data.tags.get("stage") == "sweep")
    failures = [v for k, v in parent.data.tags.items() if k.startswith("failed_job.")]
    assert len(failures) == 3 and all(
        "agent.lr=-1" in f and "it must not be negative" in f for f in failures
    )  # … and are recorded
    assert parent.info.status == "FAILED"
    assert parent.data.tags[ui.DESCRIPTION].startswith("**3 jobs failed**; the verdict covers the others:\n- job #")


def test_the_sweep_parent_callback_outlives_a_store_that_went_away(monkeypatch, caplog):
    from types import SimpleNamespace

    from mlflow.exceptions import MlflowException

    from daqn.tracking import store, sweep

    def gone(*args, **kwargs):
        raise MlflowException("API request to http://tracking:5000 failed: connection refused")

    monkeypatch.setattr(sweep, "job_context", lambda uri, token: sweep.JobContext("multirun/x", "parent-id", []))
    monkeypatch.setattr(store, "client_for", gone)
    failed = SimpleNamespace(status=SimpleNamespace(name="FAILED"), _return_value=RuntimeError("boom"), overrides=["seed=1"])
    sweep_run.SweepParentRun().on_job_end(make_cfg(), failed)
    sweep_run.SweepParentRun._close(SimpleNamespace(get_run=gone), "parent-id", "daqn-cartpole", Path("unused"))
    assert "could not record the failed job on its sweep's parent run" in caplog.text and "RuntimeError: boom" in caplog.text
    assert "parent run parent-id left RUNNING" in caplog.text


def broken_report(*args):
    raise TypeError("a bug in a report callback")


@pytest.mark.parametrize(
    "report, error",
    [("tests.test_sweeps.broken_report", "TypeError: a bug in a report callback"),
     ("analysis.no_such_module.sweep_report", "ImportError: Error loading 'analysis.no_such_module.sweep_report'")],
)  # fmt: skip
def test_a_report_that_raises_anything_is_named_on_the_parent_which_still_closes(store, tmp_path, report, error):
    client = mlflow.MlflowClient(store)
    experiment = client.create_experiment(f"test-report-{uuid.uuid4().hex[:8]}")
    run = client.create_run(experiment)
    client.create_run(experiment, tags={sweep.member_tag(run.info.run_id): "member"})  # a job of it ran
    sweep_run.SweepParentRun._close(client, run.info.run_id, "unused", tmp_path, report)
    after = client.get_run(run.info.run_id)
    assert after.info.status == "FINISHED" and after.data.tags["report_error"].startswith(error)


def test_a_sweep_killed_with_its_parent_stops_its_workers_and_a_rerun_adopts_the_parent(store, tmp_path):
    experiment = f"test-adopt-{uuid.uuid4().hex[:8]}"
    client = mlflow.MlflowClient(store)
    command = [sys.executable, "run.py", "-m", "env=cartpole", "pretrain=none", "seed=0,1", "launch.parallel=2", "threads=1",
               "train.steps=400", "train.log_every=50", "eval.every=400", "eval.episodes=2",
               f"tracking.uri={store}", f"tracking.experiment={experiment}"]  # fmt: skip
    # both jobs training, held at step 200
    sweep_job, _ = held_job(200, tmp_path / "gate", *command[2:], f"hydra.sweep.dir={tmp_path / 'a'}", jobs=2,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    workers = workers_of(sweep_job.pid)
    assert len(workers) == 2
    sweep_job.kill()  # kill -9 of the sweep: its joblib workers must not train on
    sweep_job.wait()
    experiment_id = client.get_experiment_by_name(experiment).experiment_id
    deadline = time.monotonic() + CEILING
    while time.monotonic() < deadline and any(
        r.info.status == "RUNNING" for r in client.search_runs([experiment_id], "tags.stage = 'dqn'")
    ):
        time.sleep(0.5)
    assert {r.info.status for r in client.search_runs([experiment_id], "tags.stage = 'dqn'")} == {"KILLED"}
    deadline = time.monotonic() + CEILING
    while time.monotonic() < deadline and any(map(alive, workers)):
        time.sleep(0.5)
    assert not any(map(alive, workers))  # the workers themselves are gone, not only their runs

    parents = client.search_runs([experiment_id], "tags.stage = 'sweep'")
    assert len(parents) == 1 and parents[0].info.status == "RUNNING"  # as the kill left it

    # the same sweep launched otherwise (its jobs in its own process: how a sweep is launched is not what it is)
    relaunched = [*command, "launch.parallel=1", f"hydra.sweep.dir={tmp_path / 'b'}"]
    again = warm.run(relaunched, cwd=ROOT, capture_output=True, text=True, timeout=CEILING)
    assert again.returncode == 0, again.stderr[-3000:]
    parents = client.search_runs([experiment_id], "tags.stage = 'sweep'")
    assert [p.info.run_id for p in parents] == [parents[0].info.run_id] and parents[0].info.status == "FINISHED"
    assert parents[0].data.metrics["dqn/seeds"] == 2  # the whole analysis, on the adopted parent
    finished = client.search_runs([experiment_id], "tags.stage = 'dqn' and attributes.status = 'FINISHED'")
    assert len(finished) == 2 and all(r.data.tags[sweep.member_tag(parents[0].info.run_id)] == "member" for r in finished)


def test_a_sweep_that_stops_before_its_first_job_leaves_no_parent_run(store, tmp_path):
    experiment = f"test-no-first-job-{uuid.uuid4().hex[:8]}"
    args = ["-m", "pretrain=none,backgroud", "seed=0", *TINY, f"tracking.uri={store}", f"tracking.experiment={experiment}",
            f"hydra.sweep.dir={tmp_path / 'sweep'}"]  # fmt: skip
    out = run_cli(*args)
    assert out.returncode != 0 and "pretrain=backgroud: no such option" in out.stderr
    client = mlflow.MlflowClient(store)
    made = client.get_experiment_by_name(experiment)
    left = client.search_runs([made.experiment_id], "tags.stage = 'sweep'") if made else []
    assert not left, [(r.info.run_name, r.info.status) for r in left]  # none FINISHED saying a verdict will come
    trashed = client.search_runs([made.experiment_id], "tags.stage = 'sweep'", run_view_type=ViewType.DELETED_ONLY)
    assert [r.info.status for r in trashed] == ["FAILED"]  # restored from the trash, it says it did not run
