"""The house: arrows run one way (DESIGN.md, "Layout"; docs/architecture.md draws it).

Python, between the project's floors (every import statement counts, at module level or inside a
function, so a lazy import cannot hide a wrong arrow):

    pipebot (the package root, imports nothing)
    <- pipebot.common <- pipebot.designer <- pipebot.hil <- the CLI (pipebot.cli, pipebot.commands,
    pipebot.pytest_plugin)

Inside pipebot.hil, each sub-package sits on a floor (:data:`HIL_FLOORS`) and imports only its own
sub-package and lower floors: never a peer, never up. No two modules import each other, however long
the way round (:func:`circles`).

C, between the firmware's folders (:data:`C_RULES`): the controller core includes neither the ports nor
the codecs; nothing under firmware/ includes the harness's C.
"""
from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# the folders of the repository that hold Python importable as pipebot.*, and their import prefix
PACKAGES = {"pipebot": "pipebot", "common": "pipebot.common", "designer": "pipebot.designer",
            "hil": "pipebot.hil", "templates": "pipebot.templates", "firmware": "pipebot.firmware"}
CLI = {"cli", "commands", "pytest_plugin", "__main__"}
# the project's floors, bottom first; "root" is pipebot/__init__.py alone
PROJECT_FLOORS = ["root", "common", "designer", "hil", "cli"]
# inside hil, bottom first; peers on one floor do not import each other
HIL_FLOORS = [
    {"contract"},
    {"robot", "links", "results", "vcan"},
    {"faults", "batch"},
    {"runners"},
    {"sweep"},
]


def module_name(path: Path, root: Path) -> str:
    """The import name of a Python file of the repository (``hil/links/pil.py`` -> ``pipebot.hil.links.pil``)."""
    rel = path.relative_to(root)
    parts = [*PACKAGES[rel.parts[0]].split("."), *rel.parts[1:]]
    parts[-1] = parts[-1].removesuffix(".py")
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_floor(module: str) -> str:
    """Which of :data:`PROJECT_FLOORS` a ``pipebot.*`` module stands on."""
    parts = module.split(".")
    if len(parts) == 1:
        return "root"
    if parts[1] in CLI:
        return "cli"
    return {"templates": "common", "firmware": "common"}.get(parts[1], parts[1])


def hil_floor(module: str) -> tuple[int, str] | None:
    """(floor, sub-package) of a ``pipebot.hil.*`` module; None for pipebot.hil itself."""
    parts = module.split(".")
    if parts[:2] != ["pipebot", "hil"] or len(parts) < 3:
        return None
    for i, floor in enumerate(HIL_FLOORS):
        if parts[2] in floor:
            return i, parts[2]
    return len(HIL_FLOORS), parts[2]  # a sub-package on no floor: above all, and flagged below


def imports_of(path: Path, root: Path) -> list[tuple[int, str]]:
    """(line, module) of every import of a ``pipebot.*`` module in a file, function level included.

    ``from pipebot.x import y`` counts as an import of ``pipebot.x.y`` when that is a module of the tree,
    else of ``pipebot.x``.
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "pipebot"]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
                and node.module.split(".")[0] == "pipebot":
            names = [f"{node.module}.{a.name}" for a in node.names]
            subs = [n for n in names if _is_module(n, root)]
            found += [(node.lineno, n) for n in subs] or [(node.lineno, node.module)]
    return found


def _is_module(name: str, root: Path) -> bool:
    parts = name.split(".")
    if len(parts) < 2:
        return False
    inv = {v: k for k, v in PACKAGES.items()}
    for n in range(len(parts), 0, -1):
        prefix = ".".join(parts[:n])
        if prefix in inv:
            base = root / inv[prefix] / Path(*parts[n:]) if parts[n:] else root / inv[prefix]
            return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()
    return False


def python_files(root: Path) -> list[Path]:
    """The modules of the project's packages (a script in a plain folder, such as firmware/fuzz, is none)."""
    def in_package(p: Path) -> bool:
        return all((d / "__init__.py").is_file() for d in p.parents if d.is_relative_to(root) and d != root)
    return sorted(p for top in PACKAGES for p in (root / top).rglob("*.py") if in_package(p))


