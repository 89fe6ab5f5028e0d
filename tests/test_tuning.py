"""Tuning studies (tune.trials): every arm tuned with the same budget on seeds its test never sees, the
test at each arm's best beside the defaults, a killed study resumed, and bad settings refused first."""

import json
import os
import signal
import subprocess
import uuid

import mlflow
import numpy as np
import optuna
import pytest
from omegaconf import OmegaConf

from daqn.errors import ConfigError
from daqn.study import pruning, tune
from daqn.tracking import sweep, ui
from tests.conftest import CEILING, TINY, make_cfg
from tests.jobs import held_job, run_cli, tiny_run

pytestmark = pytest.mark.integration  # jobs in processes, sweeps, servers

SPACE = "tune.space={agent.lr: {low: 1e-4, high: 1e-2, log: true}, autoencoder.epochs: {low: 1, high: 3}}"


def tuning_args(store, experiment, folder, *extra, arms="dqn,first_layer_all", seeds="0,1", trials=2, steps=40, space=SPACE):
    return ["-m", "env=cartpole", *TINY, f"train.steps={steps}", f"arm={arms}", f"seed={seeds}", f"tracking.uri={store}",
            f"tracking.experiment={experiment}", f"hydra.sweep.dir={folder}", f"tune.trials={trials}",
            "tune.seeds=[100,101]", space, *extra]  # fmt: skip


def optuna_url(store: str) -> str:
    return tune.storage_url(OmegaConf.create({"tune": {"storage": None}}), store)


def studies(store: str) -> dict[str, list]:
    """Each Optuna study's trials, by its arm."""
    found = optuna.get_all_study_summaries(optuna_url(store))
    return {s.user_attrs["arm"]: optuna.load_study(study_name=s.study_name, storage=optuna_url(store)).trials for s in found}


