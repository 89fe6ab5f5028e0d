"""What each Hydra launcher adds to a job: the same tiny sweep (4 CartPole jobs of 100 steps, no
auto-encoder) under joblib, Ray (a local cluster it starts itself) and submitit's local executor.

    python -m benchmarks.launchers [--jobs 4] [--repeats 1]

For each launcher: the sweep command's wall time, the mean job's own time (its DQN run, from
MLflow), and the overhead per job: wall time x jobs at a time / jobs - the mean job's time.
"""

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mlflow

ROOT = Path(__file__).resolve().parent.parent
TINY = ["pretrain=none", "train.steps=100", "train.log_every=10", "eval.every=50", "eval.episodes=2", "agent.warmup=5",
        "threads=1", "launch.mem_gb=1", "launch.parallel=2"]  # fmt: skip
LAUNCHERS = {"joblib": [], "ray": ["hydra/launcher=ray"], "submitit_local": ["hydra/launcher=submitit_local"]}


def measure(launcher: str, jobs: int, folder: Path) -> tuple[float, float]:
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    command = [sys.executable, str(ROOT / "run.py"), "-m", f"seed=range({jobs})", *TINY, *LAUNCHERS[launcher],
               f"tracking.uri={uri}", f"tracking.experiment={launcher}", f"hydra.sweep.dir={folder / launcher}"]  # fmt: skip
    start = time.perf_counter()
    subprocess.run(command, cwd=folder, check=True, capture_output=True)
    wall = time.perf_counter() - start
    client = mlflow.MlflowClient(uri)
    found = client.search_runs([client.get_experiment_by_name(launcher).experiment_id], "tags.stage = 'dqn'")
    assert len(found) == jobs and {r.info.status for r in found} == {"FINISHED"}
    return wall, statistics.mean((r.info.end_time - r.info.start_time) / 1000 for r in found)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    print("| launcher | sweep wall time (s) | mean job's own time (s) | overhead per job (s) |\n|---|---|---|---|")
    for launcher in LAUNCHERS:
        walls, own = [], []
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as folder:
                wall, job = measure(launcher, args.jobs, Path(folder))
            walls.append(wall)
            own.append(job)
        wall, job = statistics.median(walls), statistics.median(own)
        print(f"| {launcher} | {wall:.1f} | {job:.1f} | {wall * 2 / args.jobs - job:.1f} |", flush=True)


if __name__ == "__main__":
    main()
