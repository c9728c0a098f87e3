"""The README's set-up commands are the ones CI runs, and its CLI section matches the parser."""
from __future__ import annotations

import re
from pathlib import Path

from pipebot.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


def shell_blocks(text: str) -> list[str]:
    return re.findall(r"```sh\n(.*?)\n```", text, re.S)


def test_readme_has_exactly_two_setup_commands_and_ci_runs_the_test_one():
    blocks = shell_blocks((ROOT / "README.md").read_text())
    assert len(blocks) == 2
    main_job, tests = blocks
    assert "pipebot " in main_job and "pytest" in tests
    assert tests in (ROOT / ".ci" / "run").read_text()


def test_readme_documents_every_subcommand():
    readme = (ROOT / "README.md").read_text()
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in sub.choices:
        assert f"`pipebot {name}" in readme, name
