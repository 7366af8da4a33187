"""The searched gains of ``rtctl tune``: dimensions, the log-spaced grid, the refinement steps.

A *candidate* is a tuple of y-axis gain values, one per :class:`Dimension`; each gain vector
``[y, z, beta]`` keeps the ratio of the configured vector to its y entry (the paper's equal
gains stay equal). Values are rounded to 3 significant digits when generated, so the gains
that are evaluated are exactly the ones written to the overlay.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from rtctl.model.controllers import LAWS

__all__ = ["Dimension", "SearchSpace", "search_space", "round_sig", "SUPPORTED_TYPES"]

#: the laws with Lambda and k (docs/control.md), from the controller table
SUPPORTED_TYPES = tuple(law.name for law in LAWS if {"Lambda", "k"} <= set(law.gains))


def round_sig(x: float, digits: int = 3) -> float:
    """``x`` rounded to ``digits`` significant digits (x > 0)."""
    return float(f"{float(x):.{digits - 1}e}")


@dataclass(frozen=True)
class Dimension:
    """One searched gain: ``controller.gains.<gain>`` from ``lo`` to ``hi`` (y axis), log grid.

    ``ratio`` (3,) is the configured vector divided by its y entry; ``key`` names the tune key
    of the range (for messages); ``unit`` its unit.
    """

    gain: str
    lo: float
    hi: float
    points: int
    ratio: tuple
    key: str
    unit: str

    def grid(self) -> list[float]:
        """``points`` log-spaced values from lo to hi (one point: their geometric mean)."""
        if self.points == 1:
            return [round_sig(math.sqrt(self.lo * self.hi))]
        return [round_sig(v) for v in np.geomspace(self.lo, self.hi, self.points)]

    @property
    def log_step(self) -> float:
        """Natural-log spacing of the grid (0 for a single point or lo == hi)."""
        if self.points < 2 or self.hi == self.lo:
            return math.log(2.0) if self.points < 2 else 0.0
        return math.log(self.hi / self.lo) / (self.points - 1)

    def vector(self, value: float) -> list[float]:
        """The gain vector [y, z, beta] for the y value ``value``."""
        return [round_sig(value * r) for r in self.ratio]

    def clip(self, value: float) -> float:
        return min(max(value, self.lo), self.hi)


@dataclass(frozen=True)
class SearchSpace:
    """The dimensions and the configured point (the gains of the configuration)."""

    dims: tuple
    configured: tuple

    def grid(self) -> list[tuple]:
        """The coarse grid: every combination of the dimensions' grids."""
        return [tuple(c) for c in itertools.product(*(d.grid() for d in self.dims))]

    def neighbours(self, centre: tuple, round_no: int) -> list[tuple]:
        """The 3^n - 1 points around ``centre`` at +- log_step / 2^round_no (clipped, rounded,
        without ``centre`` itself and without duplicates)."""
        out, seen = [], {tuple(centre)}
        for signs in itertools.product((-1, 0, 1), repeat=len(self.dims)):
            if not any(signs):
                continue
            p = tuple(round_sig(d.clip(c * math.exp(s * d.log_step / 2 ** round_no)))
                      for d, c, s in zip(self.dims, centre, signs))
            if p not in seen:
                seen.add(p)
                out.append(p)
        return out

    def gains(self, point: tuple) -> dict:
        """``{gain: [y, z, beta]}`` of a candidate."""
        return {d.gain: d.vector(v) for d, v in zip(self.dims, point)}

    def label(self, point: tuple) -> str:
        return " ".join(f"{d.gain}={v:g}" for d, v in zip(self.dims, point))


def search_space(cfg) -> SearchSpace:
    """The :class:`SearchSpace` of a loaded configuration's ``tune.search`` and controller.

    Raises
    ------
    ValueError
        For a controller type without Lambda and k, a range whose low end exceeds its high
        end, or a configured gain vector whose y entry is 0 (no ratio to keep); the message
        names the key, the value and what is allowed.
    """
    c, s = cfg["controller"], cfg["tune"]["search"]
    if c["type"] not in SUPPORTED_TYPES:
        raise ValueError(f"controller.type = {c['type']!r}: rtctl tune designs the gains of "
                         f"{', '.join(SUPPORTED_TYPES)} (Lambda, k)")
    k_key = f"k_{c['law']}"
    wanted = [("Lambda", "Lambda", int(s["points"]), "1/s"),
              ("k", k_key, int(s["points"]), "1/s" if c["law"] == "reaching" else "N s/m")]
    if c["type"] == "asmc" and int(s["gamma_points"]) > 0:
        wanted.append(("gamma", "gamma", int(s["gamma_points"]), "N/m"))
    dims, configured = [], []
    for gain, key, points, unit in wanted:
        lo, hi = (float(v) for v in s[key])
        if lo > hi:
            raise ValueError(f"tune.search.{key} = [{lo:g}, {hi:g}]: the low end must be <= "
                             f"the high end (unit {unit})")
        vec = [float(v) for v in c["gains"][gain]]
        if vec[0] <= 0:
            raise ValueError(f"controller.gains.{gain}[0] = {vec[0]:g}: must be > 0 for "
                             "rtctl tune (the other axes keep their ratio to it)")
        dims.append(Dimension(gain, lo, hi, points, tuple(v / vec[0] for v in vec),
                              f"tune.search.{key}", unit))
        configured.append(vec[0])
    return SearchSpace(tuple(dims), tuple(configured))
