"""Domain-aware assertions shared by the test modules (model, plant, control)."""

from __future__ import annotations

import numpy as np

from rtctl.model.layout import status_names


def assert_status(status: int, expected: int = 0, *, required: int = 0, forbidden: int = 0,
                  what: str = "status") -> None:
    """Check a kernel status: exactly ``expected`` unless ``required``/``forbidden`` are given.

    With ``required`` or ``forbidden``, the status must contain every ``required`` bit and none
    of the ``forbidden`` bits (other bits are allowed).
    """
    status = int(status)
    if required or forbidden:
        missing, extra = required & ~status, status & forbidden
        assert not missing and not extra, (
            f"{what} = {status} {status_names(status)}: missing {status_names(missing)}, "
            f"unexpected {status_names(extra)}")
    else:
        assert status == expected, (
            f"{what} = {status} {status_names(status)}, "
            f"expected {expected} {status_names(expected)}")


def assert_close(actual, desired, *, rtol: float = 0.0, atol: float = 0.0, what: str = "") -> None:
    """``|actual - desired| <= atol + rtol * max|desired|`` elementwise, with a readable message."""
    a, d = np.asarray(actual, float), np.asarray(desired, float)
    assert a.shape == d.shape, f"{what}: shape {a.shape} != {d.shape}"
    scale = np.max(np.abs(d)) if d.size else 0.0
    err = np.max(np.abs(a - d)) if d.size else 0.0
    assert err <= atol + rtol * scale, (
        f"{what}: max error {err:.3e} > {atol:.1e} + {rtol:.1e} * {scale:.3e}\n"
        f"actual  = {a!r}\ndesired = {d!r}")


def assert_symmetric(a, *, rtol: float = 1e-13, what: str = "matrix") -> None:
    a = np.asarray(a, float)
    assert_close(a, a.T, rtol=rtol, what=f"{what} symmetric")


def assert_spd(a, *, rtol: float = 1e-13, what: str = "matrix") -> None:
    """Symmetric positive definite: symmetric to ``rtol`` and every eigenvalue > 0."""
    assert_symmetric(a, rtol=rtol, what=what)
    eig = np.linalg.eigvalsh(np.asarray(a, float))
    assert eig[0] > 0.0, f"{what} not positive definite: eigenvalues {eig}"


def assert_skew(a, *, atol: float, what: str = "matrix") -> None:
    """``a + a^T = 0`` to ``atol``."""
    a = np.asarray(a, float)
    assert_close(a + a.T, np.zeros_like(a), atol=atol, what=f"{what} skew-symmetric")


def assert_counts_integer(values, counts_per_metre, *, atol: float = 1e-6,
                          what: str = "reading") -> None:
    """Readings [m] that are whole numbers of encoder counts (``values * cpm`` integral)."""
    c = np.asarray(values, float) * np.asarray(counts_per_metre, float)
    assert np.all(np.abs(c - np.round(c)) <= atol), f"{what}: not whole counts: {c}"
