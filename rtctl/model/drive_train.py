"""The drive train of each slider: servo motor, ball screw and amplifier (docs/model.md section 8).

Each slider ``i`` is driven by a motor of rotor inertia ``J_i`` through a ball screw of lead
``l_i`` and efficiency ``eta_i``; the amplifier's torque loop follows its command with a
first-order lag of bandwidth ``f_a,i``. At the slider (forces in N, the motor's torque ``tau_m``
expressed as the force ``F_m = tau_m 2 pi / l``)::

    rotor       T_rotor = 1/2 m_r,i zs_i_dot^2,   m_r,i = J_i (2 pi / l_i)^2   (MODEL_MRi)
    amplifier   dF_amp,i/dt = 2 pi f_a,i (clip(F_cmd,i) - F_amp,i)      (f_a = inf: F_amp = F_cmd)
    screw       F_slider,i = eta_i F_amp,i + F_off,i - F_fric,i(zs_i_dot)
    friction    F_fric,i(v) = F_v,i v + F_c,i tanh(v / v_eps)           (sign(v) if v_eps <= 0)

The rotor enters the model's M and C (:mod:`rtctl.model.dynamics`); the rest is here, shared by the
plant (:mod:`sim_hal.plant`) and by the controller's feedforward (:func:`drive_command_t`),
which inverts the screw and friction of its own model at the reference slider velocity::

    F_cmd,i = (F_i + F_fric,i(zs_d,i_dot) - F_off,i) / eta_i,    zs_d_dot = J(q) qd_dot

(``F`` = the allocated force, ``qd_dot`` the reference velocity). The amplifier lag is not
inverted: the gain check (:mod:`rtctl.analysis.gaincheck`) includes it.

The electrical chain of a motor (the card's DAC, the amplifier, the screw), one scalar helper
per step, used by the UMAC backend's scale (:mod:`hal.umac.scaling`) and by the card emulator
(:mod:`sim_hal.emulator_servo`, :mod:`sim_hal.emulator_card`)::

    torque   T = F lead / (2 pi eta)          F = T 2 pi eta / lead                  [N m, N]
    volts    V = T / T_amp V_amp               T = clip(V / V_amp, -1, 1) T_amp      [V]
    DAC      V = dac / 32767 * 10 V            dac = V / 10 V * 32767
    percent  dac = O / 100 * Ixx69             O = 100 dac / Ixx69                   [% of Ixx69]

(``T_amp`` the torque at the amplifier's full-torque voltage ``V_amp``, :func:`amplifier_torque`.)
Each helper's order of operations is recorded behaviour; sign factors (+-1) are applied by the
callers, to the force or torque, as before.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.layout import DRV_COUL, DRV_ETA, DRV_FOFF, DRV_VEPS, DRV_VISC

__all__ = ["friction_force", "drive_command_t", "slider_bounds_t", "lag_factor",
           "reflected_inertia", "drive_command_checked", "slider_bounds_checked", "DAC_FULL_SCALE",
           "DAC_FULL_SCALE_VOLTS", "motor_torque_from_force", "force_from_motor_torque",
           "volts_from_torque", "torque_from_volts", "volts_from_dac", "dac_from_volts",
           "dac_from_percent", "percent_from_dac", "amplifier_torque"]

DAC_FULL_SCALE = 32767.0        # DAC units at +10 V
DAC_FULL_SCALE_VOLTS = 10.0


@kernel(inline="always")
def friction_force(visc, coul, veps, v):
    """``F_v v + F_c tanh(v / v_eps)`` [N] at slider speed ``v`` [m/s] (``sign(v)`` when
    ``v_eps <= 0``)."""
    if veps > 0.0:
        u = v / veps
        # no Coulomb friction: 0 * tanh(u) is the zero of 0 * u's sign, bit for bit (tanh keeps
        # the sign and is finite), so the tanh is skipped
        sgn = math.tanh(u) if coul != 0.0 else min(max(u, -1.0), 1.0)
    else:
        sgn = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
    return visc * v + coul * sgn


@kernel(inline="always")
def lag_factor(bw_hz, s):
    """``exp(-2 pi f_a s)``: what is left after ``s`` [s] of a step's initial error in the
    first-order lag of bandwidth ``bw_hz`` [Hz] (0 for an infinite bandwidth)."""
    if math.isinf(bw_hz):
        return 0.0
    return math.exp(-2.0 * math.pi * bw_hz * s)


@kernel(inline="always")
def drive_command_t(params, off, j, qd_dot, f, lo, hi):
    """The command that makes the modelled drive train deliver the slider forces ``f``.

    Parameters
    ----------
    params : the parameter vector; ``params[off + DRV_*]`` is the drive train (rtctl.model.layout).
    j : 12-tuple, J row-major (4 x 3); qd_dot : 3-tuple, reference velocity [m/s, m/s, rad/s].
    f : 4-tuple, allocated slider forces [N].
    lo, hi : 4-tuples, bounds of the command [N] (+-inf: none); they only remove the rounding
        of forces allocated inside :func:`slider_bounds_t`.

    Returns
    -------
    4-tuple : ``clip((f_i + F_fric,i(zs_d,i_dot) - F_off,i) / eta_i, lo_i, hi_i)`` [N].
    """
    veps = params[off + DRV_VEPS]
    return (_slider_command(params, off, 0, veps, j[0], j[1], j[2], qd_dot, f[0], lo[0], hi[0]),
            _slider_command(params, off, 1, veps, j[3], j[4], j[5], qd_dot, f[1], lo[1], hi[1]),
            _slider_command(params, off, 2, veps, j[6], j[7], j[8], qd_dot, f[2], lo[2], hi[2]),
            _slider_command(params, off, 3, veps, j[9], j[10], j[11], qd_dot, f[3], lo[3],
                            hi[3]))


@kernel(inline="always")
def _slider_friction(params, off, i, veps, j0, j1, j2, qd_dot):
    v = j0 * qd_dot[0] + j1 * qd_dot[1] + j2 * qd_dot[2]
    return friction_force(params[off + DRV_VISC + i], params[off + DRV_COUL + i], veps, v)


@kernel(inline="always")
def _slider_command(params, off, i, veps, j0, j1, j2, qd_dot, f, lo, hi):
    fr = _slider_friction(params, off, i, veps, j0, j1, j2, qd_dot)
    c = (f + fr - params[off + DRV_FOFF + i]) / params[off + DRV_ETA + i]
    return min(max(c, lo), hi)


@kernel(inline="always")
def _slider_bound(params, off, i, veps, j0, j1, j2, qd_dot, b):
    fr = _slider_friction(params, off, i, veps, j0, j1, j2, qd_dot)
    return params[off + DRV_ETA + i] * b + params[off + DRV_FOFF + i] - fr


@kernel(inline="always")
def slider_bounds_t(params, off, j, qd_dot, lo, hi):
    """``(lo_s, hi_s)``: the slider forces the drive train gives for the command bounds ``lo``,
    ``hi`` (4-tuples [N]), ``eta b + F_off - F_fric(zs_d_dot)`` (eta > 0 keeps the order)."""
    veps = params[off + DRV_VEPS]
    return ((_slider_bound(params, off, 0, veps, j[0], j[1], j[2], qd_dot, lo[0]),
             _slider_bound(params, off, 1, veps, j[3], j[4], j[5], qd_dot, lo[1]),
             _slider_bound(params, off, 2, veps, j[6], j[7], j[8], qd_dot, lo[2]),
             _slider_bound(params, off, 3, veps, j[9], j[10], j[11], qd_dot, lo[3])),
            (_slider_bound(params, off, 0, veps, j[0], j[1], j[2], qd_dot, hi[0]),
             _slider_bound(params, off, 1, veps, j[3], j[4], j[5], qd_dot, hi[1]),
             _slider_bound(params, off, 2, veps, j[6], j[7], j[8], qd_dot, hi[2]),
             _slider_bound(params, off, 3, veps, j[9], j[10], j[11], qd_dot, hi[3])))


# ----------------------------------------------------------------------------- motor chain
@kernel(inline="always")
def motor_torque_from_force(force, lead, eta):
    """``F lead / (2 pi eta)``: the motor torque [N m] that drives slider force ``force`` [N]."""
    return force * lead / (2.0 * math.pi * eta)


@kernel(inline="always")
def force_from_motor_torque(torque, lead, eta):
    """``T 2 pi eta / lead``: the slider force [N] of motor torque ``torque`` [N m]."""
    return torque * 2.0 * math.pi * eta / lead


@kernel(inline="always")
def volts_from_torque(torque, t_amp, v_amp):
    """``T / T_amp V_amp``: the amplifier command [V] for motor torque ``torque`` [N m]
    (linear; the amplifier saturates beyond ``v_amp``)."""
    return torque / t_amp * v_amp


@kernel(inline="always")
def torque_from_volts(volts, t_amp, v_amp):
    """``clip(V / V_amp, -1, 1) T_amp``: the motor torque [N m] of amplifier command ``volts``."""
    return max(-1.0, min(1.0, volts / v_amp)) * t_amp


@kernel(inline="always")
def volts_from_dac(dac):
    """The DAC's output [V] for ``dac`` DAC units (32767 = 10 V)."""
    return dac / DAC_FULL_SCALE * DAC_FULL_SCALE_VOLTS


