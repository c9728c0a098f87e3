"""Fault injection declared in a scenario (``[[faults]]``), acting between the plant and the firmware.

- :mod:`pipebot.hil.faults.sensor_faults`: silent, stuck, biased, noisy or beyond-range sensor streams;
- :mod:`pipebot.hil.faults.link_faults`: lost, late, duplicated, reordered, cut or corrupted frames;
- :mod:`pipebot.hil.faults.firmware_faults`: the firmware killed, or killed and restarted (:class:`FarEnd`);
- :mod:`pipebot.hil.faults.hostile_faults`: a stranger's well-formed frames (a future STEP to the firmware; an
  absurd STATUS, a TORQUE beyond the limit, another design's hash as the firmware's answers);
- :mod:`pipebot.hil.faults.shadow`: the firmware's own compiled app as a model, fed what the firmware got
  and, separately, only what arrived intact (corrupted frames acted on);
- :mod:`pipebot.hil.faults.injector`: the layer the lockstep runner steps through;
- :mod:`pipebot.hil.faults.fault_metrics`: the fault metrics a scenario's ``[[checks]]`` can name, computed.

The TOML entries, parsed and bounded, are the contract's (:mod:`pipebot.hil.contract.fault_schema`).

Every random decision is drawn from the fault's seed, per step and frame, never from the wall clock:
the same scenario gives the same torques on sil, serial, can and pil.
"""
