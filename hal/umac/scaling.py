"""SI <-> card units for the four motors: newtons -> percent of Ixx69, counts -> metres.

The chain (per motor i, ``hal.umac.drive`` and ``hal.umac.motors``)::

    torque   T = F * lead / (2 pi eta)                                  [N m]
    volts    V = T / (T_max * pc13 / 100) * V_amp                       [V]  (V_amp = 8 V)
    percent  O = 100 * V / (Ixx69 / 32767 * 10 V)                       [% of Ixx69]
    O        *= sign; saturated at +-O_lim, O_lim = min(100, 100 V_amp / (Ixx69 / 32767 * 10 V))

so ``O = F * pct_per_newton``. The card's ``#nO{O}`` drives its DAC to
``O / 100 * Ixx69`` DAC units (32767 = 10 V); the amplifier reaches its maximum torque at
``V_amp``; beyond that it saturates, hence the second limit. Encoders::

    z = sign * counts / counts_per_metre + offset_m                     [m]

Each step is one helper of :mod:`rtctl.model.drive_train` (shared with the card emulator).
The scale vector ``scale`` (``SCALE_SIZE``,) holds the per-motor factors at the ``SC_*`` slots;
:func:`build_scale` makes it once from configuration (read-only). The per-cycle kernels write
into passed arrays and allocate nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

from rtctl.model._jit import kernel
from rtctl.model.drive_train import (
    DAC_FULL_SCALE, DAC_FULL_SCALE_VOLTS, amplifier_torque, dac_from_percent,
    motor_torque_from_force, volts_from_dac, volts_from_torque,
)
from rtctl.model.layout import ST_BAD_INPUT, ST_FORCE_SATURATED, ST_NONFINITE, ST_OK

__all__ = [
    "SC_PCT_PER_N", "SC_PCT_LIMIT", "SC_M_PER_COUNT", "SC_OFFSET", "SCALE_SIZE",
    "DAC_FULL_SCALE", "DAC_FULL_SCALE_VOLTS",
    "build_scale", "percent_from_force", "force_from_percent", "metres_from_counts",
    "counts_from_metres", "volts_from_percent", "percent_from_force_checked",
    "metres_from_counts_checked",
]

SC_PCT_PER_N = 0     # percent of Ixx69 per newton, signed (4)
SC_PCT_LIMIT = 4     # |O| limit [%] (4)
SC_M_PER_COUNT = 8   # sign / counts_per_metre [m] (4)
SC_OFFSET = 12       # offset_m [m] (4)
SCALE_SIZE = 16



def volts_from_percent(percent, ixx69):
    """DAC output [V] of ``#nO{percent}`` with output limit ``ixx69`` (arrays or scalars)."""
    return _volts_of_percent(np.asarray(percent, dtype=float), np.asarray(ixx69, dtype=float))


def _volts_one(percent, ixx69):
    return volts_from_dac(dac_from_percent(percent, ixx69))


_volts_of_percent = np.vectorize(_volts_one, otypes=[float])


def _percent_per_newton(sign, lead, eta, t_amp, v_amp, v_full):
    """``O / F`` [% per N] of one motor: the chain of :mod:`rtctl.model.drive_train` for a
    force of ``sign`` (+-1) newton, as a share of ``v_full`` (the volts at O = 100 %)."""
    torque = motor_torque_from_force(sign, lead, eta)
    return volts_from_torque(torque, t_amp, v_amp) / v_full * 100.0


def build_scale(umac: Mapping, ixx69=None) -> npt.NDArray[np.float64]:
    """The read-only scale vector from the ``hal.umac`` section.

    Parameters
    ----------
    umac : Mapping
        The resolved ``hal.umac`` section (``Config`` or dict).
    ixx69 : sequence of 4 int, optional
        Ixx69 as read from the card; default ``umac.drive.ixx69``.

    Returns
    -------
    ndarray (SCALE_SIZE,) float64, read-only

    Raises
    ------
    ValueError
        If a value is out of range (Ixx69 not in 1..32767).
    """
    drive, motors = umac["drive"], umac["motors"]
    i69 = np.asarray(drive["ixx69"] if ixx69 is None else ixx69, dtype=float)
    if i69.shape != (4,) or not np.all((i69 >= 1) & (i69 <= DAC_FULL_SCALE)):
        raise ValueError(f"ixx69 = {i69.tolist()}: must be 4 values in [1, 32767]")
    lead = np.asarray(drive["screw_lead_m"], dtype=float)
    eta = np.asarray(drive["screw_efficiency"], dtype=float)
    v_amp = float(drive["amplifier_max_torque_at_volts"])
    t_at_vamp = amplifier_torque(drive["motor_max_torque_nm"],
                                 drive["amplifier_torque_percent_at_max_volts"])
    sign = np.asarray(motors["sign"], dtype=float)
    v_full = np.array([volts_from_dac(float(d)) for d in i69])    # volts at O = 100 %
    out = np.zeros(SCALE_SIZE)
    out[SC_PCT_PER_N:SC_PCT_PER_N + 4] = [
        _percent_per_newton(float(sign[i]), float(lead[i]), float(eta[i]), float(t_at_vamp[i]),
                            v_amp, float(v_full[i])) for i in range(4)]
    out[SC_PCT_LIMIT:SC_PCT_LIMIT + 4] = np.minimum(100.0, 100.0 * v_amp / v_full)
    out[SC_M_PER_COUNT:SC_M_PER_COUNT + 4] = sign / np.asarray(motors["counts_per_metre"], float)
    out[SC_OFFSET:SC_OFFSET + 4] = np.asarray(motors["offset_m"], dtype=float)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"hal.umac drive/motors give a non-finite scale: {out.tolist()}")
    out.flags.writeable = False
    return out


