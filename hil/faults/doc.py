"""The fixed part of docs/faults.md (``pipebot faults`` writes it under the measured table)."""

EXPLAINED = """\
## Reading the table

- **periods to safe**: from the fault's first step (period 1) to the first answer with zero torque while
  the firmware is not in RUN, and the STATUS reason then. With the design's watchdog of N periods a lost
  stream is answered with zero torque in period N + 1 (firmware/core/pb_supervisor.h); the checks are
  written against `fault_safe_excess_periods` = periods to safe - (N + 1), so they hold for any design.
- **periods to zero torque**: until the wheels get zero torque, whoever decides it: the firmware, or the
  motor drivers' command timeout when no answer comes (`[actuators] hold_periods`, default 2: the last
  command is kept 2 periods, then zero).
- **recover**: from the fault's end to the first answer in RUN.
- **rejected**: the firmware's own counters over the run (REJECTS: BAD_FRAME, OUT_OF_RANGE, ...;
  SEQUENCE.DUPLICATES; GUARDS.FAR_STEP, stamps too far from the last), the frames the harness's deframer
  dropped where it models a byte stream, and the answers the harness refused (*harness refused*: a STATUS
  outside its tables or with another design's hash, a TORQUE beyond the torque limit; hil/contract/answers.py).
- **corrupt accepted**: steps whose torques differ from the firmware's own compiled application (the SIL
  library) fed only the frames that arrived intact: a corrupted frame was acted on. Counted once per
  frame (the model then takes the firmware's state).
- **missed/late**: steps with no answer to their own step (the wheels held, then zero), and answers to
  another step (booked, not acted on).
- **torques**: whether the four transports gave the same torques bit for bit.
- *(model)* in a verdict: the fault is another transport's own, run here as that transport's model.

## How a fault acts

A scenario declares `[[faults]]` (hil/contract/fault_schema.py has every key and bound); they act between the plant
and the firmware in the lockstep runner (hil/faults/injector.py), the same way on every transport:

- **sensors** (hil/faults/sensor_faults.py): `silent` (the IMU or WHEELS message is not sent), `stuck`
  (the values of the step before the fault), `bias` (a step, SI units), `noise` (a burst, std in SI
  units), `beyond_range` (the tilt reads `angle_deg`, default 1.5 x the design range).
- **link** (hil/faults/link_faults.py), per direction (`to_firmware`, `from_firmware`) and message:
  `drop`, `duplicate`, `reorder` (swapped with the next frame), `delay` (fixed + random extra periods),
  `cut` (nothing either way), `can_corrupt` (a frame the CAN bus's CRC discards: a lost frame, counted
  apart), `payload_error` (payload bits flip and nothing on the link notices: only the firmware's range
  checks can catch it), `serial_ber` (bits of the framed byte stream flip: COBS + CRC-16 must catch it).
- **firmware** (hil/faults/firmware_faults.py): `kill` (sil: the instance is dropped; serial, can: the
  host program gets SIGKILL; pil: QEMU is stopped) and `restart` (killed, and after `periods` periods a
  new one: a new host program on a new pty, a new host program joining the same CAN hub, a new QEMU; the
  harness reconnects and primes it with the same handshake as at the start, and the torque jump across
  the restart is measured).
- **hostile** (hil/faults/hostile_faults.py): a stranger's well-formed frames (a valid CRC, the right
  length). `future_step`: before the step's own SYNC or WHEELS (`messages`, default SYNC), a copy of it
  stamped STEP = k + `offset` (default 1000): the firmware must reject a stamp that far and answer the next
  real step (docs/firmware.md); the copy is not intact, so a firmware acting on it counts in *corrupt
  accepted*. On the way back: `absurd_status` (STATE = `state`, REASON = `reason`, default 200 and 99,
  outside their tables), `torque_beyond` (TAU1, TAU2, TAU3 = +-`torque_Nm`, default the raw word's top,
  32767 LSB = 16 N*m, beyond the 15 N*m limit) and `foreign_hash` (another design's hash in a STATUS). The
  harness checks every answer against the design before it acts on it and refuses these (a refused TORQUE
  is a missing answer: the wheels hold, then zero); `fault_hostile_accepted` counts the ones it acted on
  (0), `fault_refused_answers` the refusals, by reason in metrics.json's `refused_answers`.

Every random decision comes from the fault's seed, per step and frame (numpy's generator seeded with
`[seed, fault index, step]`), never from the wall clock. The firmware's own compiled application, fed
what the firmware gets, says which answers will come, so a step whose clock frame (SYNC) was lost costs
no wait, and a step whose answer should come is awaited as long as a live firmware's (1 s): the torques
are the same bit for bit on sil, serial, can and pil, on a loaded machine too.

### The transport's own fault: serial_ber

On serial and pil the bits of the bytes actually written to the firmware are flipped
(`SerialLink.tx_frame_hook`), so the firmware's C deframer and CRC see them; the harness predicts what it
accepts by feeding the same bytes to its Python deframer (hil/links/framing.py, held equal to the C one by
tests/test_framing_py.py and here by `fault_model_mismatch` = 0). On sil and can there is no byte stream:
each frame is framed with the same sequence number, the same bits are flipped with the same generator, and
one persistent deframer delivers what it accepts, so all four transports see the same messages. The
firmware's answers (`from_firmware`) are corrupted the same way on every transport, and the harness's own
deframer is what must catch them. On sil and can the firmware's BAD_FRAME counter stays 0 (it has no
deframer there); the harness's model counts the CRC drops instead.

### A real lossy link

Without any `[[faults]]` the runner does not know what is lost, so it waits for every answer, and a step
whose answer does not come in time is a counted missed step (the wheels hold the last command, then zero).
In time means (hil/contract/waits.py, `AnswerClock`): within `--answer-timeout` (default 1 s) as long as
every answer came, so a slow answer on a loaded host is waited for and the torques do not depend on the
load; once a wait ran out with no answer, within TCP's retransmission timeout of the measured answer times,
srtt + 4 rttvar, clamped to [5 ms, `--answer-timeout`], so a lost answer costs a few ms on a fast link (an
answer that comes after its wait ran out was slow, not lost, and raises the wait at once). The run ends on
silence, not on a count of misses: 2 s of wall time since the firmware last answered a step (at least two
full waits), so a dead firmware is told within about 2 s and a lossy but live link runs to the end. The
wait's figures are in metrics.json (`answer_wait`). Over a proxy losing 10 % of the frames each way,
paper-3 (2,000 steps) at default settings now completes: over can in 6.3 s (219 missed steps, a wait of
6 ms at the end), over serial in 17.1 s (573 missed, 26 ms: the proxy's Python relay on a loaded 2-core
machine answers in 4 +- 5 ms). It used to end at step 72 (serial) or 5 (can), "did not answer 2 steps in
a row", and took 100 s and 58 s with `--answer-timeout 0.25` (benchmarks/bench_lossy_link.py;
tests/test_adaptive_timeout.py, tests/test_faults_run.py).
"""
