"""K seeds trained in lockstep (daqn.dqn.loop.train of K seats, their learning batched by daqn.dqn.lockstep) are K
replicates: each takes the steps its own single-seed run takes, its checkpoints are a single-seed run's, and a seed
that fails drops out alone."""

import copy
import subprocess
import sys
import uuid

import mlflow
import numpy as np
import pytest
import torch
from omegaconf import DictConfig

from daqn import envs, pipeline, validation
from daqn.dqn import loop
from daqn.dqn import state as dqn_state
from daqn.errors import SeedsFailed
from daqn.evaluate import Together
from daqn.tracking import sweep
from tests import warm
from tests.conftest import CEILING, ROOT, TINY, make_cfg
from tests.jobs import RESUMABLE, held_job, history, run_cli

SEEDS = (0, 1, 2)
TOLERANCE = 1e-4  # weights after a few hundred updates: float rounding of batched against separate products
# (overrides, steps): CartPole as the paper ran it (keras-rl: soft target updates, episode-end updates) and
# MinAtar as MinAtar runs it (standard loop, hard target copies, centered RMSprop, a conv network)
CASES = {
    "cartpole keras_rl": (["env=cartpole", "agent.warmup=20", "agent.batch_size=8"], 300),
    "minatar standard": (["env=minatar", "agent.warmup=20", "agent.batch_size=8", "agent.target_update=25"], 120),
}


def config(case: str) -> tuple[DictConfig, int]:
    overrides, steps = CASES[case]
    return make_cfg("pretrain=none", *overrides), steps


def probe(cfg: DictConfig):
    """A test as cheap as a forward pass: the Q-values of fixed observations, a function of the weights alone."""
    game = envs.plugin(cfg.env).make()
    observations = torch.as_tensor(np.stack([game.reset(seed=100 + i)[0] for i in range(4)]))
    return lambda qnet: {"eval/q": float(qnet(observations).detach().sum())}


def seat(cfg: DictConfig, seed: int, logged: list, saved: list | None = None, episodes: bool = False) -> loop.Seat:
    """A seed's seat, tested by `probe`, or with `episodes` by its env's own greedy test episodes (a group plays
    them together, evaluate.Together)."""
    plugin = envs.plugin(cfg.env)
    game = plugin.make()
    qnet = pipeline.initial_qnetwork(cfg.env.network, cfg.semantics.init, seed, game)
    state = dqn_state.init_state(qnet, game, cfg.agent, cfg.semantics, seed)
    checkpoint = None if saved is None else (lambda s: saved.append(copy.deepcopy(s.state_dict())))
    evaluate = plugin.evaluator(cfg.eval, seed) if episodes else probe(cfg)
    return loop.Seat(state, game, evaluate, lambda m, s: logged.append((s, m)), seed, checkpoint)


