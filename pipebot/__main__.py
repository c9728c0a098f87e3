"""``python -m pipebot``: the same as the ``pipebot`` console script (a Ctrl-C while importing: one line, 130)."""
import sys

try:
    from pipebot.cli import main

    status = main()
except KeyboardInterrupt:  # before main() could catch it (the import, the call)
    print("pipebot: interrupted", file=sys.stderr)
    status = 130
sys.exit(status)
