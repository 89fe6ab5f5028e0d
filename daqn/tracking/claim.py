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

A run one job alone must write (a DQN run, a sweep's parent) is held the same way: it carries
`claimed_by` and beats while its process works on it. `current` waits while such a run lives
and then gives the one to continue (or None); `take_over` claims a stopped or dead one for this
process, so that two jobs that find the same dead run never both continue it; `first_claim`
settles two jobs that started the same run at once (the older goes on).
"""

import logging
import os
import socket
import threading
import time
from collections.abc import Callable

import mlflow
from mlflow.entities import Run as StoredRun
from mlflow.entities import RunStatus, RunTag
from mlflow.exceptions import MlflowException

from daqn.tracking import runs
from daqn.tracking.store import Store, exclusive

log = logging.getLogger(__name__)

POLL_SECONDS = 5.0
HEARTBEAT_SECONDS = 30.0
STALE_SECONDS = 4 * HEARTBEAT_SECONDS  # a few missed beats: the claiming job is gone
WAIT_REPORT_SECONDS = 30.0  # how often a job waiting on another's run says it still waits
HEARTBEAT = "heartbeat"  # tag: the claim's last beat, milliseconds since the epoch


CLAIMANT = "claimed_by"  # tag: host and process id of the job that claims the run
SUPERSEDED = "superseded_by"  # tag: a run that gave way to an older one of the same claim
SETTLE_SECONDS = 2.0  # on a server (no lock across processes), how long a take-over waits to see whether it stuck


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


def why_dead(run: StoredRun) -> str | None:
    """Why the RUNNING run `run` has no live process behind it (its beats stopped, or its process on
    this host is gone), or None while it lives."""
    silent = time.time() - _last_sign_of_life(run) / 1000
    if silent > STALE_SECONDS:
        return f"no heartbeat for {silent:.0f} s"
    return "its process on this host is gone" if _owner_gone(run) else None


def alive(run: StoredRun) -> bool:
    return run.info.status == "RUNNING" and why_dead(run) is None


def holder(run: StoredRun) -> str:
    """Who works on `run`, as its tag names them."""
    return run.data.tags.get(CLAIMANT, "a process of an older version (no claimed_by tag)")


def _oldest_first(found: list[StoredRun]) -> list[StoredRun]:
    return sorted(found, key=lambda r: (r.info.start_time, r.info.run_id))


def _claims(store: Store, tags: dict[str, str], wait_minutes: float) -> tuple[str | None, list[StoredRun]]:
    """From one look at the store (no gap for a run to finish unseen): the newest finished run
    carrying `tags`, and the live claims (RUNNING, a beat within STALE_SECONDS, started within
    `wait_minutes`), oldest first. Dead claims found on the way are marked KILLED."""
    found = store.runs_with(tags)
    finished = next((r.info.run_id for r in found if r.info.status == "FINISHED"), None)
    since = time.time() * 1000 - 60_000 * wait_minutes
    live = []
    for run in (r for r in found if r.info.status == "RUNNING"):
        why = why_dead(run)
        if why:
            store.client.set_tag(run.info.run_id, "stale_claim", why)
            store.client.set_terminated(run.info.run_id, "KILLED")
            log.warning("MLflow run %s is a dead claim (%s): marked KILLED, taking over", run.info.run_id, why)
        elif run.info.start_time >= since:
            live.append(run)
    return finished, _oldest_first(live)


def beat_now() -> dict[str, str]:
    """The tag of a beat at this moment."""
    return {HEARTBEAT: str(int(time.time() * 1000))}


class Heartbeat:
    """While open, the claim `run_id` beats every HEARTBEAT_SECONDS (from a daemon thread), so that
    waiting jobs know it is alive; a job killed with it stops beating."""

    def __init__(self, client: mlflow.MlflowClient, run_id: str):
        self.client, self.run_id, self.stopped = client, run_id, threading.Event()
        self.thread = threading.Thread(target=self._beat, name=f"heartbeat-{run_id}", daemon=True)

    def _beat(self) -> None:
        while not self.stopped.wait(HEARTBEAT_SECONDS):
            try:
                self.client.set_tag(self.run_id, HEARTBEAT, beat_now()[HEARTBEAT])
            except (MlflowException, OSError) as error:  # the run itself reports a store that went away
                log.debug("heartbeat of MLflow run %s not sent: %s", self.run_id, error)

    def start(self) -> "Heartbeat":
        self.thread.start()
        return self

    def stop(self) -> None:
        self.stopped.set()
        self.thread.join()

    def __enter__(self) -> "Heartbeat":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def finished_or_claimed(
    store: Store, tags: dict[str, str], start: Callable[[], runs.Run], wait_minutes: float, what: str
) -> tuple[str | None, runs.Run | None]:
    """(id of a finished run carrying `tags`, None) to reuse, or (None, a new run from `start`) this job owns."""
    waiting_for = None
    while True:
        done, live = _claims(store, tags, wait_minutes)
        if done:
            return done, None
        if live:
            if live[0].info.run_id != waiting_for:
                waiting_for = live[0].info.run_id
                log.info("waiting for MLflow run %s: another job is training the same %s", waiting_for, what)
            time.sleep(POLL_SECONDS)
            continue
        run = start()
        done, live = _claims(store, tags, wait_minutes)  # oldest first: ours is among them
        winner = done or (live[0].info.run_id if live and live[0].info.run_id != run.id else None)
        if winner is None:
            return None, run
        run.client.set_tag(run.id, SUPERSEDED, winner)  # then reuse it, or wait for it
        run.end(RunStatus.KILLED)


def current(store: Store, tags: dict[str, str], what: str) -> StoredRun | None:
    """The newest run carrying `tags` that did not give way to another, whatever its status, once
    none of them is alive: a live one (another process works on it) is waited for, however long it
    takes, since continuing it here would make two writers of one run."""
    waiting_for, said_at = None, 0.0
    while True:
        found = store.runs_with(tags)
        live = _oldest_first([r for r in found if alive(r)])
        if not live:
            return next((r for r in found if SUPERSEDED not in r.data.tags), None)
        silent = time.time() - _last_sign_of_life(live[0]) / 1000
        if live[0].info.run_id != waiting_for:
            waiting_for, since, said_at = live[0].info.run_id, time.monotonic(), time.monotonic()
            log.warning(
                "waiting for MLflow run %s: %s is running the same %s (its last beat %.0f s ago); this job reports it "
                "when it ends, or continues it should that process die or stay silent for %.0f s",
                waiting_for,
                holder(live[0]),
                what,
                silent,
                STALE_SECONDS,
            )
        elif time.monotonic() - said_at >= WAIT_REPORT_SECONDS:  # a long wait says it is still one
            said_at = time.monotonic()
            log.warning(
                "still waiting for MLflow run %s (%.0f s so far; its last beat %.0f s ago)",
                waiting_for,
                time.monotonic() - since,
                silent,
            )
        time.sleep(POLL_SECONDS)


def take_over(store: Store, run_id: str) -> bool:
    """Claim the stopped or dead run `run_id` for this process (RUNNING, `claimed_by` this process, a
    beat now); False if another process claimed it first. On SQLite the look and the claim are one
    step under the store's lock; a server has no such lock, so there the claim is read back after
    SETTLE_SECONDS and the last writer keeps it."""
    client, mine = store.client, claimant()
    with exclusive(store.uri):
        if alive(client.get_run(run_id)):
            return False
        client.log_batch(run_id, tags=[RunTag(k, v) for k, v in (mine | beat_now()).items()])
        client.update_run(run_id, status="RUNNING")
    if store.uri.startswith("sqlite:///"):
        return True
    time.sleep(SETTLE_SECONDS)
    return client.get_run(run_id).data.tags.get(CLAIMANT) == mine[CLAIMANT]


def first_claim(store: Store, tags: dict[str, str], run_id: str) -> StoredRun | None:
    """The oldest live run carrying `tags` when it is not `run_id` (this job's, just started): two jobs
    that started the same run at once both see both, and the younger gives way to it."""
    live = _oldest_first([r for r in store.runs_with(tags) if alive(r)])
    return live[0] if live and live[0].info.run_id != run_id else None
