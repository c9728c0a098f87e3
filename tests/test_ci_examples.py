"""The users' CI recipes under examples/ci (docs/ci.md): they parse, and they run what our tests run.

Each YAML file is read with a real YAML parser and its job scripts are
collected; the shell recipe is checked with ``sh -n``. Every recipe must:
install what the box needs (the same apt line that ``pipebot vcan`` prints),
run a paper scenario with exactly the SocketCAN arguments that
tests/test_socketcan_hil.py gives ``pipebot hil``, and run examples/ through
the pytest plug-in with the transports tests/test_pytest_plugin.py and
tests/test_vcan_box.py run it with. The box recipes go through
``pipebot vcan --``; the native GitHub job makes vcan0 itself.
"""
from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

import pytest
import yaml

import ctools
from socketcan_env import BOX_PLUGIN_TRANSPORT, HIL_SOCKETCAN_ARGS, PLUGIN_EXAMPLES_ARGS
from pipebot.hil.vcan import box, native

CI = ctools.REPO / "examples" / "ci"
BOX_PACKAGES = set(box.APT_LINE.split()) - {"apt-get", "install", "--no-install-recommends"}


def _scripts(node) -> list[str]:
    """Every ``run:`` (GitHub) and ``script``/``before_script`` line (GitLab) in a parsed YAML document."""
    out: list[str] = []
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "run" and isinstance(value, str):
                out += value.splitlines()
            elif key in ("script", "before_script") and isinstance(value, list):
                out += [str(v) for v in value]
            else:
                out += _scripts(value)
    elif isinstance(node, list):
        for value in node:
            out += _scripts(value)
    return [line.strip() for line in out if line.strip()]


def _jobs() -> dict[str, list[str]]:
    gh = yaml.safe_load((CI / "github-actions.yml").read_text())
    gl = yaml.safe_load((CI / "gitlab-ci.yml").read_text())
    sh = [line.strip() for line in (CI / "container-box.sh").read_text().splitlines()
          if line.strip() and not line.lstrip().startswith("#")]
    jobs = {f"github:{name}": _scripts(job) for name, job in gh["jobs"].items()}
    jobs.update({f"gitlab:{name}": _scripts(job) for name, job in gl.items() if isinstance(job, dict)})
    jobs["container-box.sh"] = sh
    return jobs


def _contains(words: list[str], seq: list[str]) -> bool:
    return any(words[i:i + len(seq)] == seq for i in range(len(words) - len(seq) + 1))


def _commands(lines: list[str]) -> list[list[str]]:
    """Each line's words, with the venv prefix dropped (``.venv/bin/pipebot`` -> ``pipebot``)."""
    out = []
    for line in lines:
        try:
            words = shlex.split(line)
        except ValueError:
            continue
        out.append([w.removeprefix(".venv/bin/") for w in words])
    return out


def test_the_plugin_transports_are_the_ones_our_tests_run_examples_with():
    text = (ctools.REPO / "tests" / "test_pytest_plugin.py").read_text()
    here = re.search(r'"examples/",\s*"--pipebot-transport", "([a-z,]+)"', text)
    assert here, "tests/test_pytest_plugin.py no longer runs examples/ with --pipebot-transport"
    ran = set(here.group(1).split(",")) | {BOX_PLUGIN_TRANSPORT}
    assert set(PLUGIN_EXAMPLES_ARGS[-1].split(",")) == ran


def test_the_yaml_parses_and_names_its_jobs():
    assert set(_jobs()) == {"github:native-vcan", "github:box", "gitlab:hil", "container-box.sh"}


def test_the_shell_recipe_is_valid_sh():
    proc = subprocess.run(["sh", "-n", str(CI / "container-box.sh")], capture_output=True, text=True, timeout=10)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("job", sorted(_jobs()))
def test_each_recipe_runs_the_commands_our_tests_run(job):
    cmds = _commands(_jobs()[job])
    hil = [c for c in cmds if _contains(c, ["pipebot", "hil"])]
    assert hil and all(_contains(c, HIL_SOCKETCAN_ARGS) for c in hil), hil
    plugin = [c for c in cmds if _contains(c, ["pytest", "examples/"])]
    assert plugin and all(_contains(c, PLUGIN_EXAMPLES_ARGS) for c in plugin), plugin
    in_box = job != "github:native-vcan"
    if in_box:   # every CAN command goes through the box, which the job installs
        assert all(c[:3] == ["pipebot", "vcan", "--"] for c in hil + plugin), hil + plugin
        installs = [c for c in cmds if _contains(c, ["apt-get", "install"])]
        assert installs and BOX_PACKAGES <= set(installs[0]), installs
    else:        # the runner's kernel: vcan0 made as native.py would make it
        made = [c[1:] if c[0] == "sudo" else c for c in cmds]
        for want in native.commands_to_create(("vcan0",)):
            assert want in made, want
        assert not any(c[:2] == ["pipebot", "vcan"] for c in cmds)


def test_docs_ci_links_every_recipe():
    text = (ctools.REPO / "docs" / "ci.md").read_text()
    for path in sorted(Path(CI).iterdir()):
        assert f"examples/ci/{path.name}" in text, path.name
