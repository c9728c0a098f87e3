"""The house: arrows run one way (DESIGN.md, "Layout").

pipebot (the command line) -> hil -> designer, and pipebot -> designer.
designer never imports hil or pipebot; hil never imports pipebot. Every
import statement counts, at module level or inside a function, so a lazy
import cannot hide a wrong arrow.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# package -> the top-level packages of this project it must never import
FORBIDDEN = {
    "common": {"designer", "hil", "cli"},
    "designer": {"hil", "cli"},
    "hil": {"cli"},
}
OURS = {"common", "designer", "hil", "pipebot"}
CLI = {"cli", "commands", "pytest_plugin", "__main__"}


def _floor(module: str) -> str:
    parts = module.split(".")
    if parts[0] != "pipebot" or len(parts) == 1:
        return parts[0]
    return "cli" if parts[1] in CLI else parts[1]


def imported_packages(path: Path) -> set[tuple[int, str]]:
    """(line, top-level package) of every absolute import in a Python file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {(node.lineno, _floor(a.name)) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add((node.lineno, _floor(node.module)))
    return found


def violations(package: str) -> list[str]:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for line, top in sorted(imported_packages(path)):
            if top in FORBIDDEN[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {top}")
    return bad


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_import_runs_against_the_layers(package):
    assert violations(package) == []


def test_the_check_sees_a_wrong_arrow(tmp_path, monkeypatch):
    """A planted `from pipebot...` inside a function of hil is caught."""
    fake = tmp_path / "hil"
    fake.mkdir()
    (fake / "x.py").write_text("def f():\n    from pipebot.cli import main\n    return main\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert violations("hil") == ["hil/x.py:2 imports cli"]


def test_relative_imports_are_not_used():
    """Absolute imports only, so the check above sees every arrow."""
    rel = []
    for package in OURS:
        for path in (ROOT / package).rglob("*.py"):
            tree = ast.parse(path.read_text())
            rel += [f"{path.relative_to(ROOT)}:{n.lineno}" for n in ast.walk(tree)
                    if isinstance(n, ast.ImportFrom) and n.level > 0]
    assert rel == []
