"""Stopping signals as the user means them: Ctrl-C (SIGINT) and a scheduler's SIGTERM stop a job,
but never in the middle of recording how it ended.

`install()` makes both unwind (KeyboardInterrupt, or SystemExit for SIGTERM), so open runs end
KILLED rather than RUNNING forever, and remembers that this process was told to stop
(`received`: a sweep's parent then ends KILLED with no verdict). `deferred()` holds both while a
block runs (a run being closed is closed whole, however often Ctrl-C is pressed); a signal held
there is delivered when the block ends, unless the block was itself ending on a stop. Signal
handlers belong to the main thread: elsewhere nothing changes.
"""

import logging
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

log = logging.getLogger(__name__)

STOPS = (signal.SIGINT, signal.SIGTERM)
_received: list[int] = []  # the stop signals this process was sent


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _stop(signum: int, frame: object) -> None:
    _received.append(signum)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise SystemExit(128 + signum)


def install() -> None:
    """SIGINT and SIGTERM unwind the process (in its main thread), and are remembered."""
    if _main_thread():
        for sig in STOPS:
            signal.signal(sig, _stop)


def received() -> str | None:
    """The name of the first stop signal this process was sent, or None."""
    return signal.Signals(_received[0]).name if _received else None


@contextmanager
def deferred(deliver: bool = True) -> Iterator[None]:
    """Hold SIGINT and SIGTERM until the block ends; then deliver the first one held if `deliver`."""
    if not _main_thread():
        yield
        return
    held: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: held.append(signum)) for sig in STOPS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if held:
            _received.extend(held)
            log.warning("%s held until the run was recorded as ended", signal.Signals(held[0]).name)
            if deliver:
                signal.raise_signal(held[0])
