"""Every Python package of the source tree is in pyproject.toml's list, so a non-editable install (as .ci/run
and a user's `pip install .` do) has all of it: found in issue 9, when hil.faults was missing from the list."""
from __future__ import annotations

import tomllib

import ctools


def test_every_package_in_the_tree_is_installed():
    listed = set(tomllib.loads((ctools.REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    for top in ("pipebot", "designer", "hil"):
        for init in (ctools.REPO / top).rglob("__init__.py"):
            name = ".".join(init.parent.relative_to(ctools.REPO).parts)
            assert name in listed, f"{name} is a package but not in pyproject.toml's [tool.setuptools] packages"
