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
  :mod:`rtctl.layout`).

Set ``NUMBA_DISABLE_JIT=1`` to run every kernel as plain Python (slow, but visible to
coverage and debuggers).
"""

from __future__ import annotations

import numba

JIT_FLAGS = dict(cache=True, nogil=True, fastmath=False, error_model="numpy", boundscheck=False)


def kernel(fn=None, **overrides):
    """Decorate ``fn`` as a compiled kernel with the project's flags (see module docstring)."""
    flags = dict(JIT_FLAGS)
    flags.update(overrides)
    if fn is None:
        return lambda f: numba.njit(**flags)(f)
    return numba.njit(**flags)(fn)
