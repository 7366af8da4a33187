"""The per-cycle path: the fused step reads no scratch left by an earlier call, the fused sim write
is its three kernels in one call, and the plant's shortcuts for absent friction and disturbance
are exact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.model import layout as L
from rtctl.control.core import Core, control_step
from rtctl.model.kinematics import inverse_kinematics
from sim_hal import plant as P
from sim_hal.backend import saturate_forces, sim_write


def _same_bits(a, b) -> bool:
    """Equal bit for bit (-0.0 differs from 0.0; NaN equals NaN)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return bool(np.all((a.view(np.int64) == b.view(np.int64)) | (np.isnan(a) & np.isnan(b))))


@pytest.fixture(scope="module")
def cycles(default_arrays):
    """(params, opts, cstate, inp) of 120 cycles of a held pose with a drifting reading.

    The reading stays while the lead-in's reference moves off, so the allocated forces grow
    as M(q) (qdd_ref + Lambda e_dot) + k s. The rotors (m_r = 64.3 kg per slider,
    docs/model.md section 8) take M11 from 98.99 to 192.6 kg and M22 from 78.41 to 271.5 kg:
    the largest force of cycle 100 goes from 766 N to 1436 N (x 1.9) and 3000 N
    (allocation.force_max) is reached at cycle 155 (without rotors: 2035 N at cycle 199).
    120 cycles (the last sampled is cycle 113) keep "nominal" unsaturated.
    """
    core = Core(default_arrays)
    core.opts[L.OPT_TRAJ] = L.TRAJ_KIND_CIRCLE
    core.activate(np.array([0.02, -0.01, 0.0]), 0.0)
    rng = np.random.default_rng(3)
    zs0 = np.zeros(4)
    inverse_kinematics(core.model, np.array([0.02, -0.01, 0.0]), zs0)
    rows = []
    for k in range(120):
        zs = zs0 + rng.normal(0.0, 1e-7, 4)
        rows.append((core.cstate.copy(), np.r_[zs, k * core.dt, core.dt]))
        core.step(zs, k * core.dt, core.dt)
    return core, rows


@pytest.mark.parametrize("case", ["nominal", "nonfinite_velocity", "infeasible", "bad_dt"])
def test_step_output_does_not_depend_on_the_scratch(cycles, case):
    core, rows = cycles
    params, opts = core.params.copy(), core.opts.copy()
    if case == "nonfinite_velocity":         # qdot = NaN: the model is still the pose's own
        params[L.OFF_GAINS + L.GAIN_VEL_CUTOFF] = np.nan
        opts[L.OPT_CONTROLLER] = L.CTRL_CTPD
    results = []
    for fill in (0.0, np.nan, 1e300):
        got = []
        for cs, inp in rows[1::7]:
            cs, inp = cs.copy(), inp.copy()
            if case == "infeasible":
                inp[0:4] += 3e-3
            elif case == "bad_dt":
                inp[L.IN_DT] = 0.0
            ws, out = np.full(L.WS_SIZE, fill), np.full(L.OUT_SIZE, fill)
            st = control_step(params, opts, cs, inp, ws, out)
            got.append(np.r_[st, out, cs])
        results.append(np.array(got))
    assert _same_bits(results[0], results[1]) and _same_bits(results[0], results[2])
    st = results[0][:, 0].astype(np.int64)
    expect = {"nominal": 0, "nonfinite_velocity": L.ST_NONFINITE,
              "infeasible": L.ST_ALLOC_INFEASIBLE, "bad_dt": L.ST_BAD_INPUT}[case]
    assert np.all(st & expect) if expect else not np.any(st)


@pytest.fixture(scope="module")
def plant_arrays(default_config):
    from rtctl.config.build import build_plant_arrays
    return build_plant_arrays(default_config)


