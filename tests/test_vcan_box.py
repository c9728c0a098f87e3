"""``pipebot vcan``: a real SocketCAN vcan0 where the kernel has none, and the SocketCAN tests run in it.

This machine's kernel has no SocketCAN (``socket(AF_CAN)`` fails with errno
97), so these boot Debian's user-mode Linux kernel for real (hil/vcan/box.py):
what the command prints, its status, its folder and environment, the
interfaces, the timeout, the refusals. Then every test marked ``socketcan``
runs inside the box against firmware built here, and none may skip; and the
users' examples/ run there through the pytest plug-in over socketcan. Those
two sessions start right after collection, beside the rest of the suite
(tests/box_session.py).

The ptrace XSAVE shim (hil/vcan/xsave_shim.c) is checked on its own: a
PTRACE_SETREGSET(NT_X86_XSTATE) shorter than this CPU's XSAVE area is what
UML does on CPUs with larger areas (AMX); the kernel refuses it with EFAULT,
and through the shim it is accepted and sets the registers it was given.

In CI (``CI`` set) a missing user-mode-linux is a failure, never a skip.
"""
from __future__ import annotations

import ast
import importlib.util
import os
import re
import shlex
import shutil
import stat
import subprocess
import sys
import tempfile
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import ctools
import box_session as box_session_mod
from box_session import SOCKETCAN_TEST_FILES
from socketcan_env import BOX_PLUGIN_TRANSPORT
from pipebot.common.errors import UserError
from pipebot.hil.vcan import box, native

SHORT_TIMEOUT_S = 120.0
BOOTED = re.compile(r"pipebot vcan: box booted to the command in ([0-9.]+) s; exit (\d+) after ([0-9.]+) s")


@pytest.fixture(scope="module")
def uml():
    try:
        return box.find_tools()
    except UserError as exc:
        ctools.require_or_skip(str(exc))


def pipebot_vcan(*args: str, timeout: float = SHORT_TIMEOUT_S, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipebot", "vcan", *args], capture_output=True, text=True,
                          timeout=timeout, check=False, **kw)


# ---- the box -------------------------------------------------------------------

def test_the_command_runs_in_the_callers_folder_and_environment_with_vcan_up(uml, tmp_path):
    env = {**os.environ, "PIPEBOT_TEST_VALUE": "a b'$c\"d"}
    script = ("printf 'to stdout\\n'; printf 'to stderr\\n' >&2; pwd; printenv PIPEBOT_TEST_VALUE; "
              "cat /proc/net/dev | grep -o 'vcan[0-9]*' | sort | tr '\\n' ' '; echo; "
              "python3 -c 'import socket; s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW); "
              "s.bind((\"vcan1\",)); print(\"AF_CAN ok\")'; exit 7")
    proc = pipebot_vcan("-v", "--channel", "vcan0", "--channel", "vcan1", "--", "sh", "-c", script,
                        cwd=tmp_path, env=env)
    assert proc.returncode == 7, proc.stderr
    assert proc.stdout == f"to stdout\n{tmp_path}\na b'$c\"d\nvcan0 vcan1 \nAF_CAN ok\n"
    said = proc.stderr.splitlines()
    assert said[0] == "to stderr" and len(said) == 2, proc.stderr  # the kernel's own lines stay out
    m = BOOTED.fullmatch(said[1])
    assert m and int(m.group(2)) == 7 and 0 < float(m.group(1)) < float(m.group(3)), said[1]
    print(f"box boot to command: {float(m.group(1)):.2f} s")


def test_a_command_past_its_timeout_is_stopped_with_124(uml):
    proc = pipebot_vcan("--timeout", "4", "--", "sleep", "600")
    assert proc.returncode == 124, proc.stderr
    assert proc.stderr.strip().splitlines() == ["pipebot vcan: the command did not finish in 4 s; the box was stopped"]


def test_a_command_that_cannot_start_is_the_shells_127(uml):
    proc = pipebot_vcan("--", "no-such-program-pipebot")
    assert proc.returncode == 127 and "no-such-program-pipebot" in proc.stderr


