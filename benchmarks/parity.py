"""Metric-history parity: run jobs into a fresh MLflow store and keep every metric they logged,
then compare two such records value for value. A refactor (or a speed-up) that claims to keep
behaviour bit for bit proves it with this.

    python -m benchmarks.parity record before.json              # the standard jobs, before the change
    python -m benchmarks.parity record after.json               # ... and after it
    python -m benchmarks.parity compare before.json after.json  # exit 1 on any difference

`--job 'env=cartpole seed=3'` replaces the standard jobs (repeatable). Timing (perf/*) and
system metrics are left out: they measure the machine, not the algorithm.
"""

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

import mlflow

ROOT = Path(__file__).resolve().parent.parent
RPS_SMALL = "preset=rps_small train.steps=3000 env.images.count=1200 env.corpus_samples=1000 autoencoder.epochs=2"
JOBS = {
    "cartpole-daqn": "env=cartpole pretrain=all seed=1",
    "rps-daqn": f"{RPS_SMALL} pretrain=background seed=0",
}
# Lockstep groups (launch.group): K seeds in one process, of each kind the group path takes.
GROUPS = {
    "cartpole-group-daqn": "env=cartpole pretrain=all launch.group=[0,1,2]",  # auto-encoders fitted together
    "cartpole-group-dqn": "env=cartpole pretrain=none launch.group=[3,4]",
    "cartpole-group-denoising": "env=cartpole pretrain=all objective=denoising launch.group=[0,1]",  # fitted one by one
    "minatar-group-daqn": "preset=minatar_small pretrain=all train.steps=3000 eval.every=1000 env.corpus_samples=2000 "
    "autoencoder.epochs=1 launch.group=[0,1]",  # convolutions in lockstep
    "rps-group-daqn": f"{RPS_SMALL} pretrain=background launch.group=[0,1]",  # trained one by one (EnvPlugin.lockstep)
}
UNTIMED = ("perf/", "system/")
IDENTITY = ("run_key", "protocol", "ae_key", "method", "pretrain_run_id")  # tags that say which run is which


def record_job(overrides: str, store: Path) -> dict[str, dict[str, list]]:
    """Every run the job made (its auto-encoder and DQN runs), by run name: metric -> [[step, value], ...]."""
    uri = f"sqlite:///{store / 'mlflow.db'}"
    command = [sys.executable, str(ROOT / "run.py"), *shlex.split(overrides), f"tracking.uri={uri}", "threads=1"]
    subprocess.run(command, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    client = mlflow.MlflowClient(uri)
    record: dict[str, dict[str, list]] = {}
    for experiment in client.search_experiments():
        stored = client.search_runs([experiment.experiment_id])
        names = {run.info.run_id: run.info.run_name for run in stored}  # a run id differs from store to store
        for run in stored:
            histories = {
                key: [[m.step, m.value] for m in sorted(client.get_metric_history(run.info.run_id, key), key=_order)]
                for key in sorted(run.data.metrics)
                if not key.startswith(UNTIMED)
            }
            tags = {f"tag/{t}": names.get(v, v) for t in IDENTITY if (v := run.data.tags.get(t)) is not None}
            record[run.info.run_name] = histories | tags
    return record


def _order(metric) -> tuple:
    return metric.step, metric.timestamp


def record(path: Path, jobs: dict[str, str]) -> None:
    result = {}
    for name, overrides in jobs.items():
        with tempfile.TemporaryDirectory(prefix="daqn-parity-") as folder:
            print(f"{name}: python run.py {overrides}", flush=True)
            result[name] = {"overrides": overrides, "runs": record_job(overrides, Path(folder))}
    path.write_text(json.dumps(result, indent=1))
    points = sum(len(h) for job in result.values() for run in job["runs"].values() for h in run.values())
    print(f"{path}: {len(result)} jobs, {points} metric points")


def differences(before: dict, after: dict) -> list[str]:
    """Every way `after` departs from `before`: a job, run or metric missing or added, or a value changed."""
    found = []
    for job in sorted(before.keys() | after.keys()):
        if job not in before or job not in after:
            found.append(f"{job}: only in {'after' if job in after else 'before'}")
            continue
        runs_b, runs_a = before[job]["runs"], after[job]["runs"]
        for run in sorted(runs_b.keys() | runs_a.keys()):
            if run not in runs_b or run not in runs_a:
                found.append(f"{job}/{run}: only in {'after' if run in runs_a else 'before'}")
                continue
            for key in sorted(runs_b[run].keys() | runs_a[run].keys()):
                history_b, history_a = runs_b[run].get(key), runs_a[run].get(key)
                if history_b != history_a:
                    was, now = _first_difference(history_b or [], history_a or [])
                    found.append(f"{job}/{run}/{key}: first difference {was} -> {now}")
    return found


def _first_difference(before: list, after: list) -> tuple:
    for was, now in zip(before, after, strict=False):
        if was != now:
            return was, now
    return f"{len(before)} points", f"{len(after)} points"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="run the jobs and write their metric histories")
    rec.add_argument("out", type=Path)
    rec.add_argument("--job", action="append", help="run.py overrides of one job (default: the standard two)")
    rec.add_argument("--groups", action="store_true", help="the lockstep groups too (GROUPS)")
    cmp = sub.add_parser("compare", help="compare two records; exit 1 on any difference")
    cmp.add_argument("before", type=Path)
    cmp.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    if args.command == "record":
        jobs = {f"job{i}": job for i, job in enumerate(args.job)} if args.job else JOBS | (GROUPS if args.groups else {})
        record(args.out, jobs)
        return 0
    before, after = (json.loads(p.read_text()) for p in (args.before, args.after))
    found = differences(before, after)
    points = sum(len(h) for job in before.values() for run in job["runs"].values() for h in run.values())
    print("\n".join(found) if found else f"identical: {len(before)} jobs, {points} metric points, every value equal")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
