"""Processor-in-the-loop: the Cortex-M firmware image in QEMU, on a serial port.

The harness talks to the microcontroller build exactly as to the host program,
over the serial framing::

    with QemuFirmware(art.elf, "cortex-m3") as qemu:   # hil.links.pil.qemu
        link = SerialLink(qemu.port, ids, folder / "serial_frames.log")
        ...
        qemu.cycles          # [(STEP, SysTick ticks), ...]
        qemu.instructions()  # [(STEP, instructions), ...]

One idea per module (import each from its module; this package re-exports nothing):

- :mod:`~pipebot.hil.links.pil.frames` -- the port's own frames (PIL_HELLO, PIL_CYCLES,
  PIL_FAULT, PIL_UNEXPECTED), the cycle counts paired with their steps, ticks
  to instructions;
- :mod:`~pipebot.hil.links.pil.cycle_port` -- the pyserial port with a tap that picks
  those frames out of what it receives;
- :mod:`~pipebot.hil.links.pil.cpu_claim` -- QEMU on a CPU of its own (a lock file per CPU);
- :mod:`~pipebot.hil.links.pil.qemu` -- the QEMU process: start on a free TCP port,
  handshake, stop with bounded waits.
"""
