"""SPEC.toml files: the built-in sweep specs (hil/sweep/specs/*.toml), and loading one.

What a spec holds and the check of a parsed one are the contract's (:mod:`pipebot.hil.contract.sweep_schema`, whose
module docstring gives the file format); this module finds the text, reads it (at most
:data:`~pipebot.hil.contract.sweep_schema.MAX_FILE_BYTES`, one line for any failure) and hands it to the schema
with the folder its relative paths start from and the built-in scenarios' names.
"""
from __future__ import annotations

from pathlib import Path

from pipebot.common.errors import shown
from pipebot.common.tomlfile import parse_validated, read_text
from pipebot.common.validate import suggest
from pipebot.hil.contract.sweep_schema import MAX_FILE_BYTES, Spec, SpecError, validate
from pipebot.hil.robot import scenario as _scenario

__all__ = ["Spec", "SpecError", "builtin_names", "load", "parse"]


def builtin_names() -> list[str]:
    """Names of the built-in specs (hil/sweep/specs/*.toml)."""
    return sorted(p.stem for p in _specs_dir().glob("*.toml"))


def _specs_dir() -> Path:
    return Path(__file__).resolve().parent / "specs"


def load(name_or_path: str | Path) -> Spec:
    """A built-in spec by name, or a spec file by path; paths inside a file are relative to its folder.

    Raises
    ------
    SpecError
        One line naming the file or the key.
    """
    text = str(name_or_path)
    if text in builtin_names():
        path = _specs_dir() / f"{text}.toml"
        return parse(path.read_text(), f"spec {text}", path.parent)
    path = Path(text)
    if path.suffix != ".toml" and len(path.parts) == 1 and not path.exists():
        raise SpecError(f"sweep spec {shown(text)} does not exist{suggest(text, builtin_names())}; choose one of: "
                        f"{', '.join(builtin_names())}, or give a .toml file")
    return parse(read_text(path, "sweep spec", SpecError, MAX_FILE_BYTES), str(path), path.resolve().parent)


def parse(text: str, source: str, folder: Path | None = None) -> Spec:
    """Parse and validate spec TOML text; ``folder`` resolves its relative paths (default: the working folder)."""
    builtins = tuple(_scenario.builtin_names())
    return parse_validated(text, source, lambda raw, src: validate(raw, src, folder, builtins), SpecError)
