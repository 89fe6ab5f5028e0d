class ConfigError(ValueError):
    """A config value or combination that cannot run; the message names the valid choices."""