@pytest.mark.parametrize("args, says", [
    ((), "no command: pipebot vcan -- COMMAND"),
    (("--channel", "bad name!", "--", "true"), "--channel 'bad name!': not an interface name"),
    (("--timeout", "0", "--", "true"), "--timeout 0: must be positive"),
])
def test_bad_input_is_one_line_and_exit_2(args, says):
    proc = pipebot_vcan(*args)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(f"pipebot vcan: {says}"), proc.stderr


def test_without_user_mode_linux_it_says_what_to_install(tmp_path):
    if native.af_can_error() is None:
        pytest.skip("this kernel has SocketCAN: pipebot vcan does not need the box here")
    proc = pipebot_vcan("--", "true", env={**os.environ, "PATH": str(tmp_path)})
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "needs linux" in proc.stderr and box.APT_LINE in proc.stderr


def test_status_says_what_this_machine_offers(uml):
    proc = pipebot_vcan("--status")
    assert proc.returncode == 0, proc.stderr
    assert f"box: user-mode Linux {uml.version} with CAN modules" in proc.stdout
    assert ("native SocketCAN: no" in proc.stdout) == (native.af_can_error() is not None)


# ---- the XSAVE shim --------------------------------------------------------------

@pytest.fixture(scope="module")
def setregset(tmp_path_factory):
    """(program, the shortest length it accepts, this CPU's full XSAVE size), and the shim built."""
    if os.uname().machine != "x86_64":
        pytest.skip("the XSAVE shim is for x86-64")
    folder = tmp_path_factory.mktemp("xsave")
    program = folder / "xsave_setregset"
    subprocess.run(["gcc", "-O1", "-mavx", "-Wall", "-Wextra", "-Werror", "-o", str(program),
                    str(ctools.REPO / "tests" / "c" / "xsave_setregset.c")], check=True, timeout=60)
    shim = box.build_shim(box.BoxTools(Path("linux"), "", Path("."), Path(box.__file__).with_name("xsave_shim.c")),
                          folder)
    assert shim is not None and shim.exists()
    probe = subprocess.run([str(program), "1"], capture_output=True, text=True, timeout=10)
    low, full = map(int, re.search(r"\[(\d+), (\d+)\]", probe.stderr).groups())
    return program, shim, low, full


def test_a_short_xstate_setregset_fails_without_the_shim_and_sets_the_registers_with_it(setregset):
    program, shim, low, full = setregset
    if low >= full:
        pytest.skip(f"this CPU's XSAVE area ({full} bytes) has nothing beyond AVX to leave out")
    bare = subprocess.run([str(program), str(low)], capture_output=True, text=True, timeout=10)
    assert bare.returncode == 1 and "set=-1 errno=14" in bare.stdout, bare.stdout  # EFAULT: UML's panic
    env = {**os.environ, "LD_PRELOAD": str(shim), "PIPEBOT_XSAVE_SHIM_TRACE": "1"}
    shimmed = subprocess.run([str(program), str(low)], capture_output=True, text=True, timeout=10, env=env)
    assert shimmed.returncode == 0 and "set=0 errno=0 child=0" in shimmed.stdout, shimmed.stdout + shimmed.stderr
    assert f"padded PTRACE_SETREGSET(NT_X86_XSTATE) from {low} to {full} bytes: accepted" in shimmed.stderr


def test_a_full_size_setregset_goes_through_the_shim_unchanged(setregset):
    program, shim, _, full = setregset
    env = {**os.environ, "LD_PRELOAD": str(shim), "PIPEBOT_XSAVE_SHIM_TRACE": "1"}
    proc = subprocess.run([str(program), str(full)], capture_output=True, text=True, timeout=10, env=env)
    assert proc.returncode == 0 and "padded" not in proc.stderr, proc.stdout + proc.stderr


# ---- the SocketCAN tests, inside ---------------------------------------------------

