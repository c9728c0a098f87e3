"""pipebot hardware-in-the-loop harness: the simulated robot, transports and checks."""
