"""Package data: the firmware sources that pipebot build compiles (see firmware/Makefile)."""