def test_the_box_users_xdists_controller_looks_for_are_the_tests_that_take_the_fixture():
    """conftest.py starts the box in xdist's controller when a collected id is one of box_session.USERS."""
    here = Path(__file__)
    takers = {f"tests/{here.name}::{f.name}" for f in ast.parse(here.read_text()).body
              if isinstance(f, ast.FunctionDef) and f.name.startswith("test_")
              and box_session_mod.USES_IT in [a.arg for a in f.args.args]}
    assert takers == box_session_mod.USERS


def test_socketcan_files_are_the_ones_with_the_marker():
    uses = re.compile(r"^(@pytest\.mark\.socketcan|pytestmark = pytest\.mark\.socketcan)", re.M)
    marked = sorted(f"tests/{p.name}" for p in (ctools.REPO / "tests").glob("test_*.py") if uses.search(p.read_text()))
    assert marked == sorted(SOCKETCAN_TEST_FILES)


def _socketcan_test_ids() -> set[str]:
    """The tests marked socketcan, as the box's pytest will name them (collected here, not typed in)."""
    proc = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-o", "addopts=", "--collect-only",
                           "-q", "-m", "socketcan", *SOCKETCAN_TEST_FILES], capture_output=True, text=True,
                          timeout=300, cwd=ctools.REPO, env={**os.environ, "PIPEBOT_VCAN_BOX": "1"})
    ids = {line.strip() for line in proc.stdout.splitlines() if "::" in line}
    assert ids, proc.stdout + proc.stderr
    return ids


@pytest.fixture(scope="module")
def box_session(uml, request, paper_design):
    """The box's two pytest sessions (tests/box_session.py): started by conftest.py (under xdist by the
    controller, for every worker), or here when this file runs alone."""
    started = box_session_mod.for_this_process(request.config)
    if started is None:
        started = box_session_mod.BoxSession(paper_design)
        request.config.stash[box_session_mod.KEY] = started
    said = started.wait()
    print(said.strip().splitlines()[-1] if said.strip() else "pipebot vcan said nothing")
    return started, said


def _suite(junit: Path) -> ET.Element:
    root = ET.parse(junit).getroot()
    return root if root.tag == "testsuite" else root.find("testsuite")


def test_every_socketcan_test_passes_inside_the_box_none_skipped(box_session):
    started, said = box_session
    got = started.inside("socketcan")
    assert got.returncode == 0, got.output[-4000:] + said[-1000:]
    suite = _suite(got.junit)
    ran = {f"{c.get('classname').replace('.', '/')}.py::{c.get('name')}" for c in suite.iter("testcase")}
    assert ran == _socketcan_test_ids()
    assert (suite.get("failures"), suite.get("errors"), suite.get("skipped")) == ("0", "0", "0")
    m = BOOTED.search(said)
    assert m and 0 < float(m.group(1)) < 30, said[-1000:]


def test_the_users_examples_pass_over_socketcan_inside_the_box(box_session):
    """examples/ through the plug-in over vcan0, as docs/ci.md's recipes run it."""
    started, said = box_session
    got = started.inside("examples")
    assert got.returncode == 0, got.output[-4000:] + said[-1000:]
    suite = _suite(got.junit)
    cases = list(suite.iter("testcase"))
    ran = [c for c in cases if c.find("skipped") is None]
    assert ran and suite.get("failures") == "0" and suite.get("errors") == "0"
    # really over SocketCAN: the plug-in's property on every case that ran a transport, none skipped for want of vcan0
    transports = [p.get("value") for c in ran for p in c.iter("property") if p.get("name") == "pipebot_transport"]
    assert transports and set(transports) == {BOX_PLUGIN_TRANSPORT}, transports
    for case in cases:
        skipped = case.find("skipped")
        assert skipped is None or "vcan0" not in (skipped.get("message") or ""), skipped.get("message")


def _open_to_all(path: Path, need: int) -> bool:
    """Whether every user may reach ``path`` (each folder above it searchable by others) and has ``need`` on it."""
    path = path.resolve()
    return path.stat().st_mode & need == need and all(p.stat().st_mode & stat.S_IXOTH for p in path.parents)


