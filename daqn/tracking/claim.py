"""One job trains a shared thing (an auto-encoder), the others that need it at the same time wait for it.

Jobs that need the same run (the same tags) find it through the store: a finished one is reused;
one still RUNNING is a claim, waited for while it is alive; else the job starts its own. A claim
is a lease: its job beats (tag `heartbeat`, every HEARTBEAT_SECONDS) while it trains, and a claim
whose last beat (or start) is older than STALE_SECONDS is dead (its job was killed): the next job
marks it KILLED (tag `stale_claim`) and takes over at once; so does a job on the host where the
claim's process (tag `claimed_by`) no longer exists, without waiting for the beats to stop. A live claim is waited for at most
`wait_minutes` from its start. Two jobs that start theirs at the same moment both see both runs,
and the older (start time, then id) wins: the other ends KILLED, tagged `superseded_by`, and
waits for the winner (or reuses it, if it finished meanwhile).
"""

import logging
import os
import socket
import threading
import time
from collections.abc import Callable

from mlflow.entities import Run as StoredRun
from mlflow.entities import RunStatus
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig

from daqn.tracking import runs, store

log = logging.getLogger(__name__)

POLL_SECONDS = 5.0
HEARTBEAT_SECONDS = 30.0
STALE_SECONDS = 4 * HEARTBEAT_SECONDS  # a few missed beats: the claiming job is gone
HEARTBEAT = "heartbeat"  # tag: the claim's last beat, milliseconds since the epoch


CLAIMANT = "claimed_by"  # tag: host and process id of the job that claims the run


def claimant() -> dict[str, str]:
    """The tag naming this process as a claim's owner (start a claimed run with it)."""
    return {CLAIMANT: f"{socket.gethostname()}:{os.getpid()}"}


def _last_sign_of_life(run: StoredRun) -> int:
    return max(run.info.start_time, int(run.data.tags.get(HEARTBEAT, "0")))


def _owner_gone(run: StoredRun) -> bool:
    """Whether the claim's process is known to be dead: it ran on this host and no longer exists."""
    host, _, pid = run.data.tags.get(CLAIMANT, "").rpartition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # alive, another user's
        return False
    return False


def _claims(tracking: DictConfig, tags: dict[str, str], wait_minutes: float) -> tuple[str | None, list[StoredRun]]:
    """From one look at the store (no gap for a run to finish unseen): the newest finished run
    carrying `tags`, and the live claims (RUNNING, a beat within STALE_SECONDS, started within
    `wait_minutes`), oldest first. Dead claims found on the way are marked KILLED."""
    found = store.runs_with(tracking, tags)
    finished = next((r.info.run_id for r in found if r.info.status == "FINISHED"), None)
    now = time.time() * 1000
    since = now - 60_000 * wait_minutes
    live = []
    for run in (r for r in found if r.info.status == "RUNNING"):
        silent = (now - _last_sign_of_life(run)) / 1000
        if silent > STALE_SECONDS or _owner_gone(run):
            client, _ = store.client_for(tracking)
            why = f"no heartbeat for {silent:.0f} s" if silent > STALE_SECONDS else "its process on this host is gone"
            client.set_tag(run.info.run_id, "stale_claim", why)
            client.set_terminated(run.info.run_id, "KILLED")
            log.warning("MLflow run %s is a dead claim (%s): marked KILLED, taking over", run.info.run_id, why)
        elif run.info.start_time >= since:
            live.append(run)
    return finished, sorted(live, key=lambda r: (r.info.start_time, r.info.run_id))


class Heartbeat:
    """While open, the claim `run` beats every HEARTBEAT_SECONDS (from a daemon thread), so that
    waiting jobs know it is alive; a job killed with it stops beating."""

    def __init__(self, run: runs.Run):
        self.run, self.stopped = run, threading.Event()
        self.thread = threading.Thread(target=self._beat, name=f"heartbeat-{run.id}", daemon=True)

    def _beat(self) -> None:
        while not self.stopped.wait(HEARTBEAT_SECONDS):
            try:
                self.run.client.set_tag(self.run.id, HEARTBEAT, str(int(time.time() * 1000)))
            except (MlflowException, OSError) as error:  # the run itself reports a store that went away
                log.debug("heartbeat of MLflow run %s not sent: %s", self.run.id, error)

    def __enter__(self) -> "Heartbeat":
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stopped.set()
        self.thread.join()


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
