"""The harness's contract: the run's vocabulary, the port protocol and the schemas; it imports nothing of hil above it."""
