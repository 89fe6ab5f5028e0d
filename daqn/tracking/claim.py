"""One job trains a shared thing (an auto-encoder), the others that need it at the same time wait for it.

Jobs that need the same run (the same tags) find it through the store: a finished one is reused;
one still RUNNING, started less than `wait_minutes` ago, is waited for; else the job starts its
own. Two jobs that start theirs at the same moment both see both runs, and the older (start
time, then id) wins: the other ends KILLED, tagged `superseded_by`, and waits for the winner
(or reuses it, if it finished meanwhile).
A winner that dies is waited for at most `wait_minutes` from its start, then the next job trains.
"""

import logging
import time
from collections.abc import Callable

from mlflow.entities import Run as StoredRun
from mlflow.entities import RunStatus
from omegaconf import DictConfig

from daqn.tracking import runs, store

log = logging.getLogger(__name__)

POLL_SECONDS = 5.0


def _claims(tracking: DictConfig, tags: dict[str, str], wait_minutes: float) -> tuple[str | None, list[StoredRun]]:
    """From one look at the store (no gap for a run to finish unseen): the newest finished run
    carrying `tags`, and the RUNNING ones started within `wait_minutes`, oldest first."""
    found = store.runs_with(tracking, tags)
    finished = next((r.info.run_id for r in found if r.info.status == "FINISHED"), None)
    since = (time.time() - 60 * wait_minutes) * 1000
    live = [r for r in found if r.info.status == "RUNNING" and r.info.start_time >= since]
    return finished, sorted(live, key=lambda r: (r.info.start_time, r.info.run_id))


def finished_or_claimed(
    tracking: DictConfig, tags: dict[str, str], start: Callable[[], runs.Run], wait_minutes: float, what: str
) -> tuple[str | None, runs.Run | None]:
    """(id of a finished run carrying `tags`, None) to reuse, or (None, a new run from `start`) this job owns."""
    waiting_for = None
    while True:
        done, live = _claims(tracking, tags, wait_minutes)
        if done:
            return done, None
        if live:
            if live[0].info.run_id != waiting_for:
                waiting_for = live[0].info.run_id
                log.info("waiting for MLflow run %s: another job is training the same %s", waiting_for, what)
            time.sleep(POLL_SECONDS)
            continue
        run = start()
        done, live = _claims(tracking, tags, wait_minutes)  # oldest first: ours is among them
        winner = done or (live[0].info.run_id if live and live[0].info.run_id != run.id else None)
        if winner is None:
            return None, run
        run.client.set_tag(run.id, "superseded_by", winner)  # then reuse it, or wait for it
        run.end(RunStatus.KILLED)