@pytest.mark.parametrize("mode", [1, 0, -1])
@pytest.mark.parametrize("case", ["nominal", "nan_force", "leaves_workspace"])
def test_sim_write_is_saturation_step_and_measurement(plant_arrays, mode, case):
    pa = plant_arrays
    model, plant = pa.model, pa.plant.copy()
    plant[L.PL_FSAT:L.PL_FSAT + 4] = 150.0
    ps0 = pa.pstate0.copy()
    forces = np.array([90.0, 240.0, -30.0, 10.0])
    if case == "nan_force":
        forces[1] = np.nan
    elif case == "leaves_workspace":
        ps0[L.PS_QD] = 400.0                 # leaves legs 1/2 within the period
    t_end = ps0[L.PS_T] + 5e-4
    held = np.array([5.0, -5.0, 1.0, 2.0])
    # the fused call
    ps_a, rng_a, applied_a, z_a = ps0.copy(), P.rng_seed(7), held.copy(), np.zeros(4)
    r = sim_write(model, plant, ps_a, forces, mode, t_end, rng_a, np.zeros(L.WS_SIZE), applied_a,
                  z_a)
    # the three kernels
    ps_b, rng_b, applied_b, z_b = ps0.copy(), P.rng_seed(7), held.copy(), np.zeros(4)
    sat = L.ST_OK
    if mode > 0:
        sat = saturate_forces(plant, forces, applied_b)
    elif mode < 0:
        applied_b[:] = 0.0
    ws = np.zeros(L.WS_SIZE)
    st = P.plant_step(model, plant, ps_b, applied_b, t_end, ws)
    if st:
        ps_b[L.PS_T] = t_end
    P.plant_measure(model, plant, ps_b, rng_b, ws, z_b)
    assert r == sat | (st << 16)
    for a, b in ((ps_a, ps_b), (applied_a, applied_b), (z_a, z_b)):
        assert _same_bits(a, b)
    assert np.array_equal(rng_a, rng_b)
    if case == "leaves_workspace":
        assert r >> 16 and ps_a[L.PS_T] == t_end
    if case == "nan_force" and mode > 0:
        assert r & L.ST_NONFINITE and not applied_a.any()


def _net_force_formula(fs, visc, coul, veps, eta, foff, force, zsdot):
    """The slider force of sim_hal.plant with its tanh, in plain Python floats (libm tanh):
    ``eta clip(F) + F_off - (F_v v + F_c tanh(v / v_eps))`` (docs/model.md section 8)."""
    f = min(max(force, -fs), fs)
    return eta * f + foff - (visc * zsdot + coul * math.tanh(zsdot / veps))


def _disturbance_formula(amp, freq, phase, bias, t):
    return amp * math.sin(2.0 * math.pi * freq * t + phase) + bias


def test_zero_coulomb_and_zero_amplitude_shortcuts_are_exact():
    """With no Coulomb friction the tanh is skipped, with no sine amplitude the sine: the
    values must be those of the full formulas bit for bit, signed zeros included."""
    rng = np.random.default_rng(11)
    for _ in range(400):
        coul = float(rng.choice([0.0, -0.0]))
        visc = float(rng.choice([0.0, -0.0, 20.0]))
        veps = float(rng.choice([1e-3, 1e-2]))
        zsdot = float(rng.choice([0.0, -0.0, rng.normal(0, 0.3), rng.normal(0, 1e-4)]))
        force = float(rng.choice([0.0, -0.0, rng.normal(0, 100)]))
        pl = P.plant_params(viscous=abs(visc), smoothing_speed=veps, force_saturation=1e4)
        eta = float(rng.choice([1.0, 0.9]))
        foff = float(rng.choice([0.0, -0.0, 3.5]))
        pl[L.PL_VISC] = visc
        pl[L.PL_COUL] = coul
        pl[L.PL_ETA], pl[L.PL_FOFF] = eta, foff
        got = P._net_slider_force(P.plant_of(pl), 0, force, zsdot)
        assert _same_bits(got, _net_force_formula(1e4, visc, coul, veps, eta, foff, force, zsdot))
        amp = float(rng.choice([0.0, -0.0]))
        bias = float(rng.choice([0.0, -0.0, 2.5, -1.0]))
        freq, phase, t = float(rng.uniform(0, 5)), float(rng.uniform(-3, 3)), float(rng.uniform(0, 9))
        pl = P.plant_params(dist_frequency=freq, dist_phase=phase)
        pl[L.PL_DIST_AMP], pl[L.PL_DIST_BIAS] = amp, bias
        got = P._disturbance(P.plant_of(pl), 0, t)
        assert _same_bits(got, _disturbance_formula(amp, freq, phase, bias, t))
