"""design.json as a file: its byte form, its hash, and reading it back with checks.

Light on purpose (json and hashlib only): every command that reads a design
(generate, build, hil) imports this, not the designer's numerics.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from pipebot.common.errors import UserError
from pipebot.common.paths import DEFAULT_DESIGN

SCHEMA_VERSION = 1


def canonical_json(doc: dict[str, Any]) -> str:
    """Sorted keys, two-space indent: the byte form of design.json."""
    return json.dumps(doc, sort_keys=True, indent=2) + "\n"


def design_hash(doc: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of everything but the hash itself."""
    body = {k: v for k, v in doc.items() if k != "design_hash"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def short_hash(full_hash: str) -> int:
    """The 32-bit design hash the firmware reports: the first 8 hex digits."""
    return int(full_hash[:8], 16)


def load_design(path: str | Path) -> dict[str, Any]:
    """Read and check a design.json: it must parse, have this schema version and an intact hash.

    Raises
    ------
    UserError
        One line naming the file and what to run to fix it.
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise UserError(f"{p}: no design file; run `pipebot design` first (it writes {DEFAULT_DESIGN})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{p}: not a readable design.json ({exc.__class__.__name__}); rerun `pipebot design`") from None
    if not isinstance(doc, dict) or doc.get("schema_version") != SCHEMA_VERSION:
        raise UserError(f"{p}: design schema version {doc.get('schema_version') if isinstance(doc, dict) else None!r}, "
                        f"this pipebot reads {SCHEMA_VERSION}; rerun `pipebot design`")
    if doc.get("design_hash") != design_hash(doc):
        raise UserError(f"{p}: the design hash does not match its contents (edited by hand?); rerun `pipebot design`")
    return doc