def violations(root: Path = ROOT) -> list[str]:
    """Every import that runs against the floors, as ``file:line: a -> b (why)``."""
    bad = []
    for path in python_files(root):
        here = module_name(path, root)
        for line, there in imports_of(path, root):
            where = f"{path.relative_to(root)}:{line}: {here} -> {there}"
            a, b = project_floor(here), project_floor(there)
            if PROJECT_FLOORS.index(b) > PROJECT_FLOORS.index(a):
                bad.append(f"{where} (the {a} floor imports the {b} floor above it)")
                continue
            fa, fb = hil_floor(here), hil_floor(there)
            if fa is None or fb is None or fa[1] == fb[1]:
                continue
            if fa[0] == len(HIL_FLOORS) or fb[0] == len(HIL_FLOORS):
                bad.append(f"{where} (hil.{fa[1] if fa[0] == len(HIL_FLOORS) else fb[1]} is on no floor of "
                           "HIL_FLOORS: give it one)")
            elif fb[0] >= fa[0]:
                bad.append(f"{where} (hil.{fa[1]} on floor {fa[0]} imports hil.{fb[1]} on floor {fb[0]})")
    return bad


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the project modules it imports (a package's import counts as its ``__init__``)."""
    graph: dict[str, set[str]] = {}
    for path in python_files(root):
        graph.setdefault(module_name(path, root), set()).update(m for _, m in imports_of(path, root))
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected sets of more than one module (Tarjan), each sorted: every circle of imports.

    A package's ``__init__`` importing its own modules is no circle unless one of them imports it back.
    """
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    counter = [0]
    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_runs_against_the_floors():
    assert violations() == []


def test_no_two_modules_import_each_other():
    assert circles(import_graph()) == []


def test_every_hil_package_has_a_floor():
    subs = {p.name for p in (ROOT / "hil").iterdir() if (p / "__init__.py").is_file()}
    assert subs - set().union(*HIL_FLOORS) == set()


def _plant(root: Path, rel: str, text: str) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    if not (path.parent / "__init__.py").exists():
        (path.parent / "__init__.py").write_text("")
    path.write_text(text)


@pytest.fixture
def tree(tmp_path):
    for top in PACKAGES:
        _plant(tmp_path, f"{top}/__init__.py", "")
    for sub in set().union(*HIL_FLOORS):
        _plant(tmp_path, f"hil/{sub}/__init__.py", "")
    return tmp_path


def test_the_check_sees_a_lazy_import_of_the_cli(tree):
    _plant(tree, "hil/runners/x.py", "def f():\n    from pipebot.cli import main\n    return main\n")
    _plant(tree, "pipebot/cli.py", "def main():\n    pass\n")
    assert violations(tree) == ["hil/runners/x.py:2: pipebot.hil.runners.x -> pipebot.cli "
                                "(the hil floor imports the cli floor above it)"]


def test_the_check_sees_an_arrow_up_and_across_inside_hil(tree):
    _plant(tree, "hil/contract/outcome.py", "X = 1\n")
    _plant(tree, "hil/runners/lockstep.py", "from pipebot.hil.contract.outcome import X\n")
    _plant(tree, "hil/faults/injector.py", "def f():\n    from pipebot.hil.runners.lockstep import X\n")
    _plant(tree, "hil/batch/engine.py", "from pipebot.hil.faults import injector\n")
    assert violations(tree) == [
        "hil/batch/engine.py:1: pipebot.hil.batch.engine -> pipebot.hil.faults.injector "
        "(hil.batch on floor 2 imports hil.faults on floor 2)",
        "hil/faults/injector.py:2: pipebot.hil.faults.injector -> pipebot.hil.runners.lockstep "
        "(hil.faults on floor 2 imports hil.runners on floor 3)"]


def test_the_check_sees_designer_importing_hil_and_common_importing_designer(tree):
    _plant(tree, "hil/robot/plant.py", "X = 1\n")
    _plant(tree, "designer/lqr.py", "import pipebot.hil.robot.plant\n")
    _plant(tree, "common/errors.py", "from pipebot.designer import lqr\n")
    assert [v.split(" (")[1] for v in violations(tree)] == [
        "the common floor imports the designer floor above it)", "the designer floor imports the hil floor above it)"]


def test_the_circle_finder_sees_a_circle_of_three(tree):
    _plant(tree, "designer/a.py", "from pipebot.designer import b\n")
    _plant(tree, "designer/b.py", "def f():\n    import pipebot.designer.c\n")
    _plant(tree, "designer/c.py", "from pipebot.designer.a import x\n")
    _plant(tree, "designer/d.py", "from pipebot.designer import a\n")
    assert circles(import_graph(tree)) == [["pipebot.designer.a", "pipebot.designer.b", "pipebot.designer.c"]]


def test_relative_imports_are_not_used():
    """Absolute imports only, so the checks above see every arrow."""
    rel = []
    for path in python_files(ROOT):
        tree = ast.parse(path.read_text())
        rel += [f"{path.relative_to(ROOT)}:{n.lineno}" for n in ast.walk(tree)
                if isinstance(n, ast.ImportFrom) and n.level > 0]
    assert rel == []


# ---- C ----------------------------------------------------------------------------------------------

# folder -> the folders (relative to the repository) whose headers it may include; a header found in none
# of the repository's folders is the compiler's or a generated one, named in GENERATED
C_RULES = {
    "firmware/core": {"firmware/core"},
    "firmware/codec": {"firmware/codec"},
    "firmware/app": {"firmware/app", "firmware/core", "firmware/codec"},
    "firmware/ports": {"firmware/app", "firmware/core", "firmware/codec", "firmware/ports"},
    "firmware/fuzz": {"firmware/app", "firmware/core", "firmware/codec", "firmware/ports", "firmware/fuzz"},
    "hil": {"firmware/app", "firmware/core", "firmware/codec", "firmware/ports", "hil"},
}
# generated headers (pipebot generate, the harness's plant) and which folders may include each
GENERATED = {
    "pb_design.h": {"firmware/core", "firmware/app", "firmware/ports", "firmware/fuzz", "hil"},
    "pb_messages.h": {"firmware/app", "firmware/ports", "firmware/fuzz", "hil"},
    "pb_plant_model.h": {"hil"},
}
INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.M)


def c_folder(rel: Path) -> str | None:
    """The key of :data:`C_RULES` a C file falls under (the longest that contains it)."""
    keys = [k for k in C_RULES if rel.as_posix().startswith(k + "/")]
    return max(keys, key=len) if keys else None


def c_violations(root: Path = ROOT) -> list[str]:
    """Every quoted #include that reaches into a folder its own folder may not include."""
    headers: dict[str, set[str]] = {}
    for top in ("firmware", "hil"):
        for h in (root / top).rglob("*.h"):
            where = c_folder(h.relative_to(root))
            if where is not None:
                headers.setdefault(h.name, set()).add(where)
    bad = []
    for top in ("firmware", "hil"):
        for src in sorted([*(root / top).rglob("*.c"), *(root / top).rglob("*.h")]):
            rel = src.relative_to(root)
            here = c_folder(rel)
            if here is None:
                continue
            for m in INCLUDE.finditer(src.read_text()):
                name = Path(m[1]).name
                line = src.read_text()[:m.start()].count("\n") + 1
                if name in GENERATED:
                    if here not in GENERATED[name]:
                        bad.append(f"{rel}:{line}: includes the generated {name}")
                    continue
                homes = headers.get(name)
                if homes is None:
                    bad.append(f"{rel}:{line}: includes {name}, found nowhere in the tree")
                elif not homes & C_RULES[here]:
                    bad.append(f"{rel}:{line}: includes {name} of {', '.join(sorted(homes))}")
    return bad


def test_no_include_runs_against_the_firmware_folders():
    assert c_violations() == []


def test_every_c_file_of_the_tree_is_under_a_rule():
    loose = [p.relative_to(ROOT).as_posix() for top in ("firmware", "hil")
             for p in (ROOT / top).rglob("*.[ch]") if c_folder(p.relative_to(ROOT)) is None]
    assert loose == []


def test_the_c_check_sees_the_core_including_a_codec_and_a_port(tmp_path):
    for rel, text in {"firmware/core/pb_control.c": '#include "pb_cobs.h"\n#include <stdint.h>\n'
                                                     '#include "pb_link.h"\n#include "pb_messages.h"\n',
                      "firmware/codec/pb_cobs.h": "", "firmware/ports/posix/pb_link.h": "",
                      "hil/batch/pb_sil_batch.c": '#include "pb_app.h"\n#include "pb_plant_model.h"\n',
                      "firmware/app/pb_app.h": ""}.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    assert c_violations(tmp_path) == [
        "firmware/core/pb_control.c:1: includes pb_cobs.h of firmware/codec",
        "firmware/core/pb_control.c:3: includes pb_link.h of firmware/ports",
        "firmware/core/pb_control.c:4: includes the generated pb_messages.h"]
