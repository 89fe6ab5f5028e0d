"""`launch.seeds_per_process=K`: the sweep's jobs that differ only in their seed go K to one job (`launch.group`),
which trains them in lockstep (daqn.dqn.lockstep); every other job is launched as it was.

The launcher is wrapped, so every sweep (basic, sequential, tuning) groups alike, and each grouped job's result is
unpacked into one result per seed, in the order the sweep asked for them: the sweeper, its tuning study and the
analysis see the same member runs, and the same results, as one by one.
"""

import copy
from collections.abc import Sequence
from typing import Any

from hydra.core.utils import JobReturn, JobStatus
from hydra.plugins.launcher import Launcher

from daqn.errors import SeedsFailed, positive_int


def groups(jobs: Sequence[Sequence[str]], size: int) -> list[list[int]]:
    """The jobs' indices, in groups of at most `size` that differ only in their `seed=` override (in the order
    the first of each group was asked); a job with no seed override is a group of its own."""
    by_rest: dict[tuple[str, ...], list[list[int]]] = {}
    ordered: list[list[int]] = []
    for index, overrides in enumerate(jobs):
        seeds = [o for o in overrides if o.startswith("seed=")]
        if len(seeds) != 1:
            ordered.append([index])
            continue
        rest = tuple(o for o in overrides if not o.startswith("seed="))
        chunks = by_rest.setdefault(rest, [])
        if not chunks or len(chunks[-1]) == size:
            chunks.append([])
            ordered.append(chunks[-1])
        chunks[-1].append(index)
    return ordered


def seed_of(overrides: Sequence[str]) -> str:
    return next(o for o in overrides if o.startswith("seed=")).partition("=")[2]


class Grouping:
    """A launcher that runs groups of seeds as one job each and answers one result per seed."""

    def __init__(self, launcher: Launcher, size: int):
        self.launcher, self.size = launcher, size

    def __getattr__(self, name: str) -> Any:  # everything else is the wrapped launcher's
        return getattr(self.launcher, name)

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        grouped = groups(job_overrides, self.size)
        batch = []
        for members in grouped:
            first = list(job_overrides[members[0]])
            if len(members) > 1:
                first.append(f"launch.group=[{','.join(seed_of(job_overrides[i]) for i in members)}]")
            batch.append(first)
        results = self.launcher.launch(batch, initial_job_idx)
        answers: list[JobReturn | None] = [None] * len(job_overrides)
        for members, result in zip(grouped, results, strict=True):
            if len(members) == 1:
                answers[members[0]] = result
                continue
            for place, index in enumerate(members):
                answers[index] = _one_seed(result, place, int(seed_of(job_overrides[index])), job_overrides[index])
        assert all(a is not None for a in answers)
        return answers  # type: ignore[return-value]


def _one_seed(result: JobReturn, place: int, seed: int, overrides: Sequence[str]) -> JobReturn:
    """Seed `seed`'s share of a grouped job's result: its own value, or its own failure (SeedsFailed), or the
    group's failure where the whole job failed."""
    own = copy.copy(result)
    own.overrides = list(overrides)
    error = result._return_value
    if result.status == JobStatus.COMPLETED:
        own._return_value = result._return_value[place]
    elif isinstance(error, SeedsFailed) and seed not in error.failures:
        own.status, own._return_value = JobStatus.COMPLETED, error.results[seed]
    elif isinstance(error, SeedsFailed):
        own._return_value = error.failures[seed]
    return own


def wrap(launcher: Launcher, seeds_per_process: object) -> Launcher:
    """The sweep's launcher, grouping seeds when `launch.seeds_per_process` > 1."""
    size = positive_int(seeds_per_process, "launch.seeds_per_process")
    return launcher if size == 1 else Grouping(launcher, size)  # type: ignore[return-value]
