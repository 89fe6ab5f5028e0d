"""Where a job's time goes: seconds per stage (start-up, data, auto-encoder, DQN, evaluation, video,
tracking), each counted exclusively: a stage entered inside another (an evaluation inside DQN
training, an MLflow write inside either) pauses the outer one; `other` is the rest of the job
(building the env and networks, checkpoints, the final artifacts). The DQN run logs them as
`perf/time/<stage>` metrics and the job prints them in one line.
"""

import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager

import psutil

STAGES = ("start-up", "data", "auto-encoder", "DQN", "evaluation", "video", "tracking", "other")

_spent: Counter[str] = Counter()
_open: list[list] = []  # [stage, started] of the stages entered and not left, innermost last
_started_once = False
_job_started = time.perf_counter()


@contextmanager
def stage(name: str) -> Iterator[None]:
    now = time.perf_counter()
    if _open:  # the enclosing stage stops counting while this one runs
        outer = _open[-1]
        _spent[outer[0]] += now - outer[1]
    _open.append([name, now])
    try:
        yield
    finally:
        now = time.perf_counter()
        _spent[name] += now - _open.pop()[1]
        if _open:
            _open[-1][1] = now


def start_job() -> None:
    """Begin a job's count: the seconds since the process started (interpreter, imports) are its
    start-up, for the first job of a process only (a sweep's worker runs several)."""
    global _started_once, _job_started
    _spent.clear()
    _job_started = time.perf_counter()
    if not _started_once:
        _started_once = True
        _spent["start-up"] = max(0.0, time.time() - psutil.Process().create_time())


def spent() -> dict[str, float]:
    """Seconds per stage of this job so far, in STAGES order (stages not entered are 0)."""
    counted = {name: _spent.get(name, 0.0) for name in STAGES}
    within_job = sum(value for name, value in counted.items() if name != "start-up")
    counted["other"] = max(0.0, time.perf_counter() - _job_started - within_job)
    return counted


def line(seconds: dict[str, float]) -> str:
    return "time: " + ", ".join(f"{name} {value:.1f} s" for name, value in seconds.items())
