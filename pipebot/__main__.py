"""``python -m pipebot``: the same as the ``pipebot`` console script."""
import sys

from pipebot.cli import main

sys.exit(main())
