"""pipebot designer: from the in-pipe robot's model to a fixed-point controller design."""
