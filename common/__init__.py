"""pipebot.common: the floor under designer and hil (errors, files and paths, TOML checks, validators).

It imports nothing of the project but ``pipebot`` itself, so both the designer and the harness stand on it.
"""