@kernel(inline="always")
def dac_from_volts(volts):
    """DAC units (unrounded, unclipped) for an output of ``volts`` [V]."""
    return volts / DAC_FULL_SCALE_VOLTS * DAC_FULL_SCALE


@kernel(inline="always")
def dac_from_percent(percent, ixx69):
    """DAC units (unrounded) of ``#nO{percent}`` with output limit Ixx69 ``ixx69``."""
    return percent / 100.0 * ixx69


@kernel(inline="always")
def percent_from_dac(dac, ixx69):
    """The output [% of Ixx69] of ``dac`` DAC units (0 when ``ixx69`` is 0)."""
    return 100.0 * dac / ixx69 if ixx69 != 0.0 else 0.0


# ----------------------------------------------------------------------------- Python helpers
def amplifier_torque(motor_max_torque, torque_percent) -> np.ndarray:
    """``T_amp = T_max p / 100`` [N m] per motor: the torque at the amplifier's full-torque
    voltage from the motor's maximum torque [N m] and the percentage reached there."""
    return np.asarray(motor_max_torque, dtype=np.float64) * float(torque_percent) / 100.0


def reflected_inertia(rotor_inertia, screw_lead) -> np.ndarray:
    """``J (2 pi / lead)^2`` [kg] per slider from rotor inertias [kg m^2] and leads [m]."""
    j = np.asarray(rotor_inertia, dtype=np.float64)
    lead = np.asarray(screw_lead, dtype=np.float64)
    if np.any(~np.isfinite(j)) or np.any(j < 0):
        raise ValueError(f"rotor_inertia = {j.tolist()}: each must be finite and >= 0 kg m^2")
    if np.any(~np.isfinite(lead)) or np.any(lead <= 0):
        raise ValueError(f"screw_lead = {lead.tolist()}: each must be finite and > 0 m")
    return j * (2.0 * np.pi / lead) ** 2