def test_each_arm_is_tuned_with_the_same_budget_then_tested_at_its_best_on_unseen_seeds(own_store, tmp_path):
    store = own_store
    experiment = f"test-tune-{uuid.uuid4().hex[:8]}"
    out = run_cli(*tuning_args(store, experiment, tmp_path / "a"), timeout=CEILING)
    assert out.returncode == 0, out.stderr[-3000:]
    said = out.stdout + out.stderr
    assert "tuning arm=dqn: trial #1 (2 of 2 ended)" in said and "tuning arm=first_layer_all: best of 2 trials" in said
    client = mlflow.MlflowClient(store)
    experiment_id = client.get_experiment_by_name(experiment).experiment_id
    (parent,) = client.search_runs([experiment_id], "tags.stage = 'sweep'")
    trials = studies(store)
    assert sorted(trials) == ["arm=dqn", "arm=first_layer_all"]
    assert all(len(t) == 2 and all(x.state == optuna.trial.TrialState.COMPLETE for x in t) for t in trials.values())
    assert set(trials["arm=dqn"][0].params) == {"agent.lr"}  # plain DQN pretrains nothing: no auto-encoder epochs to tune
    assert set(trials["arm=first_layer_all"][0].params) == {"agent.lr", "autoencoder.epochs"}

    below = f"tags.`mlflow.parentRunId` = '{parent.info.run_id}' and tags.stage = 'tuning'"
    children = client.search_runs([experiment_id], below)
    tuning = {c.data.tags[tune.ARM_TAG]: c for c in children if c.data.tags[tune.ROLE_TAG] == "trials"}
    for arm, child in tuning.items():
        members = client.search_runs([experiment_id], sweep.member_filter(child.info.run_id))
        assert sorted(int(m.data.tags["seed"]) for m in members) == [100, 100, 101, 101]  # 2 trials x the tuning seeds
        assert {a.path for a in client.list_artifacts(child.info.run_id, "tuning")} >= {
            "tuning/trials.csv",
            "tuning/best.json",
            "tuning/optimization_history.png",
            "tuning/param_importances.png",
        }
        best = max(trials[arm], key=lambda t: t.value)
        assert child.data.params["best.agent.lr"] == str(best.params["agent.lr"])
        scores = [tune.score(client, m.info.run_id, "eval/reward", "auc") for m in members
                  if float(m.data.params["agent.lr"]) == best.params["agent.lr"]]  # fmt: skip
        assert best.value == pytest.approx(np.mean(scores))  # the trial's value: its seeds' mean score

    # the storage read with Optuna's own API: each study named in words, its objective named, each trial linked to
    # its MLflow runs and each run to its trial; the trials' runs named by their trial
    for summary in optuna.get_all_study_summaries(optuna_url(store)):
        arm = summary.user_attrs["arm"]
        assert summary.study_name.startswith(f"sweep {arm}: daqn/CartPole300-v1, 40 steps (default, ")
        study = optuna.load_study(study_name=summary.study_name, storage=optuna_url(store))
        assert study.metric_names == ["auc of eval/reward over seeds 100, 101"]
        members = client.search_runs([experiment_id], sweep.member_filter(tuning[arm].info.run_id))
        for trial in study.trials:
            linked = {client.get_run(run_id) for run_id in trial.user_attrs["mlflow_runs"]}
            assert sorted(r.data.tags["seed"] for r in linked) == ["100", "101"]
            for run in linked:
                assert run.data.tags[tune.STUDY_TAG] == summary.study_name and run.data.tags[tune.TRIAL_TAG] == str(trial.number)
                assert run.info.run_name == f"{run.data.tags['method']}-trial{trial.number}-seed{run.data.tags['seed']}"
        assert {r.info.run_id for t in study.trials for r in [client.get_run(i) for i in t.user_attrs["mlflow_runs"]]} == {
            m.info.run_id for m in members
        }
    assert parent.info.run_name == "tune-arm"  # a tuned study's parent says it is tuned

    tested = client.search_runs([experiment_id], sweep.member_filter(parent.info.run_id))
    assert sorted(int(m.data.tags["seed"]) for m in tested) == [0, 0, 1, 1]  # never a tuning seed
    by_method = {m.data.tags["method"]: m for m in tested if m.data.tags["seed"] == "0"}
    lrs = {method: float(m.data.params["agent.lr"]) for method, m in by_method.items()}
    assert lrs["dqn"] == max(trials["arm=dqn"], key=lambda t: t.value).params["agent.lr"]
    assert len({m.data.tags["protocol"] for m in tested}) == 1  # each at its own best, compared as one protocol
    (untuned,) = [c for c in children if c.data.tags[tune.ROLE_TAG] == "untuned"]
    defaults = client.search_runs([experiment_id], sweep.member_filter(untuned.info.run_id))
    assert sorted(int(m.data.tags["seed"]) for m in defaults) == [0, 0, 1, 1]
    assert {float(m.data.params["agent.lr"]) for m in defaults} == {0.001}  # the agent's default

    description = client.get_run(parent.info.run_id).data.tags[ui.DESCRIPTION]
    assert description.startswith("**Tuned**: each method at its best of 2 trials")
    assert "on seeds 100, 101; tested on seeds 0, 1" in description
    best_lr = max(trials["arm=dqn"], key=lambda t: t.value).params["agent.lr"]
    assert "- **arm=dqn** (tuning score " in description and f"`agent.lr={best_lr:.3g}`" in description  # read, not 18 digits
    assert "**Untuned**: every method at the defaults" in description and "**Did tuning change the conclusion?**" in description
    record = json.loads(client.get_run(parent.info.run_id).data.tags[tune.TAG])
    assert record["best"]["arm=dqn"] == max(trials["arm=dqn"], key=lambda t: t.value).params

    again = run_cli(*tuning_args(store, experiment, tmp_path / "b"), timeout=CEILING)  # the same study: nothing runs twice
    assert again.returncode == 0, again.stderr[-3000:]
    assert "tuning arm=dqn: trial" not in again.stdout + again.stderr and again.stdout.count("already finished") == 8
    assert all(len(t) == 2 for t in studies(store).values())

    changed = run_cli(*tuning_args(store, experiment, tmp_path / "c", "tune.objective=final"))
    assert changed.returncode == 2
    assert 'objective: "final" here, "auc" in the study' in changed.stderr and "tune.name=<a new name>" in changed.stderr


def test_a_killed_tuning_study_asks_again_the_trial_it_cut_short_and_resumes(own_store, tmp_path):
    store = own_store
    experiment = f"test-tune-kill-{uuid.uuid4().hex[:8]}"
    args = tuning_args(store, experiment, tmp_path / "a", arms="dqn", seeds="0", trials=1, steps=400)
    said = tmp_path / "first.log"
    with open(said, "w") as log:  # held once a trial's job has trained 200 steps
        job, _ = held_job(200, tmp_path / "gate", *args, log=said, start_new_session=True, stdout=log, stderr=subprocess.STDOUT)
    os.killpg(job.pid, signal.SIGKILL)  # the sweeper and its workers, as a crash would
    job.wait()
    resumed = run_cli(*args, timeout=CEILING)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "tuning arm=dqn: 1 trial(s) a kill cut short asked again: #0" in resumed.stdout + resumed.stderr
    (trials,) = studies(store).values()
    states = [t.state for t in trials]
    assert states == [optuna.trial.TrialState.FAIL, optuna.trial.TrialState.COMPLETE]
    assert trials[1].params == trials[0].params  # the same trial, asked again: its jobs resumed or were reused


