"""Compilation conventions: every kernel has the project's flags, and a second start does not compile."""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import numba
import pytest
from numba.core.registry import CPUDispatcher

import hal
import rtctl
import sim_hal
from rtctl.model import _jit

ROOT = Path(rtctl.__file__).resolve().parents[1]


def _kernel_modules():
    for pkg in (rtctl, hal, sim_hal):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if info.name.startswith("rtctl.cli"):
                continue
            yield importlib.import_module(info.name)


def _dispatchers():
    seen = {}
    for mod in _kernel_modules():
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == mod.__name__:
                seen[f"{mod.__name__}.{name}"] = obj
    return seen


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="JIT disabled")
def test_every_kernel_uses_the_project_flags():
    kernels = _dispatchers()
    assert len(kernels) >= 20, sorted(kernels)
    for name, disp in kernels.items():
        opts = disp.targetoptions
        assert opts.get("nogil") is True, name
        assert opts.get("error_model") == "numpy", name
        assert opts.get("fastmath") is False, name
        assert type(disp._cache).__name__ == "FunctionCache", f"{name} is not cached"
        assert str(disp._cache._cache_path).startswith(numba.config.CACHE_DIR), name


def test_cache_dir_follows_the_kernel_sources(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert _jit.cache_dir() == tmp_path / _jit.source_digest()
    # the digest covers the modules that define kernels
    digest = _jit.source_digest()
    assert len(digest) == 16 and digest == _jit.source_digest()


_PROBE = r"""
import json, sys
import numpy as np
from numba.core.registry import CPUDispatcher
from rtctl.config import load_default
from rtctl.control.core import Core
import rtctl.control.allocation, rtctl.control.core, rtctl.control.laws, rtctl.control.trajectory
import rtctl.model.dynamics, rtctl.model.kinematics
core = Core.from_config(load_default())
core.warm_up()
misses = 0
for mod in (rtctl.control.core, rtctl.model.kinematics, rtctl.model.dynamics, rtctl.control.laws,
            rtctl.control.allocation, rtctl.control.trajectory):
    for obj in vars(mod).values():
        if isinstance(obj, CPUDispatcher):
            misses += sum(obj.stats.cache_misses.values())
print(json.dumps({"misses": misses}))
"""


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="JIT disabled")
def test_second_process_start_does_not_compile():
    def probe():
        out = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, capture_output=True,
                             text=True, timeout=600, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])["misses"]

    probe()                 # compiles whatever the cache lacks (nothing, in a warm tree)
    assert probe() == 0     # the second start loads every kernel from the cache
