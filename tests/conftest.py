"""Shared fixtures: the default configuration and its parameter arrays (built once per session)."""

from __future__ import annotations

import pytest

from rtctl.config.build import build_core_arrays
from rtctl.config.loader import load_default


@pytest.fixture(scope="session")
def default_config():
    """``config/default.yaml`` loaded and validated (a read-only ``Config``)."""
    return load_default()


@pytest.fixture(scope="session")
def default_arrays(default_config):
    """``build_core_arrays(default_config)``: read-only params / opts, trip mask, rate, dt."""
    return build_core_arrays(default_config)
