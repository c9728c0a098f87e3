"""A real Linux SocketCAN ``vcan0`` wherever pipebot runs.

Where the kernel has SocketCAN (:mod:`pipebot.hil.vcan.native`) the interface is made
there. Where it has none (many CI containers, and this project's own
machines: ``socket(AF_CAN)`` fails with errno 97), a command runs inside a
user-mode Linux kernel booted on the host's own root file system with its CAN
modules loaded and ``vcan0`` up (:mod:`pipebot.hil.vcan.box`). ``pipebot vcan -- CMD``
chooses between the two (docs/ci.md).

Nothing here imports numpy: ``pipebot vcan`` starts fast.
"""
