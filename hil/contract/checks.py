"""What a scenario's ``[[checks]]`` can name and how it compares: the metrics' names, the tolerances they take.

This is the vocabulary the scenario schema (hil/contract/scenario_schema.py) checks a file against and the
harness computes into: :data:`METRICS` by hil/results/metrics.py (which defines each precisely), and
:data:`FAULT_METRICS` by hil/faults/fault_metrics.py for a run with faults. A metric's name says its unit
(``_s``, ``_deg``, ``_Nm``, ``_pct``, ``_mps``, ``_periods``), or what it counts; checks compare the value as it
is named (``fault_periods_to_safe <= 2``).
"""
from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Any, Callable

_WHEEL = ("initial_Nm", "peak_Nm", "final_mean_Nm", "converge_s", "ripple_pp_Nm", "ripple_dev_Nm")

METRICS: dict[str, str] = {
    "v_setpoint_mps": "V_d at the end of the run",
    "v_step_time_s": "time of the last set-point change",
    "v_rise_time_s": "10-90 % rise time of the last step",
    "v_time_to_90pct_s": "time from the step to 90 % of it",
    "v_reach_s": "time from the step to the first entry into the velocity band",
    "v_settle_s": "time from the step after which v stays in the velocity band",
    "v_overshoot_pct": "overshoot beyond V_d, % of the step",
    "v_ss_error_mps": "mean v - V_d over the final part",
    "v_ss_error_pct": "mean v - V_d over the final part, % of |V_d|",
    **{f"{a}_{k}": d.replace("@", a) for a in ("phi", "psi") for k, d in (
        ("settle_s", "time after which |@| stays below the angle tolerance"),
        ("max_after_deg", "max |@| from after_s on, deg"),
        ("peak_deg", "max |@|, deg"),
        ("ss_deg", "mean @ over the final part, deg"))},
    **{f"tau{i}_{k}": f"wheel {i}: {k}" for i in (1, 2, 3) for k in _WHEEL},
    "tau_initial_max_abs_Nm": "largest |tau_i| of the first command",
    "tau_peak_Nm": "largest |tau_i| of the run",
    "tau_final_max_abs_Nm": "largest |final mean of tau_i|",
    "tau_converge_s": "latest torque convergence of the three wheels",
    "tau_ripple_pp_Nm": "largest peak-to-peak torque after convergence",
    "tau_ripple_dev_Nm": "largest deviation from the mean after convergence",
}
"""Every metric hil/results/metrics.py's ``compute`` returns, with what it is."""

FAULT_METRICS: dict[str, str] = {
    "fault_start_s": "start of the first fault",
    "fault_end_s": "end of the last fault (None: it lasts to the end of the run)",
    "fault_periods_to_safe": "periods from the fault's start to the first answer with zero torque "
                             "and the firmware not in RUN (the fault's first step is period 1)",
    "fault_safe_excess_periods": "fault_periods_to_safe minus (watchdog_periods + 1) of the design: <= 0 "
                                 "when the firmware is as fast as its watchdog promises",
    "fault_safe_state": "STATUS.STATE then (0 INIT, 1 RUN, 2 SAFE, 3 FAULT)",
    "fault_safe_reason": "STATUS.REASON then (1 IMU_TIMEOUT, 2 WHEELS_TIMEOUT, 3 LINK_TIMEOUT, 4 OUT_OF_RANGE, ...)",
    "fault_periods_to_zero_torque": "periods from the fault's start to the first step whose wheels get zero "
                                    "torque (the firmware's answer, or the drivers' hold running out)",
    "fault_recover_s": "time from the fault's end to the first answer in RUN",
    "fault_missed_steps": "steps with no answer to their own step",
    "fault_late_answers": "answers to another step than the one awaited (booked, not acted on)",
    "fault_corrupt_accepted": "steps whose torques differ from the firmware's model fed only intact frames "
                              "(a corrupted frame was acted on)",
    "fault_model_mismatch": "steps whose torque answers differ from the firmware's model fed what the "
                            "firmware got (the model, or the deframer's verdicts, disagree with the firmware)",
    "fault_frames_lost": "frames the faults removed (dropped, cut, lost to the bus CRC, sent to a dead firmware)",
    "fault_frames_corrupted": "frames whose bits the faults changed",
    "fault_frames_crc_rejected": "frames a deframer dropped (serial_ber)",
    "fault_rejected": "firmware RX_REJECTED, increase over the run (COUNTERS)",
    "fault_rejects_bad_frame": "firmware REJECTS.BAD_FRAME, increase over the run",
    "fault_rejects_out_of_range": "firmware REJECTS.OUT_OF_RANGE, increase over the run",
    "fault_rejects_bad_length": "firmware REJECTS.BAD_LENGTH, increase over the run",
    "fault_rejects_unknown_id": "firmware REJECTS.UNKNOWN_ID, increase over the run",
    "fault_duplicates_dropped": "firmware SEQUENCE.DUPLICATES, increase over the run (where the firmware has it)",
    "fault_far_step_rejected": "firmware GUARDS.FAR_STEP (stamps rejected as too far ahead or behind), increase over "
                               "the run (None where the firmware has no GUARDS)",
    "fault_hostile_frames": "frames the hostile kinds made or changed (future_step, absurd_status, torque_beyond, "
                            "foreign_hash)",
    "fault_hostile_accepted": "hostile answers the harness acted on (a TORQUE applied, a STATUS taken as the "
                              "firmware's state): 0 when it refused every one",
    "fault_refused_answers": "answers the harness refused, all reasons (hil/contract/answers.py; metrics.json's "
                             "refused_answers has them by reason)",
    "fault_torque_jump_Nm": "restart: largest |tau_i| change from the last answer before the kill to the "
                            "first after the restart",
    "fault_max_tilt_deg": "largest |phi| or |psi| from the fault's start on, deg",
    "fault_steps_off_nominal": "steps whose torque answers differ from the firmware's model fed the frames as "
                               "the harness made them (no link fault); steps the firmware is down count",
    "fault_stabilized_or_stopped": "1 when the run ends with |phi| and |psi| below the angle tolerance "
                                   "(metrics.angle_tol_deg) or stopped safely, else 0",
    "fault_stopped_safely": "1 when the run ends with zero torque on the wheels and the firmware not in RUN "
                            "(or down), else 0",
}
"""Every fault metric, with what it is (hil/faults/fault_metrics.py computes them for a run with faults)."""

