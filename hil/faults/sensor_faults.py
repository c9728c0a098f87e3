"""Sensor faults: what the IMU or the encoders report while a fault acts.

They act on the raw signal values of a step's IMU and WHEELS messages,
before encoding (so the wire codec saturates what they produce, as it does
for any sensor reading), in the order the faults are declared:

- ``silent``: the stream's message is not sent (the sensor stopped);
- ``stuck``: its signals keep the values of the step before the fault;
- ``bias``: ``value`` (SI units of the signal) is added from the start on (a step);
- ``noise``: Gaussian noise of ``std`` (SI units), drawn per step from the fault's seed;
- ``beyond_range``: the attitude signals (PHI by default) read ``angle_deg``
  (default :data:`DEFAULT_BEYOND_FACTOR` times the design range), a tilt the
  design does not cover.

WHEELS' STEP stamp is the frame's own sequence number, not a measurement: no
sensor fault changes it.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from pipebot.hil.contract.fault_schema import SENSORS, Fault
from pipebot.hil.links.wire_codec import Wire

DEFAULT_BEYOND_FACTOR = 1.5
"""beyond_range without angle_deg: the design's ``ranges.angle_rad`` times this."""

Msgs = list[tuple[str, dict[str, int]]]


class SensorFaults:
    """The sensor faults of a scenario, resolved to steps.

    Parameters
    ----------
    faults : sequence of Fault
        Every fault of the scenario (the sensor kinds are taken).
    wire : Wire
        For the signals' scales.
    period_s, n_steps : float, int
        Control period and the run's length (fault ranges in steps).
    angle_range_rad : float
        The design's attitude range (``inputs.config.ranges.angle_rad``).
    """

    def __init__(self, faults: Any, wire: Wire, period_s: float, n_steps: int, angle_range_rad: float) -> None:
        self.items = [(f, *f.steps(period_s, n_steps)) for f in faults if f.sensor is not None]
        self.wire = wire
        self.angle_range_rad = angle_range_rad
        self._held: dict[int, dict[str, int]] = {}   # stuck: fault index -> values held
        self._last: dict[str, dict[str, int]] = {}   # the last values sent per message, for stuck

    def apply(self, k: int, msgs: Msgs) -> Msgs:
        """Step k's messages with every sensor fault active at k applied."""
        out: Msgs = []
        for name, raw in msgs:
            raw = dict(raw)
            keep = True
            for f, k0, k1 in self.items:
                if name != f.sensor.upper() or not k0 <= k < k1:  # type: ignore[union-attr]
                    continue
                keep = keep and self._one(f, k, k0, name, raw)
            if keep:
                out.append((name, raw))
            if name in ("IMU", "WHEELS"):
                self._last[name] = {s: raw[s] for s in SENSORS[name.lower()]}
        return out

    def _one(self, f: Fault, k: int, k0: int, name: str, raw: dict[str, int]) -> bool:
        """Apply fault ``f`` to ``raw`` in place; False when the message is not sent."""
        signals = f.signals or SENSORS[f.sensor]  # type: ignore[index]
        if f.kind == "silent":
            return False
        if f.kind == "stuck":
            held = self._held.setdefault(f.index, dict(self._last.get(name) or {s: raw[s] for s in signals}))
            for s in signals:
                raw[s] = held[s]
        elif f.kind == "bias":
            for s in signals:
                raw[s] += int(round(f.value / self.wire.scale(name, s)))
        elif f.kind == "noise":
            n = np.random.default_rng([f.seed, f.index, k]).standard_normal(len(signals))
            for s, x in zip(signals, n):
                raw[s] += int(round(f.std * float(x) / self.wire.scale(name, s)))
        elif f.kind == "beyond_range":
            angle = math.radians(f.angle_deg) if f.angle_deg is not None else \
                DEFAULT_BEYOND_FACTOR * self.angle_range_rad
            for s in f.signals or ("PHI",):
                raw[s] = int(round(angle / self.wire.scale(name, s)))
        return True
