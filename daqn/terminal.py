"""What the terminal shows of a job: progress of its long stages, and which job each line comes from.

- `Progress`: on a terminal, one tqdm bar with rate and ETA; elsewhere (a log file, a pipe, a
  sweep's parallel jobs, whose bars would garble each other) a log line with the same figures
  every `every_seconds`. Counting is a few integer operations per step, so a DQN step pays nothing.
- `labelled(label)`: in a multirun, every line the job writes (logging, prints, MLflow's own
  messages) starts with `[job #N]`, as Hydra numbers the jobs when it launches them; `quiet_into` a file sends
  all but its warnings and errors there instead (the job's own log), so a sweep's terminal shows a line per job.
- `SweepCount`: how far a sweep is (`[12/30] ... ETA`), counted in files of its folder, so jobs in other processes
  and on other machines sharing it count alike.
- `plain(markdown)`: a verdict as a terminal reads it.
"""

import contextlib
import io
import logging
import re
import shutil
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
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


def _stream_handlers() -> list[logging.StreamHandler]:
    loggers = [logging.getLogger(), *(logging.getLogger(name) for name in logging.root.manager.loggerDict)]
    return [
        h
        for lg in loggers
        for h in lg.handlers
        if isinstance(h, logging.StreamHandler) and not isinstance(h, logging.FileHandler)
    ]


@contextmanager
def labelled(label: str, quiet_into: Path | None = None) -> Iterator[None]:
    """Within it, every line this process writes starts with `[label]`: stdout, stderr and the
    logging handlers that write to them (Hydra's, MLflow's), which hold the streams they were made
    with. Jobs run one after another in one process (a sequential sweep) each get their own label;
    what the process writes between and after them (the sweep's report) is unlabelled. With `quiet_into`, what the
    job prints and logs below a warning goes to that file (Hydra's log of the job, which its file handler writes
    too) and not to the terminal."""
    if not _labels:
        originals = {id(sys.stdout): sys.stdout, id(sys.stderr): sys.stderr}
        replaced = {key: _Prefixed(stream, "") for key, stream in originals.items()}
        _labels.extend(replaced.values())
        sys.stdout, sys.stderr = replaced[id(sys.stdout)], replaced[id(sys.stderr)]
        for handler in _stream_handlers():
            if id(handler.stream) in replaced:
                handler.setStream(replaced[id(handler.stream)])
    for stream in _labels:
        stream.prefix = f"[{label}] "
    with contextlib.ExitStack() as quiet:
        if quiet_into is not None:
            log_file = quiet.enter_context(open(quiet_into, "a", buffering=1))
            quiet.enter_context(contextlib.redirect_stdout(log_file))
            for handler in _stream_handlers():
                if handler.stream in _labels:
                    quiet.callback(handler.setLevel, handler.level)
                    handler.setLevel(max(handler.level, logging.WARNING))
        try:
            yield
        finally:
            for stream in _labels:
                stream.prefix = ""


class SweepCount:
    """How far a sweep is, in files under its folder's `.progress/`: the launching process clears it as the sweep
    starts (`begin`) and adds each batch it launches (`launching`); each job adds itself as it ends (`ended`), which
    answers `[k/N] … · elapsed, ETA` (N: the jobs launched so far; a sequential study's grows by its looks)."""

    def __init__(self, sweep_dir: Path):
        self.folder = Path(sweep_dir) / ".progress"

    def begin(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)  # a sweep folder given again (hydra.sweep.dir) starts at 0
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / "started").write_text(str(time.time()))

    def launching(self, jobs: int) -> None:
        (self.folder / f"launched-{uuid.uuid4().hex}").write_text(str(jobs))

    def ended(self, job: int, said: str) -> str:
        """Job number `job` has ended, having found `said`: its line, e.g. `[12/30] dqn seed 3: eval/reward 231.4
        (5.8 s) · 1m10s in, ETA 2m05s` (`said` alone outside a sweep this count began)."""
        if not (self.folder / "started").exists():
            return said
        (self.folder / f"ended-{job}").touch()
        done = len(list(self.folder.glob("ended-*")))
        total = max(done, sum(int(p.read_text() or 0) for p in self.folder.glob("launched-*")))
        elapsed = time.time() - float((self.folder / "started").read_text())
        left = f", ETA {_duration(elapsed / done * (total - done))}" if done < total else ""
        return f"[{done}/{total}] {said} · {_duration(elapsed)} in{left}"


def plain(markdown: str) -> str:
    """Markdown as a terminal reads it: no `**`, backticks or `_italic_` markers, no hard-break spaces; a link as
    its words (an address of the UI's own, `#/…`, means nothing in a terminal, a full one follows its words);
    tables as aligned columns, and a line for MLflow's invisible end-of-verdict mark nowhere."""
    text = re.sub(r"\*\*(.+?)\*\*", r"\1", markdown)
    text = re.sub(r"`([^`]*)`", r"\1", text)
    text = re.sub(r"\[([^\]]+)\]\(#[^)]*\)", r"\1", text)
    text = re.sub(r"\[([^\]]+)\]\(([^)]+)\)", r"\1 (\2)", text)
    text = re.sub(r"(?m)^_(.+)_ *$", r"\1", text)  # a whole line in italics: a footnote
    text = re.sub(r"(?m)^<!--.*-->\n?", "", text)
    text = re.sub(r"(?m) {2}$", "", text)
    text = re.sub(r"\n{3,}", "\n\n", text)
    return re.sub(r"(?m)(?:^\|.*\|[ \t]*\n?)+", _aligned, text)


def _aligned(table: re.Match) -> str:
    """A markdown table as columns padded to their widest cell, its `|---|` rule as a line of dashes."""
    rows = [[cell.strip() for cell in line.strip().strip("|").split("|")] for line in table.group(0).splitlines()]
    rule = [i for i, row in enumerate(rows) if all(re.fullmatch(r":?-+:?", cell) for cell in row)]
    body = [row for i, row in enumerate(rows) if i not in rule]
    widths = [max(len(row[c]) if c < len(row) else 0 for row in body) for c in range(max(map(len, body)))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=False)).rstrip() for row in body]
    if rule:
        lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines) + ("\n" if table.group(0).endswith("\n") else "")