CHECK_METRICS: dict[str, str] = {**METRICS, **FAULT_METRICS}
"""Every metric a check can name: :data:`METRICS` and :data:`FAULT_METRICS` of a fault run."""

COMPARISONS: dict[str, Callable[[float, Any], bool]] = {
    "<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge,
    "between": lambda v, th: th[0] <= v <= th[1],
}
"""Check comparisons; ``between`` takes a threshold ``[low, high]`` (inclusive)."""


@dataclass(frozen=True)
class MetricOptions:
    """Tolerances of the metric definitions (hil/results/metrics.py; a scenario's ``[metrics]``).

    Attributes
    ----------
    v_band_pct : float
        Velocity band, % of the step.
    angle_tol_deg : float
        Angle settling tolerance, deg.
    after_s : float
        Start of the ``*_max_after_deg`` metrics, s.
    torque_band_Nm : float
        Torque convergence band, N*m (the paper's 30 N*mm).
    final_fraction : float
        The final part of the run, for the final means.
    """

    v_band_pct: float = 2.0
    angle_tol_deg: float = 0.5
    after_s: float = 1.0
    torque_band_Nm: float = 0.03
    final_fraction: float = 0.2


@dataclass(frozen=True)
class Check:
    """One pass/fail criterion of a scenario: ``metric compare threshold``.

    ``known`` (the scenario's ``known = "docs/errata.md E9"``) declares that the check is known not to hold,
    and why: its verdict is then :data:`KNOWN` while it fails and :data:`XPASS` once it holds (:func:`verdict`).
    """

    name: str
    metric: str
    compare: str
    threshold: float | tuple[float, float]
    claim: str
    known: str = ""


# --- verdicts ---------------------------------------------------------------------------------------------------
# One rule for `pipebot hil`, `reproduce`, `faults` and the pytest plug-in, as pytest's strict xfail: a check
# declared known not to hold is reported with its reason and does not fail the run while it fails; once it
# holds, the declaration is out of date, and that fails the run until `known` is removed (kept honest).
PASS, FAIL, KNOWN, XPASS = "PASS", "FAIL", "KNOWN", "XPASS"
"""A check's verdicts: it holds; it fails; it fails as declared (``known``); it holds although declared known."""
VERDICTS: dict[str, str] = {
    PASS: "the check holds",
    FAIL: "the check does not hold",
    KNOWN: "known deviation: the check does not hold, as its `known` declares (does not fail the run)",
    XPASS: "unexpected pass: the check holds although declared known; remove `known` (fails the run)",
}
"""Every verdict with what it means (the words of the terminal summary, the report and docs/errata.md)."""
FAILING: frozenset[str] = frozenset({FAIL, XPASS})
"""The verdicts that fail a run (exit status 1, a JUnit ``<failure>``, a failed plug-in assertion)."""


def verdict(held: bool, known: str = "") -> str:
    """The verdict of a check whose comparison ``held`` (or not), declared ``known`` (a reason) or not.

    Parameters
    ----------
    held : bool
        The measured value met the threshold (a missing metric does not).
    known : str
        The check's ``known`` reason; empty: not declared.

    Returns
    -------
    str
        :data:`PASS`, :data:`FAIL`, :data:`KNOWN` or :data:`XPASS`.
    """
    if known:
        return XPASS if held else KNOWN
    return PASS if held else FAIL


def fails(v: str) -> bool:
    """Whether verdict ``v`` fails the run (:data:`FAILING`)."""
    return v in FAILING


def verdict_note(v: str, known: str = "") -> str:
    """What to print beside a verdict: the known deviation's reason, or what to do about an unexpected pass."""
    if v == KNOWN:
        return f"known deviation: {known}"
    if v == XPASS:
        return f"unexpected pass, remove `known` ({known})"
    return ""


def verdict_counts(verdicts: list[str]) -> str:
    """``6 pass, 1 known deviation (does not fail the run)``: how many of each verdict, in :data:`VERDICTS`'
    order; the progress lines and summaries of ``pipebot hil``, ``reproduce`` and ``faults``."""
    words = {PASS: "pass", FAIL: "fail", KNOWN: "known deviation (does not fail the run)",
             XPASS: "unexpected pass (fails the run: remove `known`)"}
    return ", ".join(f"{verdicts.count(v)} {w}" for v, w in words.items() if v in verdicts) or "no checks"


def progress_text(verdicts: list[str]) -> str:
    """``6/7 checks pass, 1 known deviation``: the progress line of a run in ``reproduce`` and ``faults``."""
    extra = [f"{verdicts.count(v)} {w}" for v, w in ((KNOWN, "known deviation"), (XPASS, "unexpected pass"))
             if v in verdicts]
    return ", ".join([f"{verdicts.count(PASS)}/{len(verdicts)} checks pass", *extra])
