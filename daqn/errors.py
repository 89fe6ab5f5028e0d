"""The error a bad config raises, and the checks that raise it."""


class ConfigError(ValueError):
    """A config value or combination that cannot run; the message names the valid choices."""


def shown(value: object, most: int = 80) -> str:
    """`value` as a message shows it: quoted and escaped (a newline in a file name cannot forge a log line), and cut
    to about `most` characters (a 10,000-character name is not a message)."""
    text = repr(str(value))
    return text if len(text) <= most else f"{text[: most - 1]}…' ({len(str(value)):,} characters)"


def positive_int(value: object, key: str) -> int:
    """`value` if it is a whole number of at least 1, else a ConfigError naming `key`."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{key}={value!r}; it must be a positive integer")
    return value


def number_in(value: object, key: str, low: float, high: float) -> float:
    """`value` if it is a number in [low, high], else a ConfigError naming `key` and the range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        raise ConfigError(f"{key}={value!r}; it must be a number from {low} to {high}")
    return float(value)


def non_negative_int(value: object, key: str) -> int:
    """`value` if it is a whole number of at least 0, else a ConfigError naming `key`."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"{key}={value!r}; it must be a whole number of at least 0")
    return value


def boolean(value: object, key: str) -> bool:
    """`value` if it is true or false (not `no`, `maybe` or 0), else a ConfigError naming `key`."""
    if not isinstance(value, bool):
        raise ConfigError(f"{key}={value!r}; it must be true or false")
    return value


def positive_number(value: object, key: str, none: str | None = None) -> float | None:
    """`value` if it is a number above 0 (infinity included), else a ConfigError naming `key`;
    with `none` (what null means), null is accepted too."""
    if value is None and none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ConfigError(f"{key}={value!r}; it must be a positive number" + (f", or null ({none})" if none else ""))
    return float(value)


# The errors a command reports in one line (daqn.cli), here so that catching them imports neither torch nor MLflow.


class UnwritableFile(OSError):
    """A file DAQN could not write: the disk is full or the folder refuses it."""


class StoreFault(RuntimeError):
    """The store cannot be opened, or stopped answering where no journal can stand in: one line, with what to do."""


class StoreOutage(RuntimeError):
    """A run finished (or stopped) while its store was not answering; its journal holds what the store lacks."""


class SeedsFailed(RuntimeError):
    """Seeds of a lockstep group (daqn.dqn.lockstep) whose runs failed, each seed's error in one line; `results`: the
    others', which finished."""

    def __init__(self, failures: dict[int, Exception], results: dict[int, dict]):
        self.failures, self.results = failures, results
        lines = [
            f"seed {seed}: {type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
            for seed, error in failures.items()
        ]
        super().__init__(f"{len(failures)} seed(s) of this lockstep job failed, the others finished: " + "; ".join(lines))

    def __reduce__(self):  # across a launcher's process boundary, with its parts
        return SeedsFailed, (self.failures, self.results)
