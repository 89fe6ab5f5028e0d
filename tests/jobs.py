"""What the end-to-end tests share: tiny jobs into a test store, and reading back what they logged."""

import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import mlflow
import numpy as np
import torch

from daqn import pipeline
from daqn.policy.files import greedy_actions, load_policy
from daqn.study import naming
from tests import warm
from tests.conftest import CEILING, ROOT, TINY, make_cfg

JOBS = [  # (env, pretrain, transfer, expected method)
    ("cartpole", "none", "all", "dqn"),
    ("cartpole", "none", "first", "dqn"),
    ("cartpole", "all", "all", "daqn-all"),
    ("cartpole", "all", "first", "first-layer-all"),
    ("rps", "none", "all", "dqn"),
    ("rps", "all", "all", "daqn-all"),
    ("rps", "background", "all", "daqn-background"),
    ("rps", "mnist", "all", "daqn-mnist"),
    ("rps", "background", "first", "first-layer-background"),
    ("atari", "none", "all", "dqn"),
    ("atari", "all", "first", "first-layer-all"),
    ("minatar", "all", "first", "first-layer-all"),
]


TINY_ENV = {
    "rps": ["env.image_size=36", "env.images.count=80", "env.images.workers=1", "eval.trials=50", "agent.memory=64"],
    # Short games (400 emulator frames), a small replay and corpus: seconds, the full 88x88x4 network.
    "atari": ["eval.episodes=2", "agent.memory=64", "env.max_episode_steps=100", "env.collect_envs=2"],
    # Freeway's episodes last 2,500 steps: a cap keeps a test episode short
    "minatar": ["eval.episodes=2", "agent.memory=64", "env.max_episode_steps=200", "env.collect_envs=2"],
}


EVAL_METRIC = {"cartpole": "eval/reward", "rps": "eval/win_ratio", "atari": "eval/reward", "minatar": "eval/reward"}


def tiny_run(store, *overrides):
    experiment = f"test-{uuid.uuid4().hex[:8]}"
    extra = next((TINY_ENV[env] for env in TINY_ENV if f"env={env}" in overrides), [])
    cfg = make_cfg(*TINY, *extra, f"tracking.uri={store}", f"tracking.experiment={experiment}", *overrides)
    return pipeline.run_job(cfg), mlflow.MlflowClient(store)


def history(client, run_id):
    run = client.get_run(run_id)
    return {
        k: [(m.step, m.value) for m in client.get_metric_history(run_id, k)]
        for k in run.data.metrics
        if not k.startswith("perf/")
    }


def assert_policy_model_serves_the_trained_network(client, store, run, plugin, tmp_path):
    """The run's MLflow model (runs:/ and models:/ alike), named after its variant and seed, picks
    the trained Q-network's greedy actions and carries the run's final metrics."""
    env = plugin.make()
    observations = np.stack([env.reset(seed=s)[0] for s in range(4)])
    run_id = run.info.run_id
    trained = load_policy(Path(client.download_artifacts(run_id, "qnetwork.pt", str(tmp_path / "q"))))
    mlflow.set_tracking_uri(store)
    model_ids = [m.model_id for m in client.get_run(run_id).outputs.model_outputs]
    assert len(model_ids) == 1
    logged = client.get_logged_model(model_ids[0])
    assert logged.name == naming.model_name(run.data.tags["variant"], int(run.data.tags["seed"]))
    finals = {m.key: m.value for m in logged.metrics or [] if m.key.startswith("eval/")}
    assert finals and finals == {k: v for k, v in run.data.metrics.items() if k.startswith("eval/")}
    for uri in (f"runs:/{run_id}/{logged.name}", f"models:/{model_ids[0]}"):
        served = mlflow.pyfunc.load_model(uri)
        assert served.predict(observations).tolist() == greedy_actions(trained, observations).tolist()
        assert served.metadata.metadata["actions"] == plugin.action_names(env)


def artifact(client, run_id, name, tmp_path):
    return torch.load(client.download_artifacts(run_id, name, str(tmp_path)), weights_only=False)


