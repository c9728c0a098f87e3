"""The exceptions a user can cause; the CLI prints them as one line and exits 2."""


class UserError(Exception):
    """Something the user can fix; the message says what."""


class ConfigError(UserError, ValueError):
    """A configuration value is missing, unknown, mistyped or non-physical."""


class DesignError(UserError, ValueError):
    """The design cannot be made as configured; the message says what to change."""


def shown(value: object, limit: int = 60) -> str:
    """``repr(value)`` for a one-line error, bounded.

    A hostile file's value must not make the message the problem: an integer of 10**5000 cannot even be
    repr'd (Python refuses ints above 4300 digits), a 50 MB string would swamp the line. Integers beyond
    ``10**limit`` are told by their size, other reprs are cut to ``limit`` characters.
    """
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 3.33 * limit:
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    try:
        text = repr(value)
    except (ValueError, RecursionError):  # ints inside lists beyond the digit limit; lists nested too deep
        return f"a {type(value).__name__} too large to show"
    return text if len(text) <= limit else text[:limit - 3] + "..."
