"""A warm process (tests/warm.py) behaves as the `python` process it stands for, in what the integration tests read."""

import os
import signal
import subprocess
import sys
import time

import pytest

from tests import warm
from tests.conftest import ROOT

COLD_ONLY = "every process starts cold (DAQN_TEST_COLD=1, or a Python whose internals tests/warm.py has not read)"
pytestmark = [pytest.mark.integration, pytest.mark.skipif(warm.COLD, reason=COLD_ONLY)]  # processes


def test_a_warm_process_has_its_arguments_folder_environment_streams_and_exit_code(tmp_path):
    code = "import os, sys; print(sys.argv, os.getcwd(), os.environ['ONLY'], sys.stdin.read())\n" \
           "print('said', file=sys.stderr); sys.exit(4)"  # fmt: skip
    done = warm.run([sys.executable, "-c", code, "a", "b"], cwd=tmp_path, env={"ONLY": "this"}, input="typed",
                    capture_output=True, text=True)  # fmt: skip
    assert done.returncode == 4
    assert done.stdout == f"['-c', 'a', 'b'] {tmp_path} this typed\n" and done.stderr == "said\n"
    fresh = subprocess.run([sys.executable, "-c", code, "a", "b"], cwd=tmp_path, env={"ONLY": "this"}, input="typed",
                           capture_output=True, text=True)  # fmt: skip
    assert (fresh.returncode, fresh.stdout, fresh.stderr) == (done.returncode, done.stdout, done.stderr)
    # a folder that is not there: subprocess raises it in the test, a warm process says it and ends (code 1)
    missing = warm.run([sys.executable, "-c", "pass"], cwd=tmp_path / "absent", capture_output=True, text=True)
    assert missing.returncode == 1 and "FileNotFoundError" in missing.stderr
    assert warm.run([sys.executable, "-c", "pass"]).returncode == 0  # and the warm interpreter serves on


def test_a_warm_process_ends_as_a_program_ends_its_threads_joined_then_its_atexit_handlers():
    code = (
        "import atexit, threading, time\n"
        "atexit.register(lambda: print('atexit'))\n"
        "threading.Thread(target=lambda: (time.sleep(0.3), print('thread'))).start()\n"
        "raise SystemExit('an error message')\n"
    )
    done = warm.run([sys.executable, "-c", code], capture_output=True, text=True)
    fresh = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert (done.returncode, done.stdout, done.stderr) == (fresh.returncode, fresh.stdout, fresh.stderr) == (
        1, "thread\natexit\n", "an error message\n")  # fmt: skip
    crashed = warm.run([sys.executable, "-c", "raise ValueError('wrong')"], capture_output=True, text=True)
    assert crashed.returncode == 1 and crashed.stderr.rstrip().endswith("ValueError: wrong")


def test_a_warm_process_is_its_own_process_killed_by_a_signal_in_its_own_session():
    job = warm.Popen([sys.executable, "-c", "import os, time; print(os.getpid(), os.getsid(0), flush=True); time.sleep(60)"],
                     stdout=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    pid, session = map(int, job.stdout.readline().split())
    assert pid == job.pid == session != os.getpid() and job.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        job.wait(timeout=0.1)
    os.killpg(job.pid, signal.SIGKILL)
    assert job.wait(timeout=30) == -signal.SIGKILL
    job.stdout.close()


def test_warm_processes_draw_their_own_seeds_run_scripts_and_modules_and_are_killed_at_their_timeout():
    draw = "import random, numpy; print(random.random(), numpy.random.random())"
    draws = {warm.run([sys.executable, "-c", draw], capture_output=True, text=True).stdout for _ in range(2)}
    assert len(draws) == 2
    script = warm.run([sys.executable, "run.py", "--help"], cwd=ROOT, capture_output=True, text=True)
    assert script.returncode == 0 and "python run.py" in script.stdout, script.stderr[-2000:]
    module = warm.run([sys.executable, "-m", "daqn.commands.upload", "--help"], cwd=ROOT, capture_output=True, text=True)
    assert module.returncode == 0 and module.stdout.startswith("usage: python -m daqn.commands.upload"), module.stderr
    started = time.monotonic()
    with pytest.raises(subprocess.TimeoutExpired):
        warm.run([sys.executable, "-c", "import time; time.sleep(60)"], timeout=0.5)
    assert time.monotonic() - started < 30  # killed at its timeout, as subprocess.run kills it


def test_a_warm_and_a_cold_run_of_one_job_log_the_same_history(store, tmp_path):
    """The warm interpreter changes how a job's process starts, never what it computes or logs."""
    import mlflow

    from tests.conftest import TINY
    from tests.jobs import dqn_run, history

    logged = {}
    for start, launch in (("warm", warm.run), ("cold", subprocess.run)):
        experiment = f"test-{start}-{tmp_path.name}"
        done = launch([sys.executable, "run.py", *TINY, "pretrain=all", f"tracking.uri={store}",
                       f"tracking.experiment={experiment}", f"hydra.run.dir={tmp_path / start}"], cwd=ROOT,
                      capture_output=True, text=True)  # fmt: skip
        assert done.returncode == 0, done.stderr[-3000:]
        client = mlflow.MlflowClient(store)
        logged[start] = history(client, dqn_run(client, experiment).info.run_id)
    assert logged["warm"] == logged["cold"] and logged["warm"]["eval/reward"]
