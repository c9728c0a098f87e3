"""Shared fixtures: the paper preset and its design (computed once per session)."""
from __future__ import annotations

import pytest

from designer import config
from designer.design import make_design


@pytest.fixture(scope="session")
def paper_config() -> config.Config:
    return config.load(preset="paper")


@pytest.fixture(scope="session")
def paper_design(paper_config):
    return make_design(paper_config)
