"""How long a run waits for the firmware: the handshake, one step's answer, a silence that ends the run."""
from __future__ import annotations

HANDSHAKE_TIMEOUT_S = 2.0
"""The longest wait for the STATUS that answers the set-point before the first step."""
HANDSHAKE_RETRY_S = 0.25
"""The handshake sends its SETPOINT again after this long without an answer."""
ANSWER_TIMEOUT_S = 1.0
"""The default longest wait for one step's answer (``pipebot hil --answer-timeout``); past it the step is missed
(a lost frame), not the end of the run.

Long on purpose: an answer that is merely slow (QEMU or a pty on a loaded 2-core machine take tens, at
worst hundreds, of milliseconds) must not become a missed step, or the torques would depend on the host's
load. It is the whole wait only until the link has lost an answer: from then on the run waits as long as
:class:`AnswerClock` says, at most this long. A fault run knows from the firmware's model which answers
will come, waits this long for those, and never waits for the others."""
ANSWER_TIMEOUT_FLOOR_S = 0.005
"""The shortest adaptive wait for an answer (:class:`AnswerClock`): a lost answer costs at least this."""
MAX_SILENCE_S = 2.0
"""Silence that ends a run: the wall time since the firmware last answered a step, looked at when an expected
answer did not come (at least two full waits: ``Patience.of`` in hil/runners/lockstep.py). Time, not a count
of misses: a dead firmware is told within 2 s and a wait, and a lossy but live link, which answers every
few steps, is never ended (losing 10 % of the frames each way, a step misses when its SYNC or its TORQUE is
lost, 19 % of them: 2 s of silence at a 5 ms wait would be 400 misses in a row)."""


class AnswerClock:
    """How long a step waits for its answer: the whole ceiling until the link has lost one, then adaptive.

    While every answer came, the wait is ``ceiling_s``: on a link that does not lose frames it costs
    nothing (the answer ends it) and a slow answer on a loaded host is waited for, so the torques do
    not depend on the load. Once a wait ran out with no answer (a lost frame, or a dead firmware), the
    wait is TCP's retransmission timeout (RFC 6298) of the measured answer times: ``srtt + 4 * rttvar``
    (gains 1/8 and 1/4), clamped to ``[floor_s, ceiling_s]``, so a lost answer costs a few ms on a fast
    link. An answer that comes after its wait ran out (a late answer to that step) was slow, not lost:
    its time is a sample too, which raises the wait at once (rttvar grows by a quarter of the surprise).

    Parameters
    ----------
    ceiling_s : float
        The longest wait (``--answer-timeout``).
    floor_s : float
        The shortest adaptive wait (:data:`ANSWER_TIMEOUT_FLOOR_S`, at most ``ceiling_s``).
    first_rtt_s : float, optional
        A first sample: the handshake's round trip, so that a loss before any step was answered is not
        waited for at the ceiling again.
    """

    def __init__(self, ceiling_s: float = ANSWER_TIMEOUT_S, floor_s: float = ANSWER_TIMEOUT_FLOOR_S,
                 first_rtt_s: float | None = None) -> None:
        self.ceiling_s, self.floor_s = ceiling_s, min(floor_s, ceiling_s)
        self.srtt: float | None = None
        self.rttvar = 0.0
        self.lossy = False
        self.timeout = ceiling_s
        self.lost_count = 0
        self.slow_count = 0
        if first_rtt_s is not None:  # the handshake's round trip (an upper bound: it may include a retry)
            self.answered(first_rtt_s)

    def figures(self) -> dict[str, float | int | bool | None]:
        """What the clock measured, for metrics.json (``answer_wait``)."""
        return {"ceiling_s": self.ceiling_s, "floor_s": self.floor_s, "adaptive": self.lossy,
                "last_wait_s": self.timeout, "srtt_s": self.srtt, "rttvar_s": self.rttvar,
                "waits_ran_out": self.lost_count, "answers_after_their_wait": self.slow_count}

    def answered(self, rtt_s: float) -> None:
        """An answer came ``rtt_s`` after its step's frames went out."""
        if self.srtt is None:
            self.srtt, self.rttvar = rtt_s, rtt_s / 2.0
        else:
            self.rttvar += 0.25 * (abs(self.srtt - rtt_s) - self.rttvar)
            self.srtt += 0.125 * (rtt_s - self.srtt)
        if self.lossy:
            self._adapt()

    def lost(self) -> None:
        """A wait ran out with no answer: from now on the wait adapts."""
        self.lost_count += 1
        if not self.lossy:
            self.lossy = True
            self._adapt()

    def slow(self, rtt_s: float) -> None:
        """The answer to a step whose wait ran out came after all, ``rtt_s`` after its frames went out."""
        self.slow_count += 1
        self.answered(rtt_s)

    def _adapt(self) -> None:
        rto = self.ceiling_s if self.srtt is None else self.srtt + 4.0 * self.rttvar
        self.timeout = min(self.ceiling_s, max(self.floor_s, rto))
