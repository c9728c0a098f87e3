"""How long a run waits for the firmware: the handshake, one step's answer, a silence that ends the run."""
from __future__ import annotations

HANDSHAKE_TIMEOUT_S = 2.0
"""The longest wait for the STATUS that answers the set-point before the first step."""
HANDSHAKE_RETRY_S = 0.25
"""The handshake sends its SETPOINT again after this long without an answer."""
ANSWER_TIMEOUT_S = 1.0
"""The default longest wait for one step's answer; past it the step is missed (a lost frame), not the end of the run.

Long on purpose: an answer that is merely slow (QEMU or a pty on a loaded 2-core machine take tens, at
worst hundreds, of milliseconds) must not become a missed step, or the torques would depend on the host's
load. A run over a link known to lose frames may pass a shorter ``answer_timeout_s`` (``pipebot hil
--answer-timeout``) and accept that a slow answer then counts as lost. A fault run knows from the
firmware's model which answers will come, and never waits for the others."""
MAX_SILENCE_S = 2.0
"""Unexplained missed steps in a row whose waits add up to this end the run (at least two): a dead firmware,
not a lossy link (a link losing 20 % of the steps' frames misses 8 in a row about once in 2.5 million steps)."""
