"""A store that holds under load: a sweep of 60 CartPole jobs, 4 at a time through the joblib launcher, into one
`mlflow server` on PostgreSQL that is killed and restarted twice while they run. What the jobs logged while it was
down is kept in their journals; the upload sends it, the same sweep command runs what never started, and then every
run is FINISHED with every evaluation point once. Minutes: run on demand (`make test-slow`), reported in
docs/results/server-killed.md.
"""

import sys
import time
import uuid

import mlflow
import pytest

from daqn.tracking import offline
from daqn.video import evaluation_steps
from tests import warm
from tests.conftest import CEILING, ROOT, free_port, mlflow_server

pytestmark = [pytest.mark.slow, pytest.mark.integration]

JOBS, AT_ONCE, STEPS, EVERY = 60, 4, 300, 100
KILLED_AT = (JOBS // 3, 2 * JOBS // 3)  # the server is killed once this many runs have finished


def sweep_command(uri: str, folder) -> list[str]:
    return [sys.executable, str(ROOT / "run.py"), "-m", "pretrain=none", f"train.steps={STEPS}", "train.log_every=50",
            f"eval.every={EVERY}", "eval.episodes=3", "agent.warmup=20", "threads=1", f"launch.parallel={AT_ONCE}",
            "tracking=server", f"tracking.uri={uri}", "tracking.experiment=soak", f"hydra.sweep.dir={folder}",
            f"seed={','.join(map(str, range(JOBS)))}"]  # fmt: skip


def test_sixty_jobs_into_a_server_killed_twice_lose_no_point(tmp_path):
    psycopg2 = pytest.importorskip("psycopg2")
    try:
        admin = psycopg2.connect(host="127.0.0.1", port=5432, dbname="test", user="postgres", connect_timeout=5)
    except psycopg2.OperationalError as error:
        pytest.skip(f"needs PostgreSQL on 127.0.0.1:5432 (trust auth, database `test`): {error}")
    admin.autocommit = True
    database = f"daqn_soak_{uuid.uuid4().hex[:8]}"
    admin.cursor().execute(f"CREATE DATABASE {database}")
    backend, port, server_folder = f"postgresql+psycopg2://postgres@127.0.0.1:5432/{database}", free_port(), tmp_path / "server"
    server_folder.mkdir()
    store = psycopg2.connect(host="127.0.0.1", port=5432, dbname=database, user="postgres")
    store.autocommit = True

    def finished() -> int:  # read from the database itself: the server may be down
        with store.cursor() as cursor:
            cursor.execute("SELECT count(*) FROM runs WHERE status = 'FINISHED'")
            return int(cursor.fetchone()[0])

    restarts, start = [], time.monotonic()
    try:
        with open(tmp_path / "sweep.log", "w") as said:
            sweep = None
            for look, until in enumerate([*KILLED_AT, None]):
                up = time.monotonic()
                with mlflow_server(server_folder, port, backend=backend) as uri:
                    if look:
                        restarts.append(time.monotonic() - up)  # from its kill to its first answer
                    if sweep is None:
                        sweep = warm.Popen(sweep_command(uri, tmp_path / "sweep"), cwd=tmp_path, stdout=said, stderr=said)
                    while (until is None or finished() < until) and sweep.poll() is None:
                        assert time.monotonic() - start < CEILING, "the sweep took longer than the ceiling"
                        time.sleep(0.5)
                    if until is None:
                        sweep.wait(timeout=CEILING)
                        first_pass = time.monotonic() - start
                        journals = sorted(p.parent for p in (tmp_path / "sweep").rglob(offline.RUN_FILE))
                        uploaded = warm.run([sys.executable, "-m", "daqn.commands.upload", "--tracking-uri", uri,
                                             str(tmp_path / "sweep")], cwd=ROOT, capture_output=True, text=True,
                                            timeout=CEILING)  # fmt: skip
                        assert uploaded.returncode == 0, uploaded.stderr[-3000:]
                        again = warm.run(sweep_command(uri, tmp_path / "again"), cwd=tmp_path, capture_output=True,
                                         text=True, timeout=CEILING)  # fmt: skip
                        assert again.returncode == 0, (again.stdout + again.stderr)[-3000:]
                        client = mlflow.MlflowClient(uri)
                        experiment = client.get_experiment_by_name("soak").experiment_id
                        runs = client.search_runs([experiment], "tags.stage = 'dqn'", max_results=1000)
                        histories = {r.info.run_id: [m.step for m in client.get_metric_history(r.info.run_id, "eval/reward")]
                                     for r in runs if r.info.status == "FINISHED"}  # fmt: skip
        wall = time.monotonic() - start
    finally:
        store.close()
        admin.cursor().execute(f"DROP DATABASE IF EXISTS {database} WITH (FORCE)")
        admin.close()

    by_seed: dict[int, list] = {}
    for run in runs:
        if run.info.status == "FINISHED":
            by_seed.setdefault(int(run.data.tags["seed"]), []).append(run.info.run_id)
    expected = evaluation_steps(STEPS, EVERY)
    lost = sum(len(set(expected) - set(histories[ids[0]])) for ids in by_seed.values()) + (JOBS - len(by_seed)) * len(expected)
    repeated = sum(len(steps) - len(set(steps)) for steps in histories.values())
    unsent = [str(j) for j in journals if offline.Journal(j).receipt() is None]
    print(f"soak: {JOBS} jobs, {AT_ONCE} at a time; wall {wall:.0f} s (the first pass {first_pass:.0f} s); server "
          f"restarts {', '.join(f'{s:.1f} s' for s in restarts)}; {len(journals)} journals uploaded; {lost} points lost, "
          f"{repeated} repeated; {sum(r.info.status != 'FINISHED' for r in runs)} runs not finished beside them")  # fmt: skip
    assert sorted(by_seed) == list(range(JOBS)) and all(len(ids) == 1 for ids in by_seed.values())
    assert lost == 0 and repeated == 0 and unsent == []
    assert all(histories[ids[0]] == expected for ids in by_seed.values())