def run_cli(*args, timeout=CEILING):
    """`python run.py *args` from the project folder; its Hydra output in a folder of its own unless `args` name one
    (the default, a timestamp, is shared by two jobs that start in the same second on two test workers). A sweep runs
    its jobs one after another in its own process (SEQUENTIAL) unless `args` choose its launcher or parallelism."""
    named = any(a.startswith(("hydra.run.dir=", "hydra.sweep.dir=")) for a in args) or any(a.startswith("--") for a in args)
    where = [] if named else [f"hydra.{'sweep' if '-m' in args else 'run'}.dir={tempfile.mkdtemp(prefix='daqn-test-')}"]
    command = [sys.executable, "run.py", *args, *where, *sequential(args)]
    return warm.run(command, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


# A sweep's jobs in the sweep's process, one after another (joblib with one job runs them in the caller): a test whose
# assertions are about the study, not its launcher, then pays no worker processes' start (imports, first job: about
# 10 s each here), and its second job on runs warm. The parallel launch is what the tests that set
# `launch.parallel` or a launcher prove (test_sweeps, test_store_outage, test_reliability, test_distributed).
SEQUENTIAL = ["launch.parallel=1"]


def sequential(args) -> list[str]:
    """SEQUENTIAL for a sweep (`-m` in `args`) that chooses neither its launcher nor its parallelism (the command line
    overrides a sweep file's); nothing otherwise."""
    chosen = any(a.startswith(("launch.parallel=", "hydra/launcher=", "hydra.launcher.")) for a in args)
    return SEQUENTIAL if "-m" in args and not chosen else []


JOB_ON_A_NEW_STORE = """
import os, sys, time
from pathlib import Path
from omegaconf import OmegaConf
from daqn.tracking import runs, store
gate = Path(sys.argv[2])
(gate / f"ready-{os.getpid()}").touch()  # imported: only the store is left
while not (gate / "go").exists():  # every process reaches the new store at the same moment
    time.sleep(0.01)
tracking = OmegaConf.create({"uri": sys.argv[1], "artifacts": None, "experiment": "together"})
client, experiment = store.client_for(tracking)
runs.Run(client, experiment, "job", {}).end()
"""


# `python run.py ARGS` whose jobs each stop after the log window at or past step AT (argv[1]) and wait there until the
# folder GATE (argv[2]) holds a file `go`, having written `reached-<pid>` (the step) into it: a test kills a job, a
# sweep or a server at a step it chose, however fast or loaded the machine, and no job need be longer than that step.
# The task is defined here, in __main__, so that a sweep's workers (joblib pickles it by value) are held too.
HELD_AT_STEP = """
import os, sys, time
from pathlib import Path
from daqn.cli import hydra_app, run_experiment
at, gate = int(sys.argv[1]), Path(sys.argv[2])

def held_experiment(cfg):
    from daqn.dqn import loop
    logged = loop.log_window
    def log_then_wait(state, *args, **kwargs):
        logged(state, *args, **kwargs)
        if state.step >= at and not (gate / "go").exists():
            (gate / f"reaching-{os.getpid()}").write_text(str(state.step))
            (gate / f"reaching-{os.getpid()}").rename(gate / f"reached-{os.getpid()}")  # whole when seen
            while not (gate / "go").exists():
                time.sleep(0.05)
    loop.log_window = log_then_wait
    return run_experiment(cfg)

sys.argv = ["run.py", *sys.argv[3:]]
hydra_app("config", held_experiment)()
"""


def held_job(
    at: int, gate: Path, *args: str, jobs: int = 1, log: Path | None = None, **popen
) -> tuple[subprocess.Popen, list[int]]:
    """`python run.py *args` with its jobs held after step `at` (HELD_AT_STEP); the process, and the steps its `jobs`
    jobs are held at once they all are. `log`: the file its output goes to, quoted should it end or hang first."""
    gate.mkdir(parents=True, exist_ok=True)
    job = warm.Popen([sys.executable, "-c", HELD_AT_STEP, str(at), str(gate), *args, *sequential(args)], cwd=ROOT, **popen)
    deadline = time.monotonic() + CEILING
    while len(reached := sorted(gate.glob("reached-*"))) < jobs:
        if job.poll() is not None or time.monotonic() > deadline:
            job.kill()
            said = job.communicate()[1]
            said = log.read_text()[-3000:] if log else said
            raise AssertionError(f"the job ended or hung before step {at}: {said!s:.3000}")
        time.sleep(0.05)
    return job, [int(p.read_text()) for p in reached]


def release(gate: Path) -> None:
    (gate / "go").write_text("")


def store_client(uri, experiment, artifacts=None):
    from omegaconf import OmegaConf

    from daqn.tracking import store

    return store.client_for(OmegaConf.create({"uri": uri, "artifacts": artifacts, "experiment": experiment}))


# A job long enough for a kill, checkpoints on either side of it and an evaluation between them.
RESUMABLE = ["pretrain=none", "train.steps=1000", "train.log_every=50", "train.checkpoint_every=100", "eval.every=250",
             "eval.episodes=5"]  # fmt: skip
# The same, shorter, for a job whose every window and checkpoint goes through an HTTP server (Hydra takes the later value).
RESUMABLE_VIA_SERVER = [*RESUMABLE, "train.steps=400", "eval.every=100"]


def dqn_run(client, experiment):
    found = client.search_runs([client.get_experiment_by_name(experiment).experiment_id], "tags.stage = 'dqn'")
    return found[0] if len(found) == 1 else None


def workers_of(pid: int) -> list[int]:
    """The joblib worker processes a sweep (process `pid`) launched."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            if f"\nPPid:\t{pid}\n" in (proc / "status").read_text() and b"LokyProcess" in (proc / "cmdline").read_bytes():
                found.append(int(proc.name))
        except OSError:
            continue
    return found


def alive(pid: int) -> bool:
    try:
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False


def bound_journal(client, run_id: str, folder: Path, uri: str):
    """A journal as the process holding run `run_id` starts it: its key's digest given to the run."""
    from daqn.tracking import offline

    key = offline.new_key()
    client.set_tag(run_id, offline.KEYS_TAG, offline.keys_with(client.get_run(run_id).data.tags, key))
    return offline.Journal.start(folder, run_id, uri, "connection refused", key)