@kernel
def percent_from_force(scale, forces, out_percent):
    """Open-loop output commands from slider forces.

    Parameters
    ----------
    scale : (SCALE_SIZE,) float64, from :func:`build_scale`.
    forces : (4,) float64, slider forces [N].
    out_percent : (4,) float64, modified in place: ``#nO`` values [% of Ixx69], saturated.

    Returns
    -------
    int : ST_OK; ST_FORCE_SATURATED if a value was clipped; ST_NONFINITE if a force was not
    finite (its output is then 0).
    """
    st = ST_OK
    for i in range(4):
        f = forces[i]
        if not math.isfinite(f):
            out_percent[i] = 0.0
            st |= ST_NONFINITE
            continue
        p = f * scale[SC_PCT_PER_N + i]
        lim = scale[SC_PCT_LIMIT + i]
        if p > lim:
            p = lim
            st |= ST_FORCE_SATURATED
        elif p < -lim:
            p = -lim
            st |= ST_FORCE_SATURATED
        out_percent[i] = p
    return st


@kernel
def force_from_percent(scale, percent, out_forces):
    """Slider forces [N] produced by output commands [% of Ixx69] (the inverse chain, with the
    amplifier's saturation at its maximum-torque voltage); ST_NONFINITE on a bad input."""
    st = ST_OK
    for i in range(4):
        p = percent[i]
        if not math.isfinite(p):
            out_forces[i] = 0.0
            st |= ST_NONFINITE
            continue
        lim = scale[SC_PCT_LIMIT + i]
        if p > lim:
            p = lim
        elif p < -lim:
            p = -lim
        k = scale[SC_PCT_PER_N + i]
        if k == 0.0:
            out_forces[i] = 0.0
            st |= ST_BAD_INPUT
        else:
            out_forces[i] = p / k
    return st


@kernel
def metres_from_counts(scale, counts, out_zs):
    """Slider positions [m] from encoder counts (4,); ST_NONFINITE on a bad count."""
    st = ST_OK
    for i in range(4):
        c = counts[i]
        if not math.isfinite(c):
            st |= ST_NONFINITE
        out_zs[i] = c * scale[SC_M_PER_COUNT + i] + scale[SC_OFFSET + i]
    return st


@kernel
def counts_from_metres(scale, zs, out_counts):
    """Encoder counts (unrounded) from slider positions [m] (4,); ST_NONFINITE on a bad input."""
    st = ST_OK
    for i in range(4):
        z = zs[i]
        if not math.isfinite(z):
            st |= ST_NONFINITE
        out_counts[i] = (z - scale[SC_OFFSET + i]) / scale[SC_M_PER_COUNT + i]
    return st


def _vec4(name: str, value) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != (4,):
        raise ValueError(f"{name} = {value!r}: must have shape (4,)")
    return arr


def percent_from_force_checked(scale, forces) -> tuple[np.ndarray, int]:
    """``(percent (4,), status)`` for forces [N] (4,); ValueError on a bad shape or NaN."""
    f = _vec4("forces", forces)
    if not np.all(np.isfinite(f)):
        raise ValueError(f"forces = {f.tolist()}: must be finite (N)")
    out = np.zeros(4)
    st = percent_from_force(np.asarray(scale, dtype=float), f, out)
    return out, int(st)


def metres_from_counts_checked(scale, counts) -> np.ndarray:
    """Slider positions [m] (4,) from counts (4,); ValueError on a bad shape or NaN."""
    c = _vec4("counts", counts)
    if not np.all(np.isfinite(c)):
        raise ValueError(f"counts = {c.tolist()}: must be finite")
    out = np.zeros(4)
    metres_from_counts(np.asarray(scale, dtype=float), c, out)
    return out
