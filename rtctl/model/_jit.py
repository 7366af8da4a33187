"""The one place that decides how numba kernels are compiled.

Every compiled kernel in the project is decorated with :func:`kernel`, so the flags are
uniform and can be checked by a test:

* ``cache=True``: the compiled code is stored next to the module, so a second process start
  does not recompile.
* ``nogil=True``: a kernel never holds the GIL while it runs.
* ``error_model="numpy"``: a division by zero gives inf/nan instead of raising; kernels raise
  nothing and report problems through their integer status.
* ``fastmath=False``: IEEE semantics, so NaN checks in the kernels are reliable.
* ``boundscheck=False``: index errors are excluded by construction (fixed layouts in
  :mod:`rtctl.model.layout`).

Set ``NUMBA_DISABLE_JIT=1`` to run every kernel as plain Python (slow, but visible to
coverage and debuggers).

Inlining. ``@kernel(inline="always")`` (any numba option can be overridden this way; the
flags above stay) inlines a kernel into its compiled callers at numba's IR level. Use it for
small functions that take arrays and sit on the per-cycle path: an array passed to a separate
compiled function, and every array view held across branches, costs an atomic reference-count
increment and decrement per call (these were the largest cost of the fused step). Helpers
that take and return only scalars and tuples need no flag: LLVM inlines them anyway. Every
inlined call site is typed and compiled again, so inlining large kernels costs compile time
(inlining every helper of the fused step took its cold compile from 4 s to 60 s).

Cache location. numba's on-disk cache checks only the source file of the kernel it compiled,
not the files of the kernels it calls (a kernel in ``core.py`` inlines kernels from
``kinematics.py``; editing the latter leaves a stale ``control_step`` in the cache). So the
cache lives in a directory named by a digest of every kernel module's source, of every module
of ``rtctl/model`` (the constants kernels compile in: the layout's slots and the controller
table its gain slots derive from) and of the numba and numpy versions:
``$NUMBA_CACHE_DIR/<digest>`` when that variable is set, else
``$XDG_CACHE_HOME/rtctl/numba/<digest>`` (``~/.cache/rtctl/numba/<digest>``). Any edit to a
kernel module therefore starts a fresh cache, and an unchanged tree never recompiles.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba
import numpy as np

_ROOT = Path(__file__).resolve().parents[2]
_PACKAGES = ("rtctl", "hal", "sim_hal")


def source_digest() -> str:
    """Digest of the kernel modules' sources, of ``rtctl/model`` and the compiler versions
    (names the cache)."""
    h = hashlib.sha256()
    h.update(f"numba {numba.__version__} numpy {np.__version__}".encode())
    for pkg in _PACKAGES:
        for path in sorted((_ROOT / pkg).rglob("*.py")):
            data = path.read_bytes()
            if (b"rtctl.model._jit import" in data or b"import numba" in data
                    or b"from numba" in data or path.parent == _ROOT / "rtctl" / "model"):
                h.update(path.relative_to(_ROOT).as_posix().encode())
                h.update(data)
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """The directory numba caches this tree's kernels in (see the module docstring)."""
    base = os.environ.get("NUMBA_CACHE_DIR")
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        base = os.path.join(xdg, "rtctl", "numba")
    return Path(base) / source_digest()


# must happen before any kernel is decorated: numba reads CACHE_DIR when a cached
# dispatcher is created
numba.config.CACHE_DIR = str(cache_dir())

JIT_FLAGS = dict(cache=True, nogil=True, fastmath=False, error_model="numpy", boundscheck=False)


def kernel(fn=None, **overrides):
    """Decorate ``fn`` as a compiled kernel with the project's flags (see module docstring).

    ``@kernel`` or ``@kernel(**overrides)``, e.g. ``@kernel(inline="always")``.
    """
    flags = dict(JIT_FLAGS)
    flags.update(overrides)
    if fn is None:
        return lambda f: numba.njit(**flags)(f)
    return numba.njit(**flags)(fn)


def compiled_entry(dispatcher, args: tuple):
    """The compiled entry point of ``dispatcher`` for exactly the types of ``args``, or None
    when no compiled overload has them (or numba is disabled).

    Calling it skips the dispatcher's matching of the arguments' types (about 0.3 us a call
    on the development VM, as much as a small kernel's work). It checks nothing: call it only
    with arguments of those very types, in practice the same arrays (compare by identity).
    """
    overloads = getattr(dispatcher, "overloads", None)
    if not overloads:
        return None
    try:
        sig = tuple(dispatcher.typeof_pyval(a) for a in args)
    except (TypeError, ValueError):
        return None
    cres = overloads.get(sig)
    return None if cres is None else cres.entry_point
