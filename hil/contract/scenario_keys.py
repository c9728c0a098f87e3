"""Every key of a scenario file: its bound, and its row of docs/config.md (``pipebot config-doc``).

The validator (hil/contract/scenario_schema.py) takes its key lists and bounds from here, and
tests/test_config_doc.py holds each row's range to what it accepts, so that the reference cannot drift
from the check. ``[[faults]]`` and ``[actuators]`` are hil/contract/fault_schema.py's.
"""
from __future__ import annotations

import functools

from pipebot.common.keydoc import KeyDoc
from pipebot.designer.config import MAX_FLOW_MPS
from pipebot.hil.contract.checks import COMPARISONS, MetricOptions
from pipebot.hil.contract.sensor_settings import (MAX_COUNTS_PER_REV, MAX_LATENCY_PERIODS, MAX_SENSOR_ERROR,
                                                  EncoderSettings, ImuSettings)

# Bounds on everything that sizes memory or time, or that the plant cannot take (tests/hostile/scenarios holds a
# file beyond each). A run costs about 0.3 ms and 260 bytes of memory per step on sil (measured with pipebot hil: 20,000
# steps in 6.3 s and +4.6 MB over 2,000 steps), so 10^6 steps is about 5 minutes and 260 MB: the most one run may take.
MAX_STEPS = 1_000_000
MIN_STEPS = 2        # the metrics need two samples: fewer would evaluate no check and pass vacuously
MAX_DURATION_S = 600.0  # 10 minutes of simulated time, 300 times the paper's runs
MAX_NAME_CHARS = 64  # the name is shown in every line and figure; its run folder is made safe apart (run_folder.py)
MAX_TEXT_CHARS = 2000  # description, check names and claims
MAX_CHECKS = 256
MAX_SEED = 2**64 - 1
INITIAL_BOUNDS = {"phi_deg": 180.0, "psi_deg": 180.0, "phidot_radps": 100.0, "psidot_radps": 100.0, "v_mps": 10.0}
"""|initial value| at most: a half turn, 5 times the rate design range, the flow bound; the plant stays finite there."""
PLANT_BOUNDS = {"mass_kg": ("kg", 1000.0, "mass m"), "Iyy_kgm2": ("kg*m^2", 100.0, "moment of inertia about y"),
                "Izz_kgm2": ("kg*m^2", 100.0, "moment of inertia about z"), "arm_length_m": ("m", 10.0, "arm length L_a"),
                "wheel_radius_m": ("m", 10.0, "wheel radius R"), "diameter_m": ("m", 20.0, "pipe diameter D"),
                "water_density_kgpm3": ("kg/m^3", 20000.0, "rho in eq. (1)"),
                "drag_coefficient": ("", 100.0, "C_d in eq. (1)"), "frontal_area_m2": ("m^2", 100.0, "A in eq. (1)")}
"""``[plant]`` keys: unit, upper bound, meaning. Each is > 0 (the drag terms >= 0) and at most the bound: 400 times
Table 1's robot and 50 times the paper's pipe, beyond any in-pipe robot, so the plant stays finite."""
PLANT_ZERO_OK = ("drag_coefficient", "frontal_area_m2")
"""The ``[plant]`` keys that may be 0 (no drag)."""
MAX_OVERRIDES = 1000
"""Key paths one load may override (``pipebot hil --set``; a sweep sets a few)."""


def _d(x: float) -> str:
    return f"{x:g}"


