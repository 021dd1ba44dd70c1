"""Fixtures of the regression tests: the tiny BOP dataset of :mod:`tinydata`, made once per session."""

from __future__ import annotations

import pytest
from tinydata import make_tiny_dataset


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> dict:
    return make_tiny_dataset(tmp_path_factory.mktemp("tiny") / "tiny")