def test_a_tuning_study_stopped_by_ctrl_c_leaves_no_run_running_and_counts_the_trials_that_ended(own_store, tmp_path):
    store = own_store
    experiment = f"test-tune-stop-{uuid.uuid4().hex[:8]}"
    args = tuning_args(store, experiment, tmp_path / "a", arms="dqn", seeds="0", trials=1, steps=400)
    said = tmp_path / "first.log"
    with open(said, "w") as log:  # held once a trial's job has trained 200 steps
        job, _ = held_job(200, tmp_path / "gate", *args, log=said, start_new_session=True, stdout=log, stderr=subprocess.STDOUT)
    os.kill(job.pid, signal.SIGINT)  # Ctrl-C
    assert job.wait(timeout=CEILING) != 0
    client = mlflow.MlflowClient(store)
    found = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    assert not [r.info.run_name for r in found if r.info.status == "RUNNING"]
    stages = {r.data.tags.get("stage"): r.info.status for r in found}
    assert stages["sweep"] == stages["tuning"] == stages["dqn"] == "KILLED"  # the parent, the arm's trials, the trial's run
    assert "tuning trials that ended (finished or pruned): 0" in said.read_text()


@pytest.mark.parametrize(
    "override, message",
    [
        ("tune.space={agent.lr: {low: -1e-3, high: 1e-2}}",
         "tune.space.agent.lr reaches -0.001, which a job of arm=dqn refuses: agent.lr=-0.001; it must not be negative"),
        ("tune.space={agent.target_update: {choices: [0.01, 0]}}",
         "tune.space.agent.target_update reaches 0, which a job of arm=dqn refuses"),
        ("tune.seeds=[0,5]", "tune.seeds and the test seeds share seed 0: a method tuned on a seed it is then tested on"),
    ],
)  # fmt: skip
def test_a_value_no_job_would_run_is_one_line_before_any_trial_runs(own_store, tmp_path, override, message):
    store = own_store
    replaced = {"space": override} if override.startswith("tune.space=") else {}
    extra = [] if replaced else [override]
    out = run_cli(*tuning_args(store, "test-tune-bad", tmp_path / "a", *extra, arms="dqn", **replaced))
    assert out.returncode == 2, out.stderr[-2000:]
    errors = [line for line in out.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and message in errors[0], out.stderr[-2000:]
    assert "Launching" not in out.stdout + out.stderr  # no trial ran


@pytest.mark.parametrize(
    "override, message",
    [
        ("tune.space={agent.lrr: {low: 1e-4, high: 1e-2}}",
         "tune.space: agent.lrr is not a setting one can tune; nearest: agent.lr"),
        ("tune.space={agent.lr: {low: 1e-2, high: 1e-4}}", "tune.space.agent.lr: low=0.01 must be below high=0.0001"),
        ("tune.space={agent.lr: {low: 0, high: 1e-2, log: true}}", "a log scale needs low > 0"),
        ("tune.space={agent.lr: {lo: 0, high: 1e-2}}", "give {low: L, high: H}"),
        ("tune.objective=speed", "tune.objective=speed; valid: auc, final"),
        ("tune.trials=0", "tune.trials=0: it must be a whole number of trials per arm, at least 1"),
        ("tune.prune_after=1.0", "tune.prune_after=1.0: it must be the fraction of a trial's steps"),
        ("tune.prune_after=-0.1", "at least 0 and below 1"),
    ],
)  # fmt: skip
def test_a_bad_tuning_setting_names_itself_and_what_is_valid(override, message):
    overrides = [override] if override.startswith("tune.space=") else [override, SPACE]
    config = make_cfg("tune.trials=2", *overrides)
    with pytest.raises(ConfigError) as refused:
        tune.tuning(config)
    assert message in str(refused.value)


def test_a_score_is_the_curve_mean_height_or_its_last_value(store):
    client = mlflow.MlflowClient(store)
    experiment = client.create_experiment(f"test-score-{uuid.uuid4().hex[:8]}")
    run = client.create_run(experiment).info.run_id
    steps, values = [0, 100, 300], [10.0, 30.0, 20.0]
    for step, value in zip(steps, values, strict=True):
        client.log_metric(run, "eval/reward", value, step=step)
    assert tune.score(client, run, "eval/reward", "final") == values[-1]
    assert tune.score(client, run, "eval/reward", "auc") == pytest.approx(np.trapezoid(values, steps) / steps[-1])


def test_a_stored_study_with_other_settings_is_named_not_resumed():
    wanted = {"trials": 30, "objective": "auc", "space": {"agent.lr": {"low": 1e-4}}}
    tune.resumable({}, wanted, "new")  # nothing stored: a new study
    tune.resumable(dict(wanted), wanted, "same")
    with pytest.raises(ConfigError, match=r"trials: 30 here, 20 in the study.*tune.name=<a new name>"):
        tune.resumable(wanted | {"trials": 20}, wanted, "old")


def hopeless_trial(storage: str, name: str, steps=(20,)) -> optuna.trial.Trial:
    """A study with five finished trials scoring 100 at `steps`, and a new trial asked beside them."""
    study = optuna.create_study(study_name=name, storage=storage, direction="maximize")
    for _ in range(5):
        done = study.ask()
        for step in steps:
            done.report(100.0, step)
        study.tell(done, 100.0)
    return study.ask()


def test_a_trial_job_behind_the_others_is_pruned_and_its_siblings_stop_too(tmp_path):
    storage, name = f"sqlite:///{tmp_path}/optuna.db", "prune"
    trial = hopeless_trial(storage, name)
    logged = []

    def job(index: int):
        which = {"study": name, "number": trial.number, "seeds": [0, 1]}
        cfg = make_cfg("tune.pruner=median", f"tune.storage={storage}", "train.steps=40", f"seed={index}")
        cfg.tune.trial = which
        return pruning.watched(lambda metrics, step: logged.append((index, step)), cfg, "sqlite:///unused.db")

    first, second = job(0), job(1)
    first({"eval/reward": 1.0}, 0)  # the untrained network's evaluation: never compared
    with pytest.raises(pruning.Pruned, match="is behind the other trials'"):
        first({"eval/reward": 1.0}, 20)  # far below the finished trials' 100 at the same step
    with pytest.raises(pruning.Pruned, match="another seed of its trial was pruned"):
        second({"eval/reward": 500.0}, 20)  # its sibling was pruned: it stops at its next evaluation
    assert logged == [(0, 0), (0, 20), (1, 20)]  # each evaluation is logged before the pruner sees it


def trial_job(storage: str, name: str, trial: optuna.trial.Trial, logged, *overrides: str, earlier=()):
    """Seed 0's watched metric logging for `trial`, each call kept in `logged`."""
    cfg = make_cfg("tune.pruner=median", f"tune.storage={storage}", "train.steps=40", *overrides)
    cfg.tune.trial = {"study": name, "number": trial.number, "seeds": [0]}
    return pruning.watched(lambda metrics, step: logged.append(step), cfg, "sqlite:///unused.db", lambda metric: earlier)


def test_no_trial_is_pruned_before_prune_after_of_its_steps(tmp_path):
    storage = f"sqlite:///{tmp_path}/optuna.db"
    trial, logged = hopeless_trial(storage, "warm-up", steps=(20, 30)), []
    job = trial_job(storage, "warm-up", trial, logged, "tune.prune_after=0.75")  # pruning from step 30 of 40
    job({"eval/reward": 1.0}, 0)
    job({"eval/reward": 1.0}, 20)  # far behind the finished trials, but within its first 75%
    with pytest.raises(pruning.Pruned, match="up to step 30 is behind the other trials'"):
        job({"eval/reward": 1.0}, 30)
    assert logged == [0, 20, 30]


def test_a_trial_at_its_last_evaluation_is_never_pruned(tmp_path):
    storage = f"sqlite:///{tmp_path}/optuna.db"
    trial, logged = hopeless_trial(storage, "last", steps=(40,)), []
    trial_job(storage, "last", trial, logged)({"eval/reward": 1.0}, 40)  # train.steps=40: its budget is spent, a result
    assert logged == [40] and optuna.load_study(study_name="last", storage=storage).trials[-1].intermediate_values == {}


def test_the_pruner_judges_the_curve_so_far_not_one_evaluation(tmp_path):
    """A trial that scored well until one poor evaluation is not pruned for it: what it reports is the
    objective of its curve up to the step (auc: its mean height), the score it would get if it ended there."""
    storage = f"sqlite:///{tmp_path}/optuna.db"
    study = optuna.create_study(study_name="so-far", storage=storage, direction="maximize")
    for _ in range(5):  # five finished trials whose curves reached a mean height of 50 by step 20
        done = study.ask()
        done.report(50.0, 20)
        study.tell(done, 50.0)
    trial, logged = study.ask(), []
    job = trial_job(storage, "so-far", trial, logged, earlier=[(0, 100.0), (10, 100.0)])  # a resumed run's first points
    job({"eval/reward": 20.0}, 20)  # alone, far below 50; its curve so far: (100 + 100)/2 * 10 + (100 + 20)/2 * 10 over 20
    reported = optuna.load_study(study_name="so-far", storage=storage).trials[-1].intermediate_values
    assert reported == {20: pytest.approx(np.trapezoid([100.0, 100.0, 20.0], [0, 10, 20]) / 20)}


def test_a_pruned_job_ends_its_run_killed_and_says_so(store):
    storage = tune.storage_url(OmegaConf.create({"tune": {"storage": None}}), store)
    name = f"prune-{uuid.uuid4().hex[:8]}"
    trial = hopeless_trial(storage, name)
    which = f"tune.trial={{study:{name},number:{trial.number},seeds:[0]}}"
    result, client = tiny_run(store, "env=cartpole", "pretrain=none", "tune.pruner=median", which)
    assert "pruned" in result
    run = client.get_run(result["run_id"])
    assert run.info.status == "KILLED" and "behind the other trials'" in run.data.tags["pruned"]


@pytest.mark.unit
def test_a_study_killed_in_its_start_up_trials_asks_only_new_settings_when_resumed(tmp_path):
    """Killed with trial #0 told and #1 running, then resumed, as the sweeper does it: #1 is asked again with its own
    settings and every later trial's are new; as many distinct settings as the same study uninterrupted."""
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    space = {"agent.lr": optuna.distributions.FloatDistribution(1e-4, 1e-2, log=True),
             "agent.batch_size": optuna.distributions.IntDistribution(16, 128)}  # fmt: skip

    def ask(study):
        return study.ask(space)

    whole = tune.open_study("uninterrupted", storage)
    for _ in range(4):
        whole.tell(ask(whole), 1.0)
    uninterrupted = {tuple(t.params.items()) for t in whole.trials}

    study = tune.open_study("killed", storage)
    study.tell(ask(study), 1.0)
    running = ask(study)  # the kill: never told
    resumed = tune.open_study("killed", storage)
    assert tune.ask_again_what_a_kill_cut_short(resumed) == [running.number]
    again = ask(resumed)
    assert again.params == running.params  # the trial cut short, asked again
    resumed.tell(again, 1.0)
    for _ in range(2):
        resumed.tell(ask(resumed), 1.0)
    told = [t for t in resumed.trials if t.state == optuna.trial.TrialState.COMPLETE]
    settings = [tuple(t.params.items()) for t in told]
    assert len(told) == 4 and len(set(settings)) == len(settings) == len(uninterrupted)  # no draw replayed
    assert tune.open_study("uninterrupted", storage).trials[0].params == whole.trials[0].params  # the same draws anew


@pytest.mark.unit
def test_a_trials_tuning_seeds_reach_the_launcher_as_one_lockstep_job():
    """The jobs of one trial differ only in their seed, so `launch.seeds_per_process` groups them: the launcher
    receives one job per trial, training its three tuning seeds in lockstep (and fitting their auto-encoders as one)."""
    from hydra.core.utils import JobReturn, JobStatus

    from hydra_plugins.daqn_study_sweeper import _grouping
    from hydra_plugins.daqn_study_sweeper._tuning import Arm

    study = optuna.create_study(study_name="grouped", direction="maximize")
    space = (tune.Dimension("agent.lr", 1e-4, 1e-2, log=True),)
    arm = Arm(["arm=daqn"], "arm=daqn", space, study, "parent", "token")
    trials = [study.ask({d.key: d.distribution() for d in space}) for _ in range(2)]
    jobs = [job for trial in trials for job in arm.jobs(trial, [100, 101, 102])]
    received = []

    class Launcher:
        def launch(self, batch, initial_job_idx):
            received.extend(batch)
            answers = []
            for overrides in batch:
                answer = JobReturn(overrides=overrides, status=JobStatus.COMPLETED)
                answer._return_value = [{"seed": s} for s in (100, 101, 102)]
                answers.append(answer)
            return answers

    results = _grouping.wrap(Launcher(), 3).launch(jobs, 0)
    assert len(received) == 2  # one job per trial
    for trial, job in zip(trials, received, strict=True):
        assert "launch.group=[100,101,102]" in job and f"number:{trial.number}" in next(o for o in job if "tune.trial" in o)
    assert [r.return_value["seed"] for r in results] == [100, 101, 102] * 2  # one answer per seed, as asked