_IMU, _ENC, _MET = ImuSettings(), EncoderSettings(), MetricOptions()
_SIGNAL_UNITS = "rad, rad/s, rad, rad/s"
_LATENCY = f"0 to {MAX_LATENCY_PERIODS}"
KEY_DOCS: tuple[KeyDoc, ...] = (
    KeyDoc("name", "string", "", "required", f"1 to {MAX_NAME_CHARS} printable characters", "shown in every line"),
    KeyDoc("description", "string", "", '""', f"at most {MAX_TEXT_CHARS} characters",
           "one line: `pipebot scenarios` lists it"),
    KeyDoc("duration_s", "float", "s", "required",
           f"> 0, at most {_d(MAX_DURATION_S)}; {MIN_STEPS} to {MAX_STEPS} control periods", "simulated time"),
    KeyDoc("flow_velocity_mps", "float", "m/s", "the design's pipe.flow_velocity_mps",
           f"-{_d(MAX_FLOW_MPS)} to {_d(MAX_FLOW_MPS)}", "flow velocity V_f, overriding the design's"),
    KeyDoc("setpoint.profile", "list of [t_s, v_mps]", "s, m/s", "required",
           f"first t_s = 0, increasing, below duration_s; at most {MAX_STEPS} steps",
           "velocity set-point V_d: each step held until the next"),
    *(KeyDoc(f"initial.{k}", "float", "deg" if k.endswith("_deg") else "rad/s" if k.endswith("_radps") else "m/s",
             "0", f"-{_d(hi)} to {_d(hi)}", f"initial {k.rsplit('_', 1)[0]}")
      for k, hi in INITIAL_BOUNDS.items()),
    KeyDoc("sensors.seed", "int", "", "0", "0 to 2^64 - 1", "seed of the sensors' noise generators"),
    KeyDoc("sensors.imu.noise_std", "list of 4 float", _SIGNAL_UNITS, str(list(_IMU.noise_std)),
           f"0 to {_d(MAX_SENSOR_ERROR)}", "std of the Gaussian noise on [phi, phidot, psi, psidot]"),
    KeyDoc("sensors.imu.bias", "list of 4 float", _SIGNAL_UNITS, str(list(_IMU.bias)),
           f"-{_d(MAX_SENSOR_ERROR)} to {_d(MAX_SENSOR_ERROR)}", "offset on [phi, phidot, psi, psidot]"),
    KeyDoc("sensors.imu.latency_periods", "int", "control period", str(_IMU.latency_periods), _LATENCY,
           "delay of every IMU reading"),
    KeyDoc("sensors.encoders.counts_per_rev", "int", "count/rev", str(_ENC.counts_per_rev),
           f"0 to {MAX_COUNTS_PER_REV}", "encoder resolution; 0: ideal, the speed of eq. (16)"),
    KeyDoc("sensors.encoders.noise_std_radps", "float", "rad/s", _d(_ENC.noise_std_radps),
           f"0 to {_d(MAX_SENSOR_ERROR)}", "std of the Gaussian noise on each wheel speed"),
    KeyDoc("sensors.encoders.bias_radps", "float", "rad/s", _d(_ENC.bias_radps),
           f"-{_d(MAX_SENSOR_ERROR)} to {_d(MAX_SENSOR_ERROR)}", "offset on each wheel speed"),
    KeyDoc("sensors.encoders.latency_periods", "int", "control period", str(_ENC.latency_periods), _LATENCY,
           "delay of every wheel-speed reading"),
    *(KeyDoc(f"plant.{k}", "float", unit, "the design's",
             f"{'>= 0' if k in PLANT_ZERO_OK else '> 0'}, at most {_d(hi)}",
             f"the simulated robot's {what}; the firmware keeps the design's gains")
      for k, (unit, hi, what) in PLANT_BOUNDS.items()),
    KeyDoc("metrics.v_band_pct", "float", "%", _d(_MET.v_band_pct), "> 0", "velocity band, % of the step"),
    KeyDoc("metrics.angle_tol_deg", "float", "deg", _d(_MET.angle_tol_deg), "> 0", "angle settling tolerance"),
    KeyDoc("metrics.after_s", "float", "s", _d(_MET.after_s), ">= 0", "start of the `*_max_after_deg` metrics"),
    KeyDoc("metrics.torque_band_Nm", "float", "N*m", _d(_MET.torque_band_Nm), "> 0", "torque convergence band"),
    KeyDoc("metrics.final_fraction", "float", "", _d(_MET.final_fraction), "> 0, at most 1",
           "final part of the run, for the final means"),
    KeyDoc("checks[].name", "string", "", "required", f"printable, 1 to {MAX_TEXT_CHARS} characters, unique",
           f"one check (at most {MAX_CHECKS})"),
    KeyDoc("checks[].metric", "string", "", "required", "a metric of hil/contract/checks.py (METRICS, FAULT_METRICS)",
           "what is checked"),
    KeyDoc("checks[].compare", "string", "", "required", " or ".join(f'"{c}"' for c in COMPARISONS),
           "how the metric is compared"),
    KeyDoc("checks[].threshold", "float, or [low, high] for between", "the metric's", "required", "finite; low <= high",
           "what the metric is compared with"),
    KeyDoc("checks[].claim", "string", "", '""', f"at most {MAX_TEXT_CHARS} characters", "the claim it stands for"),
    KeyDoc("checks[].known", "string", "", "not declared", f"printable, 1 to {MAX_TEXT_CHARS} characters",
           "known not to hold, and why (an errata entry: `docs/errata.md E9`): KNOWN while it fails, "
           "XPASS (fails the run: remove it) once it holds"),
)
"""Every key of a scenario outside ``[[faults]]`` and ``[actuators]`` (those: :data:`pipebot.hil.contract.fault_schema.KEY_DOCS`),
in the order docs/config.md lists them; :func:`keys_in` gives the validator its key lists from here."""


@functools.lru_cache(maxsize=None)
def keys_in(table: str) -> tuple[str, ...]:
    """The keys :data:`KEY_DOCS` gives table ``table``, in order.

    Parameters
    ----------
    table : str
        ``""`` for the top level, ``"checks[]"`` for a check, else a dotted table (``"sensors.imu"``).

    Returns
    -------
    tuple of str
        Cached: a sweep validates thousands of scenarios.
    """
    prefix = f"{table}." if table else ""
    names = [k.key[len(prefix):].split(".")[0].removesuffix("[]") for k in KEY_DOCS if k.key.startswith(prefix)]
    return tuple(dict.fromkeys(names))
