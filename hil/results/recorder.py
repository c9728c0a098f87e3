"""Everything a run writes into its folder.

Rows and messages are kept as they come; :meth:`Recorder.close` (always
called, also when a run fails) writes them out, so a run that stopped early
keeps what it had:

- ``trajectories.csv``: one row per control step, SI units;
- ``can.log`` (candump) and ``can.asc`` (Vector ASCII), written with
  python-can's own writers, time-stamped with the simulated time in
  lockstep, so any CAN tool opens them;
- ``metrics.json`` and ``junit.xml``: see :mod:`hil.results.report`.
"""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

import can
import numpy as np

COLUMNS = ("t_s", "v_mps", "phi_rad", "phidot_radps", "psi_rad", "psidot_radps",
           "tau1_Nm", "tau2_Nm", "tau3_Nm", "v_ref_mps", "firmware_state")


class Recorder:
    """Collects one run's trajectory and wire traffic.

    Parameters
    ----------
    folder : path
        The run folder (created).
    channel : str
        Channel name written into the CAN logs.
    """

    def __init__(self, folder: str | Path, channel: str = "vcan0") -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.channel = channel
        self.rows: list[tuple] = []
        self.messages: list[tuple[float, int, bytes, bool]] = []
        self._closed = False

    def row(self, t: float, state: Sequence[float], tau: Sequence[float], v_ref: float, fw_state: str) -> None:
        """One control step: the plant state at ``t`` and the torques applied from ``t`` on."""
        _, v, phi, phidot, psi, psidot = state
        self.rows.append((t, v, phi, phidot, psi, psidot, tau[0], tau[1], tau[2], v_ref, fw_state))

    def message(self, can_id: int, data: bytes, tx: bool, t: float) -> None:
        """One wire message; ``tx`` is harness-to-firmware."""
        self.messages.append((t, can_id, data, tx))

    def arrays(self) -> dict[str, np.ndarray]:
        """The trajectory as one array per column (numeric columns only)."""
        if not self.rows:
            return {c: np.zeros(0) for c in COLUMNS[:-1]}
        cols = list(zip(*self.rows))
        return {c: np.asarray(v, dtype=float) for c, v in zip(COLUMNS[:-1], cols[:-1])}

    def close(self) -> None:
        """Write trajectories.csv, can.log and can.asc (once)."""
        if self._closed:
            return
        self._closed = True
        with open(self.folder / "trajectories.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(COLUMNS)
            for r in self.rows:
                w.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in r])
        writers = [can.io.CanutilsLogWriter(self.folder / "can.log", channel=self.channel),
                   can.io.ASCWriter(self.folder / "can.asc", channel=1)]
        try:
            for t, can_id, data, tx in self.messages:
                msg = can.Message(timestamp=t, arbitration_id=can_id, data=data, is_extended_id=False,
                                  is_rx=not tx, channel=self.channel)
                for w in writers:
                    w.on_message_received(msg)
        finally:
            for w in writers:
                w.stop()
