"""The exceptions a user can cause; the CLI prints them as one line and exits 2."""


class UserError(Exception):
    """Something the user can fix; the message says what."""


class ConfigError(UserError, ValueError):
    """A configuration value is missing, unknown, mistyped or non-physical."""


class DesignError(UserError, ValueError):
    """The design cannot be made as configured; the message says what to change."""
