"""``python -m pipebot.hil.links.can_hub [--host H] [--port N]``: serve a virtual CAN bus."""
import sys

from pipebot.hil.links.can_hub.serve import main

if __name__ == "__main__":
    sys.exit(main())
