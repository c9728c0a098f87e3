"""``pipebot generate``: render the C headers, the C message codec and the DBC from design.json."""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from designer.codegen import render
from designer.design import SCHEMA_VERSION, design_hash
from designer.errors import UserError
from designer.fileio import write_atomic


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generate", help="render C headers, the C codec and the DBC from design.json")
    p.add_argument("--design", metavar="FILE", default="build/design.json", help="default: build/design.json")
    p.add_argument("-o", "--output", metavar="DIR", default="build/generated", help="default: build/generated/")
    p.set_defaults(run=run)


def load_design(path: str | Path) -> dict[str, Any]:
    """Read and check a design.json: it must parse, have this schema version and an intact hash."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise UserError(f"{p}: no design file; run `pipebot design` first (it writes build/design.json)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{p}: not a readable design.json ({exc.__class__.__name__}); rerun `pipebot design`") from None
    if not isinstance(doc, dict) or doc.get("schema_version") != SCHEMA_VERSION:
        raise UserError(f"{p}: design schema version {doc.get('schema_version') if isinstance(doc, dict) else None!r}, "
                        f"this pipebot reads {SCHEMA_VERSION}; rerun `pipebot design`")
    if doc.get("design_hash") != design_hash(doc):
        raise UserError(f"{p}: the design hash does not match its contents (edited by hand?); rerun `pipebot design`")
    return doc


def generate(doc: dict[str, Any], out_dir: str | Path) -> dict[Path, int]:
    """Write every generated file into ``out_dir``; returns each path and its size in bytes."""
    out = Path(out_dir)
    written = {}
    for name, text in render(doc).items():
        path = out / name
        try:
            write_atomic(path, text)
        except OSError as exc:
            raise UserError(f"{path}: cannot write ({exc.strerror or exc.__class__.__name__})") from None
        written[path] = len(text.encode())
    return written


def run(args: argparse.Namespace) -> int:
    doc = load_design(args.design)
    written = generate(doc, args.output)
    print(f"design {doc['design_hash'][:16]} -> {args.output}/")
    for path, size in written.items():
        print(f"    {path.name:16s} {size:7d} bytes")
    return 0
