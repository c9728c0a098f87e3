"""The ``pipebot`` command line: one module per subcommand, above the designer and the harness.

Arrows run one way (DESIGN.md): pipebot -> hil -> designer, pipebot -> designer.
Nothing below this package imports it.
"""
from designer import __version__

__all__ = ["__version__"]
