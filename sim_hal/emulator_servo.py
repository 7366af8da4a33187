"""The emulated card's servo loop in compiled code: many servo cycles in one call.

The card emulator (:mod:`sim_hal.emulator_card`) catches its motors and the plant up to the
wall clock lazily, on every command line and on a low-rate background tick. One call of
:func:`servo_cycles` runs ``n`` servo cycles without the GIL (``rtctl.model._jit.kernel``: nogil).
Per servo cycle, for each of the four slider motors::

    closed loop (J/, A): DAC = clip(PD hold towards the target, +-Ixx69)
    force  = sign * clip(DAC/32767*10 V / V_amp, -1, 1) * T_amp * 2 pi eta / lead   (0 if killed)
             (each step a helper of rtctl.model.drive_train, shared with hal.umac.scaling)
    plant  : sim_hal.plant.plant_step over one servo period, forces held (only while all four
             amplifiers are on and the plant has not faulted; otherwise the brakes hold: qd = 0,
             and each amplifier's output follows its command, 0 when killed, with its lag)
    counts = sign * (z_encoder - offset) * counts_per_metre + jump,  vel = counts - previous
    protect: soft limits Ixx13/Ixx14, fatal following error Ixx11 (closed loop, 1/16 count),
             I2T: acc += (DAC/32767)^2 - (Ixx57/32767)^2, fault when acc > Ixx58 -> kill

Arrays
------
``sp``     (SP_SIZE,)        servo parameters (SP_*): period, hold gains, per-slider drive.
``ivar``   (IV_SIZE, 33)     the per-motor I-variables the servo uses (IV_*), column = motor.
``sliders``(4,) int64        motor number of each slider.
``mst``    (MS_SIZE, 33)     motor state (MS_*), column = motor number (column 0 unused).
``flags``  (FL_SIZE,)        card flags (FL_PLANT_FAULT).
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.drive_train import (
    dac_from_volts, force_from_motor_torque, lag_factor, motor_torque_from_force, percent_from_dac,
    torque_from_volts, volts_from_dac, volts_from_torque,
)
from rtctl.model.layout import PS_FAMP, PS_QD, PS_T, ST_BAD_INPUT, ST_OK
from sim_hal.plant import PLANT_WS_MIN, lagged, plant_measure, plant_of, plant_step, saturated

__all__ = ["servo_cycles", "servo_measure", "servo_params", "SERVO_WS_MIN", "N_MOTORS", "KILLED",
           "OPEN", "CLOSED"]

N_MOTORS = 32
KILLED, OPEN, CLOSED = 0, 1, 2

# motor state rows (MS_*)
MS_MODE = 0        # KILLED / OPEN / CLOSED
MS_DAC = 1         # DAC value [-32767, 32767]
MS_OUT_PCT = 2     # output in percent of Ixx69
MS_TARGET = 3      # closed-loop hold position [counts]
MS_COUNTS = 4      # position [counts]
MS_VEL = 5         # velocity [counts per servo cycle]
MS_JUMP = 6        # injected encoder offset [counts]
MS_AMP_FAULT = 7
MS_I2T_FAULT = 8
MS_FE_FAULT = 9
MS_POS_LIMIT = 10
MS_NEG_LIMIT = 11
MS_I2T = 12        # I2T accumulator
MS_SIZE = 13

# per-motor I-variables (IV_*: row) and their Ixx suffix
IV_FE = 0          # Ixx11 fatal following error [1/16 count] (0 = off)
IV_HI = 1          # Ixx13 positive soft limit [counts] (0 = off)
IV_LO = 2          # Ixx14 negative soft limit [counts] (0 = off)
IV_I2T_CONT = 3    # Ixx57 continuous current limit [DAC units]
IV_I2T_INT = 4     # Ixx58 integrated limit (0 = off)
IV_DAC_MAX = 5     # Ixx69 output limit [DAC units]
IV_SIZE = 6
IV_SUFFIX = (11, 13, 14, 57, 58, 69)

# servo parameters (SP_*)
SP_PERIOD = 0      # servo period [s]
SP_KP = 1          # hold gain [N/m]
SP_KD = 2          # hold damping [N s/m]
SP_V_AMP = 3       # amplifier full-torque voltage [V]
SP_SIGN = 4        # per slider (4): +-1
SP_CPM = 8         # counts per metre (4)
SP_OFFSET = 12     # slider coordinate at count 0 [m] (4)
SP_LEAD = 16       # screw lead [m] (4)
SP_ETA = 20        # screw efficiency (4)
SP_T_AMP = 24      # torque at V_amp [N m] (4)
SP_SIZE = 28

FL_PLANT_FAULT = 0  # 1 after the plant left its workspace (the sliders were killed)
FL_SIZE = 1

#: minimum scratch length [float64] of :func:`servo_cycles` (the plant's, then 4 of its own)
SERVO_WS_MIN = PLANT_WS_MIN + 4


@kernel
def _force_from_dac(sp, mst, i, m):
    """Slider ``i``'s force [N] for motor ``m``'s DAC value (0 when killed)."""
    if mst[MS_MODE, m] == KILLED:
        return 0.0
    torque = torque_from_volts(volts_from_dac(mst[MS_DAC, m]), sp[SP_T_AMP + i], sp[SP_V_AMP])
    return force_from_motor_torque(sp[SP_SIGN + i] * torque, sp[SP_LEAD + i], sp[SP_ETA + i])


@kernel
def _hold_output(sp, ivar, mst, i, m):
    """Closed-loop PD hold of motor ``m`` (slider ``i``): sets its DAC and percent output."""
    sign, cpm = sp[SP_SIGN + i], sp[SP_CPM + i]
    err_m = (mst[MS_TARGET, m] - mst[MS_COUNTS, m]) / cpm * sign
    vel_m = mst[MS_VEL, m] / sp[SP_PERIOD] / cpm * sign
    force = sp[SP_KP] * err_m - sp[SP_KD] * vel_m
    torque = motor_torque_from_force(sign * force, sp[SP_LEAD + i], sp[SP_ETA + i])
    volts = volts_from_torque(torque, sp[SP_T_AMP + i], sp[SP_V_AMP])
    limit = ivar[IV_DAC_MAX, m]
    dac = round(max(-limit, min(limit, dac_from_volts(volts))))
    mst[MS_DAC, m] = dac
    mst[MS_OUT_PCT, m] = percent_from_dac(dac, limit)


@kernel
def _kill(mst, m):
    mst[MS_MODE, m] = KILLED
    mst[MS_OUT_PCT, m] = 0.0
    mst[MS_DAC, m] = 0.0


@kernel
def _protect(ivar, mst, m):
    """Soft limits, fatal following error and I2T of motor ``m`` after one servo cycle."""
    if mst[MS_MODE, m] == KILLED:
        return
    counts, hi, lo = mst[MS_COUNTS, m], ivar[IV_HI, m], ivar[IV_LO, m]
    mst[MS_POS_LIMIT, m] = 1.0 if (hi != 0.0 and counts > hi) else 0.0
    mst[MS_NEG_LIMIT, m] = 1.0 if (lo != 0.0 and counts < lo) else 0.0
    fe = ivar[IV_FE, m]
    if mst[MS_MODE, m] == CLOSED and fe > 0.0 and abs(mst[MS_TARGET, m] - counts) * 16.0 > fe:
        mst[MS_FE_FAULT, m] = 1.0
    cont, frac = ivar[IV_I2T_CONT, m] / 32767.0, mst[MS_DAC, m] / 32767.0
    mst[MS_I2T, m] = max(0.0, mst[MS_I2T, m] + frac * frac - cont * cont)
    if ivar[IV_I2T_INT, m] > 0.0 and mst[MS_I2T, m] > ivar[IV_I2T_INT, m]:
        mst[MS_I2T_FAULT, m] = 1.0
    if (mst[MS_POS_LIMIT, m] + mst[MS_NEG_LIMIT, m] + mst[MS_FE_FAULT, m]
            + mst[MS_I2T_FAULT, m] + mst[MS_AMP_FAULT, m]) > 0.0:
        _kill(mst, m)


@kernel
def _all_killed(mst, sliders):
    for i in range(4):
        if mst[MS_MODE, sliders[i]] != KILLED:
            return False
    return True


@kernel
def servo_measure(sp, model, plant, sliders, pstate, rng, mst, ws, out_zs):
    """Read the encoders: ``out_zs`` (4,) [m] and the sliders' ``MS_COUNTS``; a plant status.

    Parameters
    ----------
    sp, model, plant, sliders : parameters (SP_*, MODEL_*, PL_*, motor numbers (4,) int64).
    pstate : (PS_SIZE,) plant state; rng : (2,) uint64 noise generator state (advanced).
    mst : (MS_SIZE, 33) motor state, MS_COUNTS modified in place.
    ws : (>= PLANT_WS_MIN,) scratch; out_zs : (4,) encoder readings [m], modified in place.
    """
    st = plant_measure(model, plant, pstate, rng, ws, out_zs)
    for i in range(4):
        m = sliders[i]
        mst[MS_COUNTS, m] = (sp[SP_SIGN + i] * (out_zs[i] - sp[SP_OFFSET + i]) * sp[SP_CPM + i]
                             + mst[MS_JUMP, m])
    return st


@kernel
def servo_cycles(sp, model, plant, sliders, ivar, pstate, rng, mst, flags, cycle0, n, ws,
                 out_zs, out_forces):
    """Run ``n`` servo cycles from servo cycle ``cycle0`` (see the module docstring).

    Parameters
    ----------
    sp, model, plant, sliders, ivar : parameters (SP_*, MODEL_*, PL_*, (4,) int64, IV_*).
    pstate : (PS_SIZE,) plant state; its time becomes ``(cycle0 + n) * period`` [s].
    rng : (2,) uint64; mst : (MS_SIZE, 33); flags : (FL_SIZE,): state, modified in place.
    cycle0 : int, the servo cycle the card is at; n : int >= 0, cycles to run.
    ws : (>= SERVO_WS_MIN,) scratch.
    out_zs : (4,) last encoder readings [m]; out_forces : (4,) last slider forces [N].

    While every slider is killed (brakes on) nothing evolves but the encoder noise, so the
    kernel skips to the last of the ``n`` cycles (a long idle catch-up costs one cycle).

    Returns
    -------
    int : ST_OK, the plant's status of the step where it faulted (the sliders were killed and
    FL_PLANT_FAULT set), or ST_BAD_INPUT for n < 0.
    """
    if n < 0:
        return ST_BAD_INPUT
    result = ST_OK
    period = sp[SP_PERIOD]
    pl = plant_of(plant)
    k = 0
    while k < n:
        steps = 1
        if k < n - 1 and _all_killed(mst, sliders):
            steps = n - k
            k = n - 1            # nothing but the encoder noise evolves: run the last cycle
        on = True
        for i in range(4):
            m = sliders[i]
            if mst[MS_MODE, m] == CLOSED:
                _hold_output(sp, ivar, mst, i, m)
            out_forces[i] = _force_from_dac(sp, mst, i, m)
            on = on and mst[MS_MODE, m] != KILLED
        t_end = (cycle0 + k + 1) * period
        if on and flags[FL_PLANT_FAULT] == 0.0:
            st = plant_step(model, plant, pstate, out_forces, t_end, ws)
            if st != ST_OK:
                result = st
                flags[FL_PLANT_FAULT] = 1.0
                for i in range(4):
                    _kill(mst, sliders[i])
                on = False
        pstate[PS_T] = t_end
        if not on:
            for j in range(3):
                pstate[PS_QD + j] = 0.0          # the brakes hold the machine
            for i in range(4):
                # the amplifiers still follow their commands (a killed one's is 0): an enable
                # after a kill starts from no torque, as on the machine
                pstate[PS_FAMP + i] = lagged(saturated(out_forces[i], pl.fsat[i]),
                                             pstate[PS_FAMP + i],
                                             lag_factor(pl.amp_bw[i], steps * period))
        for i in range(4):
            ws[PLANT_WS_MIN + i] = mst[MS_COUNTS, sliders[i]]
        servo_measure(sp, model, plant, sliders, pstate, rng, mst, ws, out_zs)
        for i in range(4):
            m = sliders[i]
            mst[MS_VEL, m] = mst[MS_COUNTS, m] - ws[PLANT_WS_MIN + i]
            _protect(ivar, mst, m)
        k += 1
    return result


def servo_params(period_s: float, hold_kp: float, hold_kd: float, v_amp: float, sign, cpm,
                 offset, lead, eta, t_amp) -> np.ndarray:
    """The SP_* vector (SP_SIZE,); per-slider arguments are sequences of 4.

    Raises ValueError naming the argument for a non-positive period, lead, eta, counts per
    metre, amplifier voltage or torque, or a sign other than +-1.
    """
    sp = np.zeros(SP_SIZE)
    for name, value in (("period_s", period_s), ("v_amp", v_amp)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r}: must be > 0")
    sp[SP_PERIOD], sp[SP_KP], sp[SP_KD], sp[SP_V_AMP] = period_s, hold_kp, hold_kd, v_amp
    for name, value, off in (("sign", sign, SP_SIGN), ("cpm", cpm, SP_CPM),
                             ("offset", offset, SP_OFFSET), ("lead", lead, SP_LEAD),
                             ("eta", eta, SP_ETA), ("t_amp", t_amp, SP_T_AMP)):
        v = np.asarray(value, dtype=np.float64)
        if v.shape != (4,) or not np.all(np.isfinite(v)):
            raise ValueError(f"{name} = {value!r}: must be 4 finite values")
        if name == "sign" and not np.all(np.abs(v) == 1.0):
            raise ValueError(f"sign = {value!r}: each must be +1 or -1")
        if name not in ("sign", "offset") and not np.all(v > 0):
            raise ValueError(f"{name} = {value!r}: each must be > 0")
        sp[off:off + 4] = v
    return sp