def _interpreter_for_all() -> Path | None:
    """A Python of at least 3.11 that every user can run with its standard library: this one's base, else the
    system's (this one may live under a home folder no other user may enter, as pyenv's does)."""
    here = Path(sys.base_prefix) / "bin" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    for python in (here, Path("/usr/bin/python3")):
        if not python.is_file() or not _open_to_all(python, stat.S_IXOTH):
            continue
        said = subprocess.run([str(python), "-I", "-c", "import sys, sysconfig; "
                               "print(sys.version_info >= (3, 11), sysconfig.get_path('stdlib'))"],
                              capture_output=True, text=True, timeout=60, check=False).stdout.split()
        if said[:1] == ["True"] and _open_to_all(Path(said[1]), stat.S_IROTH | stat.S_IXOTH):
            return python
    return None


@pytest.fixture
def readable_pipebot():
    """(an interpreter, a folder holding pipebot's packages) that every user can read, wherever the checkout is.

    The checkout and its virtual environment may sit where no other user can enter (a ``mktemp -d``
    folder is 0700, as is many a home folder), so user ``nobody`` could import nothing from there. This
    copies the packages as this interpreter imports them (an install or the checkout's folders: the
    same files) into a fresh folder under /tmp that it opens to all, beside an interpreter every user can
    run (``pipebot vcan`` imports nothing outside the standard library: tests/test_import_budget.py).
    """
    python = _interpreter_for_all()
    if python is None:
        ctools.require_or_skip("no Python 3.11 that every user can run (this one's base or /usr/bin/python3)")
    assert _open_to_all(Path("/tmp"), stat.S_IXOTH), "/tmp is not open to other users"
    dest = Path(tempfile.mkdtemp(prefix="pipebot-for-nobody-", dir="/tmp"))
    try:
        setup = tomllib.loads((ctools.REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
        for name in sorted(p for p in setup["packages"] if p.count(".") <= 1):  # pipebot and its top folders
            spec = importlib.util.find_spec(name)
            assert spec is not None and spec.submodule_search_locations, name
            shutil.copytree(spec.submodule_search_locations[0], dest.joinpath(*name.split(".")), dirs_exist_ok=True,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        for path in (dest, *dest.rglob("*")):
            path.chmod(0o755 if path.is_dir() else 0o644)
        yield python, dest
    finally:
        shutil.rmtree(dest, ignore_errors=True)


def test_where_the_kernel_has_socketcan_it_makes_the_interface_or_says_what_to_run_as_root(uml, tmp_path,
                                                                                          readable_pipebot):
    """Inside the box the kernel has SocketCAN: there ``pipebot vcan`` takes its native path, as on a user's machine.

    As root it makes the interface; as user ``nobody`` (pipebot from a folder every user can read:
    ``readable_pipebot``) it says what to run as root, and exits 2.
    """
    base, readable = readable_pipebot
    me = [sys.executable, "-m", "pipebot", "vcan"]
    nobody = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", str(base), "-m", "pipebot", "vcan"]
    script = (f"{shlex.join(me)} --channel vcan7 -- ip -br link show vcan7; echo \"root: $?\"; "
              f"cd {shlex.quote(str(readable))} && PYTHONPATH={shlex.quote(str(readable))} "
              f"{shlex.join(nobody)} --channel vcan8 -- true; "
              "echo \"nobody: $?\"; ip link show vcan8 >/dev/null 2>&1 || echo 'vcan8 absent'")
    proc = pipebot_vcan("--", "sh", "-c", script, cwd=ctools.REPO,
                        env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "HOME": str(tmp_path)})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split()[:2] == ["vcan7", "UNKNOWN"] and "UP" in lines[0], proc.stdout
    assert lines[1:] == ["root: 0", "nobody: 2", "vcan8 absent"], proc.stdout + proc.stderr
    want = native.as_shell(native.commands_to_create(("vcan8",)))
    assert f"pipebot vcan: vcan8 missing and cannot be made: not root: run {want}" in proc.stderr, proc.stderr