def schedule(steps: int, checkpoint_every: int = 0) -> dqn_state.Schedule:
    return dqn_state.Schedule(steps, eval_every=steps // 3, log_every=steps // 3, checkpoint_every=checkpoint_every)


def alone(cfg: DictConfig, one: loop.Seat, steps: int, checkpoint_every: int = 0) -> dqn_state.TrainState:
    loop.train([one], cfg.agent, cfg.semantics, schedule(steps, checkpoint_every))
    return one.state


def group(cfg: DictConfig, seats: list[loop.Seat], steps: int, checkpoint_every: int = 0) -> tuple[list[int], dict]:
    failures: dict[int, Exception] = {}
    finished = loop.train(seats, cfg.agent, cfg.semantics, schedule(steps, checkpoint_every), failures.__setitem__)
    return finished, failures


def assert_same_run(mine: dqn_state.TrainState, theirs: dqn_state.TrainState, mine_logged: list, theirs_logged: list) -> None:
    assert (mine.step, mine.updates, mine.episodes) == (theirs.step, theirs.updates, theirs.episodes)
    assert mine.replay.state_dict()["action"].tolist() == theirs.replay.state_dict()["action"].tolist()
    for (name, a), b in zip(mine.qnet.state_dict().items(), theirs.qnet.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, atol=TOLERANCE, rtol=TOLERANCE, msg=lambda m, name=name: f"{name}: {m}")
    torch.testing.assert_close(mine.target.state_dict(), theirs.target.state_dict(), atol=TOLERANCE, rtol=TOLERANCE)
    assert [s for s, _ in mine_logged] == [s for s, _ in theirs_logged]
    for (_, a), (_, b) in zip(mine_logged, theirs_logged, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            if not key.startswith("perf/"):
                assert a[key] == pytest.approx(b[key], rel=1e-3, abs=1e-3), key


@pytest.mark.parametrize("episodes", [False, True], ids=["probed", "test episodes"])
@pytest.mark.parametrize("case", CASES)
def test_each_seed_of_a_group_takes_the_steps_of_its_own_run(case, episodes, caplog):
    """With its env's test episodes, the group plays every seed's together: each seed's scores are its own run's."""
    cfg, steps = config(case)
    single_logs: list[list] = [[] for _ in SEEDS]
    singles = [alone(cfg, seat(cfg, seed, single_logs[i], episodes=episodes), steps) for i, seed in enumerate(SEEDS)]
    group_logs: list[list] = [[] for _ in SEEDS]
    seats = [seat(cfg, seed, group_logs[i], episodes=episodes) for i, seed in enumerate(SEEDS)]
    assert (Together.of([s.evaluate for s in seats], [s.state.qnet for s in seats]) is not None) == episodes
    finished, failures = group(cfg, seats, steps)
    assert finished == list(range(len(SEEDS))) and not failures
    assert "joint evaluation failed" not in caplog.text  # played together, not seed by seed after a failure
    assert singles[0].updates > 50  # enough learning to tell the seeds apart
    for i in range(len(SEEDS)):
        assert_same_run(seats[i].state, singles[i], group_logs[i], single_logs[i])
    first_layers = [next(iter(s.state.qnet.state_dict().values())) for s in seats]
    assert not torch.equal(first_layers[0], first_layers[1])  # replicates, not copies of one


def test_a_seeds_checkpoint_from_a_group_resumes_alone_and_a_single_runs_resumes_in_a_group_at_another_step():
    cfg, steps = config("cartpole keras_rl")
    whole_logs: list[list] = [[] for _ in SEEDS]
    wholes = [alone(cfg, seat(cfg, seed, whole_logs[i]), steps) for i, seed in enumerate(SEEDS)]
    # seed 1 was checkpointed by a single-seed run: it joins the group at its own step, the others from 0
    saved: list = []
    alone(cfg, seat(cfg, 1, [], saved), steps, checkpoint_every=100)
    seats = [seat(cfg, seed, []) for seed in SEEDS]
    seats[1].state.load_state_dict(saved[0])
    assert 100 <= seats[1].state.step < steps
    grouped_saves: list = []
    seats[2].checkpoint = lambda s: grouped_saves.append(copy.deepcopy(s.state_dict()))
    finished, _ = group(cfg, seats, steps, checkpoint_every=100)
    assert finished == [0, 1, 2]
    for i in range(len(SEEDS)):
        assert_same_run(seats[i].state, wholes[i], [], [])
    # seed 2's checkpoint from the group resumes in a single-seed run to the same end
    first = grouped_saves[0]
    assert all(t._base is None for t in first["qnet"].values())  # its own weights, not views of the group's
    resumed = seat(cfg, 2, [])
    resumed.state.load_state_dict(first)
    assert_same_run(alone(cfg, resumed, steps), wholes[2], [], [])


def test_a_seed_that_fails_drops_out_alone_and_the_others_finish_as_their_own_runs():
    cfg, steps = config("minatar standard")
    logs: list[list] = [[] for _ in SEEDS]
    singles = [alone(cfg, seat(cfg, seed, logs[i]), steps) for i, seed in enumerate(SEEDS)]
    seats = [seat(cfg, seed, []) for seed in SEEDS]

    def diverges(qnet):
        if seats[1].state.step >= steps // 3:
            return {"eval/q": float("nan")}
        return {"eval/q": 0.0}

    seats[1].evaluate = diverges
    finished, failures = group(cfg, seats, steps)
    assert finished == [0, 2] and list(failures) == [1]
    assert isinstance(failures[1], FloatingPointError) and "eval/q is nan" in str(failures[1])
    assert seats[1].state.step == steps // 3
    for i in (0, 2):
        assert_same_run(seats[i].state, singles[i], [], [])


def histories_close(mine: dict, theirs: dict, until: float = float("inf")) -> None:
    """Every metric at the same steps (no gap, no repeat), and the same values within rounding up to step `until`:
    batched products round otherwise than separate ones, and after enough updates a test episode goes another way."""
    assert mine.keys() == theirs.keys()
    for key in mine:
        assert [s for s, _ in mine[key]] == [s for s, _ in theirs[key]], key
        early = [(v, w) for (s, v), (_, w) in zip(mine[key], theirs[key], strict=True) if s <= until]
        assert [v for v, _ in early] == pytest.approx([w for _, w in early], rel=1e-3, abs=1e-3), key


@pytest.mark.integration
def test_a_sweep_with_seeds_per_process_trains_them_in_one_job_each_seed_its_own_run(store, tmp_path):
    experiment = f"test-lockstep-{uuid.uuid4().hex[:8]}"
    common = ["env=cartpole", "pretrain=none", *TINY, f"tracking.uri={store}"]
    out = run_cli(*common, f"tracking.experiment={experiment}", "-m", "seed=0,1,2", "launch.seeds_per_process=3",
                  f"hydra.sweep.dir={tmp_path}")  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert "[1/1] 3 seeds in lockstep: dqn seed 0: eval/reward " in out.stdout  # the sweep's one job, the group's
    assert "training seeds 0, 1, 2 in lockstep" in (tmp_path / "0" / "run.log").read_text()  # the job's own log
    client = mlflow.MlflowClient(store)
    found = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    parent = next(r for r in found if r.data.tags.get("stage") == "sweep")
    runs = sorted((r for r in found if r.data.tags.get("stage") == "dqn"), key=lambda r: r.info.run_name)
    assert [r.info.run_name for r in runs] == ["dqn-seed0", "dqn-seed1", "dqn-seed2"]
    assert all(r.info.status == "FINISHED" for r in runs) and parent.info.status == "FINISHED"
    assert all(r.data.tags.get(sweep.member_tag(parent.info.run_id)) == "member" for r in runs)
    for seed, run in enumerate(runs):  # each seed's run as its own job would have recorded it
        assert run.data.params["seed"] == str(seed) and f"seed={seed}" in run.data.params["overrides"]
        assert "launch.group" not in run.data.params["overrides"]
    alone = f"{experiment}-alone"
    for seed, run in enumerate(runs):
        single = pipeline.run_job(make_cfg(*common, f"tracking.experiment={alone}", f"seed={seed}"))
        assert run.data.tags["run_key"] == client.get_run(single["run_id"]).data.tags["run_key"]  # the same identity
        histories_close(history(client, run.info.run_id), history(client, single["run_id"]))


def test_grouping_puts_seeds_of_one_variant_k_to_a_job_and_answers_one_result_per_seed():
    from hydra.core.utils import JobReturn, JobStatus

    from hydra_plugins.daqn_study_sweeper import _grouping as grouping

    jobs = [["seed=0", "arm=a"], ["seed=0", "arm=b"], ["seed=1", "arm=a"], ["seed=1", "arm=b"], ["seed=2", "arm=a"], ["x=1"]]
    assert grouping.groups(jobs, 2) == [[0, 2], [1, 3], [4], [5]]
    launched = []

    class Launcher:
        def launch(self, batch, initial_job_idx):
            launched.extend(batch)
            failed = JobReturn(overrides=batch[0], status=JobStatus.FAILED)
            failed._return_value = SeedsFailed({1: FloatingPointError("nan")}, {0: {"run_id": "a0"}})
            done = [JobReturn(overrides=b, status=JobStatus.COMPLETED) for b in batch[1:]]
            done[0]._return_value = [{"run_id": "b0"}, {"run_id": "b1"}]
            for one in done[1:]:
                one._return_value = {"run_id": one.overrides[0]}
            return [failed, *done]

    answers = grouping.wrap(Launcher(), 2).launch(jobs, 0)
    assert launched == [["seed=0", "arm=a", "launch.group=[0,1]"], ["seed=0", "arm=b", "launch.group=[0,1]"],
                        ["seed=2", "arm=a"], ["x=1"]]  # fmt: skip
    assert [a.overrides for a in answers] == jobs  # in the order asked, each seed's own
    assert [a.status for a in answers] == [JobStatus.COMPLETED] * 2 + [JobStatus.FAILED] + [JobStatus.COMPLETED] * 3
    assert [answers[i].return_value["run_id"] for i in (0, 1, 3, 4, 5)] == ["a0", "b0", "b1", "seed=2", "x=1"]
    with pytest.raises(FloatingPointError, match="nan"):  # the failed seed's own error
        _ = answers[2].return_value


@pytest.mark.integration
def test_a_lockstep_job_killed_mid_run_resumes_every_seed_to_the_histories_of_their_own_runs(store, tmp_path):
    experiment, client = f"test-lockstep-kill-{uuid.uuid4().hex[:8]}", mlflow.MlflowClient(store)
    where = [*RESUMABLE, f"tracking.uri={store}"]
    command = [sys.executable, "run.py", *where, f"tracking.experiment={experiment}", "seed=0", "launch.group=[0,1]"]
    job, _ = held_job(500, tmp_path / "gate", *command[2:], f"hydra.run.dir={tmp_path / 'a'}", stdout=subprocess.DEVNULL,
                      stderr=subprocess.PIPE)  # fmt: skip
    job.kill()  # SIGKILL at step 500: both runs stay RUNNING, each with its own checkpoints
    assert job.wait() == -9
    again = warm.run([*command, f"hydra.run.dir={tmp_path / 'b'}"], cwd=ROOT, capture_output=True, text=True,
                     timeout=CEILING)  # fmt: skip
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count("resuming MLflow run") == 2 and "training seeds 0, 1 in lockstep" in again.stdout
    resumed = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'dqn'")
    assert len(resumed) == 2 and all(r.info.status == "FINISHED" for r in resumed)  # the same two runs, finished
    for run in resumed:
        seed = int(run.data.params["seed"])
        single = pipeline.run_job(make_cfg(*where, f"tracking.experiment={experiment}-alone", f"seed={seed}"))
        histories_close(history(client, run.info.run_id), history(client, single["run_id"]), until=500)


@pytest.mark.integration
def test_a_group_plans_and_validates_each_seed_once_and_a_model_that_cannot_fit_together_says_why(store, monkeypatch, capsys):
    experiment, client = f"test-lockstep-once-{uuid.uuid4().hex[:8]}", mlflow.MlflowClient(store)
    planned = []
    validate = validation.validate
    monkeypatch.setattr(validation, "validate", lambda cfg, *a: (planned.append(cfg.seed), validate(cfg, *a))[1])
    cfg = make_cfg("env=cartpole", "pretrain=all", "objective=denoising", *TINY, f"tracking.uri={store}",
                   f"tracking.experiment={experiment}", "seed=0", "launch.group=[0,1,2]")  # fmt: skip
    results = pipeline.run_job(cfg)
    assert sorted(planned) == [0, 1, 2]  # each seed once: no second plan to pretrain, none to open its run
    out = capsys.readouterr().out
    assert "pretraining seeds 0, 1, 2 one by one: objective=denoising has no batched step" in out
    assert "training seeds 0, 1, 2 in lockstep" in out
    for seed, result in enumerate(results):
        dqn = client.get_run(result["run_id"])
        ae = client.get_run(dqn.data.tags["pretrain_run_id"])
        assert (dqn.info.status, ae.info.status, ae.data.params["seed"]) == ("FINISHED", "FINISHED", str(seed))


@pytest.mark.integration
def test_a_groups_auto_encoders_train_together_each_in_its_own_run_and_its_seed_takes_its_own(store, capsys):
    experiment, client = f"test-lockstep-ae-{uuid.uuid4().hex[:8]}", mlflow.MlflowClient(store)
    common = ["env=cartpole", "pretrain=all", *TINY, f"tracking.uri={store}", f"tracking.experiment={experiment}"]
    results = pipeline.run_job(make_cfg(*common, "seed=0", "launch.group=[0,1]"))
    assert "pretraining seeds 0, 1 together" in capsys.readouterr().out
    found = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    aes = {r.data.params["seed"]: r for r in found if r.data.tags.get("stage") == "autoencoder"}
    assert sorted(aes) == ["0", "1"] and all(r.info.status == "FINISHED" for r in aes.values())
    for seed, result in enumerate(results):
        dqn = client.get_run(result["run_id"])
        ae = aes[str(seed)]
        assert dqn.data.tags["pretrain_run_id"] == ae.info.run_id  # its own seed's auto-encoder
        assert dqn.data.tags["pretrain_reused"] == "false"  # trained by this job, not another's
        assert [m.step for m in client.get_metric_history(ae.info.run_id, "ae/loss")] == [1, 2]  # each epoch logged
        assert "autoencoder.pt" in [a.path for a in client.list_artifacts(ae.info.run_id)]
        assert f"`seed={seed}" in ae.data.tags["mlflow.note.content"]  # its overrides, as its own job's
    # the weights each DQN run started from are its own seed's, as a single-seed job pretrains them
    alone = pipeline.run_job(make_cfg(*common, "seed=1", f"tracking.experiment={experiment}-alone"))
    ae_alone = client.get_run(client.get_run(alone["run_id"]).data.tags["pretrain_run_id"])
    assert ae_alone.info.run_id != aes["1"].info.run_id  # trained anew in its own experiment,
    assert ae_alone.data.tags["ae_key"] == aes["1"].data.tags["ae_key"]  # under the same identity
    mine = [m.value for m in client.get_metric_history(aes["1"].info.run_id, "ae/loss")]
    theirs = [m.value for m in client.get_metric_history(ae_alone.info.run_id, "ae/loss")]
    assert mine == pytest.approx(theirs, rel=1e-4)


@pytest.mark.integration
def test_a_joint_pretraining_that_fails_leaves_each_seed_to_pretrain_alone(store, monkeypatch, caplog):
    experiment, client = f"test-lockstep-ae-fails-{uuid.uuid4().hex[:8]}", mlflow.MlflowClient(store)

    def fails(*args, **kwargs):
        raise FloatingPointError("ae/loss is nan")

    monkeypatch.setattr(pipeline.pretraining, "fit_together", fails)
    cfg = make_cfg("env=cartpole", "pretrain=all", *TINY, f"tracking.uri={store}", f"tracking.experiment={experiment}",
                   "seed=0", "launch.group=[0,1]")  # fmt: skip
    results = pipeline.run_job(cfg)
    assert "pretraining seeds [0, 1] together failed (ae/loss is nan); each pretrains alone" in caplog.text
    found = client.search_runs([client.get_experiment_by_name(experiment).experiment_id])
    aes = [r for r in found if r.data.tags.get("stage") == "autoencoder"]
    assert sorted(r.info.status for r in aes) == ["FAILED", "FAILED", "FINISHED", "FINISHED"]
    for result in results:
        ae = client.get_run(client.get_run(result["run_id"]).data.tags["pretrain_run_id"])
        assert ae.info.status == "FINISHED"
