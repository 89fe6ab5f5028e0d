"""The error a bad config raises, and the checks that raise it."""


class ConfigError(ValueError):
    """A config value or combination that cannot run; the message names the valid choices."""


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