@kernel
def _command(params, off, j, qd_dot, f, out):
    c = drive_command_t(params, off, (j[0, 0], j[0, 1], j[0, 2], j[1, 0], j[1, 1], j[1, 2],
                                      j[2, 0], j[2, 1], j[2, 2], j[3, 0], j[3, 1], j[3, 2]),
                        (qd_dot[0], qd_dot[1], qd_dot[2]), (f[0], f[1], f[2], f[3]),
                        (-np.inf, -np.inf, -np.inf, -np.inf), (np.inf, np.inf, np.inf, np.inf))
    for i in range(4):
        out[i] = c[i]
    return 0


def _checked_params_jac(params, jac, off):
    """Contiguous float64 ``params`` (PARAM_SIZE,) and ``jac`` (4, 3), and the drive block's
    offset (default ``OFF_DRIVE``); a wrong shape raises ValueError naming the argument."""
    from rtctl.model import layout as L
    p = np.ascontiguousarray(params, dtype=np.float64)
    if p.shape != (L.PARAM_SIZE,):
        raise ValueError(f"params: shape {p.shape}, expected ({L.PARAM_SIZE},)")
    jj = np.ascontiguousarray(jac, dtype=np.float64)
    if jj.shape != (4, 3):
        raise ValueError(f"jac: shape {jj.shape}, expected (4, 3)")
    return p, jj, L.OFF_DRIVE if off is None else int(off)


def drive_command_checked(params, jac, qd_dot, forces, off: int | None = None) -> np.ndarray:
    """:func:`drive_command_t` on arrays: params (PARAM_SIZE,), jac (4, 3), qd_dot (3,),
    forces (4,); returns the (4,) command [N]."""
    p, jj, off = _checked_params_jac(params, jac, off)
    out = np.zeros(4)
    _command(p, off, jj,
             np.ascontiguousarray(qd_dot, dtype=np.float64),
             np.ascontiguousarray(forces, dtype=np.float64), out)
    return out


@kernel
def _bounds(params, off, j, qd_dot, lo, hi, out_lo, out_hi):
    jt = (j[0, 0], j[0, 1], j[0, 2], j[1, 0], j[1, 1], j[1, 2],
          j[2, 0], j[2, 1], j[2, 2], j[3, 0], j[3, 1], j[3, 2])
    slo, shi = slider_bounds_t(params, off, jt, (qd_dot[0], qd_dot[1], qd_dot[2]),
                               (lo[0], lo[1], lo[2], lo[3]), (hi[0], hi[1], hi[2], hi[3]))
    for i in range(4):
        out_lo[i] = slo[i]
        out_hi[i] = shi[i]
    return 0


def slider_bounds_checked(params, jac, qd_dot, lo, hi,
                          off: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`slider_bounds_t` on arrays: params (PARAM_SIZE,), jac (4, 3), qd_dot (3,), command
    bounds lo, hi (4,) [N]; returns the slider-force bounds ``(lo_s, hi_s)`` (4,) [N]."""
    p, jj, off = _checked_params_jac(params, jac, off)
    out_lo, out_hi = np.zeros(4), np.zeros(4)
    _bounds(p, off, jj,
            np.ascontiguousarray(qd_dot, dtype=np.float64),
            np.ascontiguousarray(lo, dtype=np.float64), np.ascontiguousarray(hi, dtype=np.float64),
            out_lo, out_hi)
    return out_lo, out_hi
