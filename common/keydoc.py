"""One documented input key: what docs/config.md prints for it (``pipebot config-doc``).

The config schema (designer/config.py), the scenario schema (hil/contract/scenario_keys.py) and the faults'
(hil/contract/fault_schema.py) each declare their keys with these fields beside the code that checks them, from
the same constants, so that the reference cannot drift from what is accepted.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class KeyDoc:
    """A key as a reader looks it up.

    Attributes
    ----------
    key : str
        Dotted path as the TOML spells it (``initial.phi_deg``, ``checks[].metric``).
    kind : str
        Its TOML type: ``float``, ``int``, ``string``, ``list of 4 float``, ...
    unit : str
        SI unit (``rad/s``, ``N*m``), ``control period``, or ``""`` for a pure number.
    default : str
        What applies when the key is left out, or ``required``.
    range : str
        What is accepted.
    doc : str
        What it means.
    """

    key: str
    kind: str
    unit: str
    default: str
    range: str
    doc: str
