"""What the terminal shows of a job: progress of its long stages, and which job each line comes from.

- `Progress`: on a terminal, one tqdm bar with rate and ETA; elsewhere (a log file, a pipe, a
  sweep's parallel jobs, whose bars would garble each other) a log line with the same figures
  every `every_seconds`. Counting is a few integer operations per step, so a DQN step pays nothing.
- `labelled(label)`: in a multirun, every line the job writes (logging, prints, MLflow's own
  messages) starts with `[job #N]`, as Hydra numbers the jobs when it launches them.
"""

import io
import logging
import re
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import TracebackType
from typing import TextIO

from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

log = logging.getLogger(__name__)
_labels: list["_Prefixed"] = []  # a multirun job's stdout and stderr: its lines are prefixed, bars give way to lines


class Progress:
    """`with Progress(total, "DQN", "steps") as progress: ... progress.advance()`."""

    def __init__(self, total: int, what: str, unit: str, start: int = 0, every_seconds: float = 30.0):
        self.total, self.what, self.unit = total, what, unit
        self.done = self._shown = start
        self.every_seconds = every_seconds
        self._step = max(1, total // 200)  # the bar moves in 0.5% steps: a refresh per step would cost
        self._next = start + self._step
        self._started = self._logged = time.monotonic()
        self._start = start
        self._bar: tqdm | None = None
        if not any(stream.prefix for stream in _labels) and sys.stderr.isatty():
            self._bar = tqdm(total=total, initial=start, desc=what, unit=f" {unit}", dynamic_ncols=True)
            self._redirect = logging_redirect_tqdm()  # log lines print above the bar, not through it

    def advance(self, n: int = 1) -> None:
        self.done += n
        if self.done >= self._next or self.done >= self.total:
            self._next = self.done + self._step
            self._show()

    def _show(self) -> None:
        if self._bar is not None:
            self._bar.update(self.done - self._shown)
            self._shown = self.done
            return
        now = time.monotonic()
        if now - self._logged >= self.every_seconds or self.done >= self.total:
            self._logged = now
            log.info("%s", self.line(now))

    def line(self, now: float) -> str:
        elapsed = max(now - self._started, 1e-9)
        rate = (self.done - self._start) / elapsed
        left = (self.total - self.done) / rate if rate > 0 else float("inf")
        eta = f"ETA {_duration(left)}" if self.done < self.total else f"took {_duration(elapsed)}"
        percent = 100 * self.done / max(self.total, 1)
        return f"{self.what}: {self.done:,}/{self.total:,} {self.unit} ({percent:.0f}%), {rate:,.1f} {self.unit}/s, {eta}"

    def __enter__(self) -> "Progress":
        if self._bar is not None:
            self._redirect.__enter__()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if self._bar is not None:
            self._bar.close()
            self._redirect.__exit__(exc_type, exc, tb)


def _duration(seconds: float) -> str:
    if seconds == float("inf"):
        return "unknown"
    minutes, secs = divmod(round(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s" if minutes else f"{seconds:.1f}s"


class _Prefixed(io.TextIOBase):
    """A text stream that starts every line with `prefix`."""

    def __init__(self, stream: TextIO, prefix: str):
        self.stream, self.prefix = stream, prefix
        self._at_line_start = True

    def write(self, text: str) -> int:
        out = []
        for piece in text.splitlines(keepends=True):
            if self._at_line_start:
                out.append(self.prefix)
            out.append(piece)
            self._at_line_start = piece.endswith(("\n", "\r"))
        self.stream.write("".join(out))
        return len(text)

    def flush(self) -> None:
        self.stream.flush()

    def isatty(self) -> bool:
        return False  # a labelled job shows progress as lines

    def fileno(self) -> int:
        return self.stream.fileno()


@contextmanager
def labelled(label: str) -> Iterator[None]:
    """Within it, every line this process writes starts with `[label]`: stdout, stderr and the
    logging handlers that write to them (Hydra's, MLflow's), which hold the streams they were made
    with. Jobs run one after another in one process (a sequential sweep) each get their own label;
    what the process writes between and after them (the sweep's report) is unlabelled."""
    if not _labels:
        originals = {id(sys.stdout): sys.stdout, id(sys.stderr): sys.stderr}
        replaced = {key: _Prefixed(stream, "") for key, stream in originals.items()}
        _labels.extend(replaced.values())
        sys.stdout, sys.stderr = replaced[id(sys.stdout)], replaced[id(sys.stderr)]
        loggers = [logging.getLogger(), *(logging.getLogger(name) for name in logging.root.manager.loggerDict)]
        for logger in loggers:
            for handler in logger.handlers:
                if isinstance(handler, logging.StreamHandler) and id(handler.stream) in replaced:
                    handler.setStream(replaced[id(handler.stream)])
    for stream in _labels:
        stream.prefix = f"[{label}] "
    try:
        yield
    finally:
        for stream in _labels:
            stream.prefix = ""


def plain(markdown: str) -> str:
    """Markdown as a terminal reads it: no `**`, backticks or `_italic_` markers, no hard-break spaces, tables kept."""
    text = re.sub(r"\*\*(.+?)\*\*", r"\1", markdown)
    text = re.sub(r"`([^`]*)`", r"\1", text)
    text = re.sub(r"(?m)^_(.+)_ *$", r"\1", text)  # a whole line in italics: a footnote
    return re.sub(r"(?m) {2}$", "", text)
