"""What a sweep's terminal says as it launches: one line for the jobs of a batch, folded to what varies among them
(`30 jobs, 2 at a time: arm dqn, daqn_all, first_layer_all × seed 0–9`), where the launcher would list every job's
overrides (and joblib its Parallel's repr); and the count its jobs' lines read (`[12/30]`, daqn.terminal.SweepCount).
`log.verbose=true` keeps the launcher's own lines.
"""

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra.core.utils import JobReturn
from hydra.plugins.launcher import Launcher

from daqn import terminal
from daqn.study import tune

log = logging.getLogger(__name__)


# What the sweeper itself adds to a job's overrides (its sweep's token, a tuning trial's place, a lockstep group): how
# the job finds its study, never what the user compares; left out of the line.
PLUMBING = ("launch.sweep", "launch.group", "tune.trial")


def _shown(value: str) -> str:
    """A value as the line gives it: a float a tuning study drew to 3 significant figures (as `tune.shown` gives it)."""
    try:
        number = float(value)
    except ValueError:
        return value
    return value if value.lstrip("-").isdigit() else f"{number:.3g}"


def _span(values: list[str]) -> str:
    """A key's values as the line gives them: integers as the tuning lines give seeds (`tune.seed_span`: `0–9` for
    consecutive ones), others in the order asked."""
    if all(v.lstrip("-").isdigit() for v in values):
        return tune.seed_span(values)
    return ", ".join(_shown(v) for v in values)


def folded(jobs: Sequence[Sequence[str]]) -> str:
    """What varies among the jobs' overrides, key by key (`arm dqn, daqn_all × seed 0–9`); '' where nothing does."""
    values: dict[str, list[str]] = {}
    for overrides in jobs:
        for override in overrides:
            key, _, value = override.partition("=")
            seen = values.setdefault(key, [])
            if value not in seen:
                seen.append(value)
    shown = {key: seen for key, seen in values.items() if len(seen) > 1 and key.lstrip("+") not in PLUMBING}
    return " × ".join(f"{key} {_span(seen)}" for key, seen in shown.items())


class Counting:
    """A launcher that counts what it launches for the sweep's progress lines and says it in one line."""

    def __init__(self, launcher: Launcher, sweep_dir: Path, parallel: object, verbose: bool):
        self.launcher, self.verbose, self.parallel, self.sweep_dir = launcher, verbose, parallel, sweep_dir
        self.count = terminal.SweepCount(sweep_dir)
        self.count.begin()

    def __getattr__(self, name: str) -> Any:  # everything else is the wrapped launcher's
        return getattr(self.launcher, name)

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        self.count.launching(len(job_overrides))
        if self.verbose:
            return self.launcher.launch(job_overrides, initial_job_idx)
        varies = folded(job_overrides)
        log.info("%d job%s%s%s; each job's full log: %s/<job>/run.log (log.verbose=true: here too)", len(job_overrides),
                 "s" if len(job_overrides) != 1 else "", f", {self.parallel} at a time" if self.parallel else "",
                 f": {varies}" if varies else "", self.sweep_dir)  # fmt: skip
        launcher_logs = [logging.getLogger(n) for n in logging.root.manager.loggerDict if "launcher" in n.lower()]
        levels = [(logger, logger.level) for logger in launcher_logs]
        for logger in launcher_logs:
            logger.setLevel(logging.WARNING)
        try:
            return self.launcher.launch(job_overrides, initial_job_idx)
        finally:
            for logger, level in levels:
                logger.setLevel(level)
