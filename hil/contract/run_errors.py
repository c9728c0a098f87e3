"""The errors that end a run: the firmware does not answer, is of another design, or the link broke."""
from __future__ import annotations

from pipebot.common.errors import UserError


class HilError(UserError):
    """The run could not go on: no answer, wrong firmware, broken link."""


class HashMismatch(HilError):
    """The firmware was built from another design."""


class LinkError(RuntimeError):
    """The link broke (port closed, bus error); the message says which."""
