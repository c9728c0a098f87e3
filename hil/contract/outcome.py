"""What a run produced besides its files (:class:`RunOutcome`), and the guard that books its end (:func:`guarded`)."""
from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from typing import Iterator

from pipebot.designer.wire import STATES
from pipebot.hil.contract.run_errors import HilError, LinkError


@dataclass
class RunOutcome:
    """What a run produced besides the files the recorder wrote."""

    steps_done: int = 0
    status: dict[str, int] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    rejects: dict[str, int] = field(default_factory=dict)
    sequence: dict[str, int] = field(default_factory=dict)  # SEQUENCE: DUPLICATES, LATE, MISSED_PERIODS, SYNC_IGNORED
    states_seen: list[str] = field(default_factory=list)
    firmware_hash32: int | None = None
    wall_s: float = 0.0
    error: str | None = None
    missed_steps: int = 0       # steps with no answer to step k (the wheels held, then zero: Hold)
    late_answers: int = 0       # TORQUEs answering another step than the one awaited: booked, not acted on
    foreign_frames: int = 0     # received frames that are no answer of the firmware (another node on a shared bus)
    fault_metrics: dict[str, float | None] = field(default_factory=dict)  # hil/faults/fault_metrics.py
    refused_answers: dict[str, int] = field(default_factory=dict)  # by reason (hil/contract/answers.py): not acted on
    other_messages: dict[str, dict[str, int]] = field(default_factory=dict)  # the last of each other firmware message
    answer_wait: dict[str, float | int | bool | None] = field(default_factory=dict)  # AnswerClock.figures() (waits.py)

    def note(self, name: str, raw: dict[str, int]) -> None:
        """Book a message from the firmware that :class:`pipebot.hil.contract.answers.AnswerGuard` passed.

        STATUS, COUNTERS, REJECTS and SEQUENCE have fields of their own; any other firmware message (one a
        newer firmware adds) is kept by name in :attr:`other_messages`, the last of each.
        """
        if name == "STATUS":
            self.status = raw
            s = raw["STATE"]
            state = STATES[s] if 0 <= s < len(STATES) else f"STATE {s}"  # the guard refuses these before: never here
            if not self.states_seen or self.states_seen[-1] != state:
                self.states_seen.append(state)
        elif name == "COUNTERS":
            self.counters = raw
        elif name == "REJECTS":
            self.rejects = raw
        elif name == "SEQUENCE":
            self.sequence = raw
        else:
            self.other_messages[name] = raw

    def refuse(self, why: str) -> None:
        """Count one answer refused for ``why`` (a reason of hil/contract/answers.py)."""
        self.refused_answers[why] = self.refused_answers.get(why, 0) + 1


@contextlib.contextmanager
def guarded(out: RunOutcome) -> Iterator[None]:
    """Book the run's wall time and its error (a broken link becomes a HilError)."""
    t0 = time.monotonic()
    try:
        yield
    except (LinkError, OSError) as exc:  # OSError: a port or socket call the link did not wrap (pyserial's)
        out.error = f"the link to the firmware broke at step {out.steps_done}: {exc}"
        raise HilError(out.error) from None
    except HilError as exc:
        out.error = str(exc)
        raise
    finally:
        out.wall_s = time.monotonic() - t0
