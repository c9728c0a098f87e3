"""The house stays simple (issue 16): small files, one name one job, and docs whose paths are true.

- No source file outside tests/ is over :data:`MAX_LINES` lines (benchmarks included).
- No two modules of the ``pipebot`` namespace share a file name, so a name says which one it is; the CLI's
  modules in pipebot/commands/ are named after their subcommands, as the CLI's convention, and are left out.
- Every path of the repository that a doc names (docs/, README.md, benchmarks/ and examples/ Markdown)
  exists, so a move that forgets its docs fails here.
"""
from __future__ import annotations

import collections
import re
from pathlib import Path

import ctools

ROOT = ctools.REPO
MAX_LINES = 400
SOURCE_SUFFIXES = {".py", ".c", ".h", ".j2"}
NOT_SOURCE = {".git", ".venv", "build", "runs", "tests", ".hypothesis", ".pytest_cache", "__pycache__"}
PACKAGE_FOLDERS = ("pipebot", "common", "designer", "hil", "templates", "firmware")
# a path of the repository as docs write it: a top-level folder, then a file with a known suffix
DOC_PATH = re.compile(r"(?<![\w/.-])((?:designer|hil|common|firmware|templates|pipebot|tests|benchmarks|examples|docs)"
                      r"/[\w./-]*\.(?:py|c|h|j2|toml|md|ld|sh|yml|png|dbc))")


def source_files(root: Path = ROOT) -> list[Path]:
    """The project's source files outside tests/ and generated or installed folders."""
    out = []
    for p in root.rglob("*"):
        rel = p.relative_to(root)
        if p.suffix in SOURCE_SUFFIXES and p.is_file() and not (set(rel.parts) & NOT_SOURCE) \
                and not any(part.endswith(".egg-info") for part in rel.parts):
            out.append(p)
    return sorted(out)


def too_long(root: Path = ROOT) -> list[str]:
    """``path: N lines`` for every source file over :data:`MAX_LINES`."""
    found = []
    for p in source_files(root):
        n = len(p.read_text(errors="replace").splitlines())
        if n > MAX_LINES:
            found.append(f"{p.relative_to(root)}: {n} lines")
    return found


def shared_names(root: Path = ROOT) -> dict[str, list[str]]:
    """File name -> the modules that share it, outside pipebot/commands/ and besides __init__/__main__."""
    names: dict[str, list[str]] = collections.defaultdict(list)
    for top in PACKAGE_FOLDERS:
        for p in (root / top).rglob("*.py"):
            rel = p.relative_to(root)
            if p.name in ("__init__.py", "__main__.py") or rel.parts[:2] == ("pipebot", "commands"):
                continue
            names[p.name].append(rel.as_posix())
    return {n: sorted(paths) for n, paths in names.items() if len(paths) > 1}


def doc_paths(root: Path = ROOT) -> list[tuple[str, str]]:
    """(doc, path) of every repository path the docs name."""
    docs = [*root.glob("docs/*.md"), *root.glob("README.md"), *root.glob("benchmarks/*.md"), *root.glob("examples/*.md")]
    return [(d.relative_to(root).as_posix(), m[1]) for d in sorted(docs) for m in DOC_PATH.finditer(d.read_text())]


def test_no_source_file_is_over_400_lines():
    assert too_long() == []


def test_no_two_modules_share_a_name():
    assert shared_names() == {}


def test_every_path_the_docs_name_exists():
    named = doc_paths()
    assert len(named) > 50  # the docs do name paths: the pattern still finds them
    assert [f"{doc} names {path}" for doc, path in named if not (ROOT / path).exists()] == []


def test_the_checks_see_a_long_file_a_shared_name_and_a_stale_path(tmp_path):
    (tmp_path / "hil" / "a").mkdir(parents=True)
    (tmp_path / "hil" / "b").mkdir()
    (tmp_path / "hil" / "a" / "spec.py").write_text("x = 1\n" * 401)
    (tmp_path / "hil" / "b" / "spec.py").write_text("x = 1\n")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "x.md").write_text("see hil/a/spec.py and hil/c/gone.py.\n")
    assert too_long(tmp_path) == ["hil/a/spec.py: 401 lines"]
    assert shared_names(tmp_path) == {"spec.py": ["hil/a/spec.py", "hil/b/spec.py"]}
    assert [p for _, p in doc_paths(tmp_path) if not (tmp_path / p).exists()] == ["hil/c/gone.py"]


# a row of docs/architecture.md's "Where each thing is done": | what | `file` | `name` |
WHERE_ROW = re.compile(r"^\|[^|]+\|\s*`([^`]+)`\s*\|\s*`([^`]+)`\s*\|\s*$", re.M)


def where_rows(text: str) -> list[tuple[str, str]]:
    """(file, name) of every row of the "where" table of an architecture page."""
    return WHERE_ROW.findall(text)


def test_architecture_names_the_one_place_of_each_thing_and_each_place_holds_it():
    rows = where_rows((ROOT / "docs" / "architecture.md").read_text())
    wanted = {"designer/lqr.py", "hil/faults/injector.py", "hil/sweep/dask_runner.py", "hil/links/wire_codec.py",
              "firmware/core/pb_control.c"}
    assert wanted <= {f for f, _ in rows}
    missing = [f"{f}: {n}" for f, n in rows if not (ROOT / f).is_file() or n not in (ROOT / f).read_text()]
    assert missing == []


def test_the_where_table_reader_sees_a_row_and_a_wrong_name(tmp_path):
    rows = where_rows("| what | file | name |\n|---|---|---|\n| K | `designer/lqr.py` | `no_such_function` |\n")
    assert rows == [("designer/lqr.py", "no_such_function")]
    assert "no_such_function" not in (ROOT / "designer" / "lqr.py").read_text()
