"""The simulated plant: equations of motion, RK4 stepping, energy, faults and encoders."""

from __future__ import annotations

import numpy as np
import pytest

from asserts import assert_close, assert_counts_integer, assert_status
from reference import model_twin as tw
from rtctl.model import dynamics as D
from rtctl.model import kinematics as K
from rtctl.model import layout as L
from sim_hal import plant as P

CPM = 13107200.0                      # counts per metre of the default configuration


@pytest.fixture(scope="module")
def model():
    m = tw.paper_model()
    m.flags.writeable = False
    return m


@pytest.fixture(scope="module")
def model_g0():
    return tw.paper_model(g=0.0)


@pytest.fixture
def ws():
    return np.zeros(P.PLANT_WS_MIN)


def rich_plant(**kw):
    args = dict(viscous=[20, 25, 15, 30], coulomb=[5, 4, 6, 3], smoothing_speed=1e-3,
                force_saturation=[4000, 3000, 3500, 2500], dist_amplitude=[5, 5, 0.5],
                dist_frequency=[1, 1.5, 2], dist_phase=[0, np.pi / 2, 0.3], dist_bias=[1, -2, 0.1])
    args.update(kw)
    return P.plant_params(**args)


def xdot(model, plant, x, forces, t, ws):
    out = np.empty(6)
    assert_status(P.plant_derivative(model, plant, np.asarray(x, float), np.asarray(forces, float),
                                     t, ws, out), what="plant_derivative")
    return out


# ----------------------------------------------------------------------------- derivative
@pytest.mark.parametrize("leg_rot", [0.0, 1.0])
def test_derivative_agrees_with_the_twin(ws, leg_rot):
    m = tw.paper_model(leg_rot=leg_rot)
    rng = np.random.default_rng(1)
    plant = rich_plant()
    for q, qd in zip(tw.random_poses(rng, 12), tw.random_velocities(rng, 12)):
        f, t = rng.normal(scale=2000, size=4), rng.uniform(0, 2)
        x = np.concatenate([q, qd])
        assert_close(xdot(m, plant, x, f, t, ws), tw.plant_derivative_twin(m, plant, x, f, t),
                     rtol=1e-7, what=f"xdot at {x}")


def test_statics_min_norm_forces_hold_the_platform(model, ws):
    """F = J (J^T J)^-1 G gives J^T F = G: zero acceleration, the pose is held."""
    plant = P.plant_params()
    for q in tw.random_poses(np.random.default_rng(2), 10):
        j = K.jacobian_checked(model, q)
        f = j @ np.linalg.solve(j.T @ j, D.gravity_vector_checked(model, q))
        assert_close(xdot(model, plant, np.r_[q, 0, 0, 0], f, 0.0, ws)[3:], np.zeros(3),
                     atol=1e-11, what="qdd at rest")
        s = P.plant_state(q)
        assert_status(P.plant_step(model, plant, s, f, 0.1, ws))
        assert_close(s[:6], np.r_[q, 0, 0, 0], atol=1e-10, what="held pose")


def test_disturbance_enters_as_minus_tau_d(model_g0, ws):
    plant = rich_plant(viscous=0.0, coulomb=0.0)
    q = np.array([0.03, 0.02, -0.1])
    mm = D.mass_matrix_checked(model_g0, q)
    for t in (0.0, 0.13, 0.77):
        qdd = xdot(model_g0, plant, np.r_[q, 0, 0, 0], np.zeros(4), t, ws)[3:]
        assert_close(mm @ qdd, -tw.disturbance_twin(plant, t), rtol=1e-12, what=f"tau_d({t})")


def test_forces_saturate_at_the_limit(model_g0, ws):
    plant = P.plant_params(force_saturation=[100, 200, 300, 400])
    x = np.r_[0.01, 0.0, 0.05, 0.0, 0.0, 0.0]
    big = np.array([1e6, -1e6, 1e6, -1e6])
    at_limit = np.array([100, -200, 300, -400.0])
    limited = xdot(model_g0, plant, x, big, 0.0, ws)
    assert_close(limited, xdot(model_g0, plant, x, at_limit, 0.0, ws), atol=0.0)
    assert not np.allclose(xdot(model_g0, P.plant_params(), x, big, 0, ws), limited)


# ----------------------------------------------------------------------------- energy
@pytest.mark.parametrize("gravity", [False, True])
def test_unforced_frictionless_plant_conserves_energy(model, model_g0, ws, gravity):
    m = model if gravity else model_g0
    plant = P.plant_params(substep=1e-4)                   # 10 kHz RK4
    rng = np.random.default_rng(3 + gravity)
    for _ in range(3):
        q = tw.random_poses(rng, 1, box=[0.05, 0.05, 0.3])[0]
        qd = rng.normal(size=3) * [0.05, 0.05, 0.3]
        s = P.plant_state(q, qd)
        t0, u0 = P.plant_energy(m, s)
        assert_status(P.plant_step(m, plant, s, np.zeros(4), 1.0, ws))
        t1, u1 = P.plant_energy(m, s)
        assert s[L.PS_T] == 1.0
        if gravity:
            assert s[1] < q[1] - 4.0                        # it fell for a second
            assert abs((t1 + u1) - (t0 + u0)) <= 1e-8 * max(abs(t0 + u0), t1, abs(u1))
        else:
            assert abs(t1 - t0) <= 1e-8 * t0
            assert np.linalg.norm(s[:3] - q) > 0.01          # it moved


def test_friction_dissipates_energy(model_g0, ws):
    plant = P.plant_params(viscous=50.0, coulomb=5.0)
    s = P.plant_state([0.0, 0.0, 0.0], [0.05, -0.05, 0.3])
    energies = [P.plant_energy(model_g0, s)[0]]
    for k in range(1, 21):
        assert_status(P.plant_step(model_g0, plant, s, np.zeros(4), 0.01 * k, ws))
        energies.append(P.plant_energy(model_g0, s)[0])
    assert np.all(np.diff(energies) < 0) and energies[-1] < 0.5 * energies[0]


# ----------------------------------------------------------------------------- stepping
def test_step_agrees_with_the_twin_and_lands_on_t_end(model, ws):
    plant = rich_plant(substep=1e-3)
    f = np.array([300.0, -200.0, 150.0, 80.0])
    s = P.plant_state([0.02, -0.01, 0.1], [0.1, -0.05, 0.4], t=0.25)
    x0 = s[:6].copy()
    t_end = 0.25 + 0.0047                                   # 4 full substeps and a short one
    assert_status(P.plant_step(model, plant, s, f, t_end, ws))
    assert s[L.PS_T] == t_end
    ref = tw.rk4_twin(lambda t, x: tw.plant_derivative_twin(model, plant, x, f, t), x0, 0.25,
                      t_end, 1e-3)
    assert_close(s[:6], ref, rtol=1e-8, what="RK4 vs twin")


def test_split_steps_on_the_grid_equal_one_step(model, ws):
    plant = rich_plant(substep=1e-4)
    f = np.array([100.0, 100.0, 50.0, -20.0])
    a = P.plant_state([0.01, 0.0, 0.0], [0.02, 0.0, 0.1])
    b = a.copy()
    assert_status(P.plant_step(model, plant, a, f, 0.002, ws))
    for k in range(1, 5):                                 # 0.5 ms cycles, 5 substeps each
        assert_status(P.plant_step(model, plant, b, f, 0.0005 * k, ws))
    assert_close(b[:6], a[:6], rtol=1e-12, what="4 cycles vs one call")
    assert b[L.PS_T] == a[L.PS_T] == 0.002


def test_leaving_the_workspace_stops_at_the_last_good_state(model_g0, ws):
    plant = P.plant_params(substep=1e-4)
    s = P.plant_state([0.1, 0.0, 0.0], [0.5, 0.0, 0.0])
    f = np.array([-3000.0, -3000.0, 0.0, -3000.0])      # tau_y > 0: drives y to the +y edge
    st = P.plant_step(model_g0, plant, s, f, 1.0, ws)
    assert_status(st, required=L.ST_SINGULAR)
    assert np.all(np.isfinite(s)) and 0.0 < s[L.PS_T] < 1.0 and s[0] > 0.15
    assert K.workspace_margins_checked(model_g0, s[:3])[1] & L.ST_SINGULAR == 0
    again = P.plant_state([0.1, 0.0, 0.0], [0.5, 0.0, 0.0])
    assert_status(P.plant_step(model_g0, plant, again, f, s[L.PS_T], ws))
    assert_close(again, s, rtol=1e-9, what="the reported state is the last good one")


def test_bad_step_inputs(model, ws):
    s = P.plant_state([0.0, 0.0, 0.0], t=1.0)
    before = s.copy()
    plant = P.plant_params()
    assert_status(P.plant_step(model, plant, s, np.zeros(4), 0.5, ws), L.ST_BAD_INPUT)
    assert_status(P.plant_step(model, plant, s, np.array([0, np.nan, 0, 0]), 2.0, ws),
                  L.ST_NONFINITE)
    zero_dt = plant.copy()
    zero_dt[L.PL_DT_SUB] = 0.0
    assert_status(P.plant_step(model, zero_dt, s, np.zeros(4), 2.0, ws), L.ST_BAD_INPUT)
    assert np.array_equal(s, before)
    assert_status(P.plant_step(model, plant, s, np.zeros(4), 1.0, ws))     # empty interval
    with pytest.raises(ValueError, match="substep = 0"):
        P.plant_params(substep=0.0)
    with pytest.raises(ValueError, match="noise_counts"):
        P.plant_params(noise_counts=0.5)
    with pytest.raises(ValueError, match="failed with status"):
        P.plant_step_checked(model, plant, s, [1e7, 1e7, 0, 0], 2.0)


# ----------------------------------------------------------------------------- encoders
def read(model, plant, s, rng, ws):
    out = np.empty(4)
    assert_status(P.plant_measure(model, plant, s, rng, ws, out), what="plant_measure")
    return out


def test_ideal_encoders_read_ik_plus_offset(model, ws):
    offset = np.array([1e-4, 0.0, -2e-4, 3e-5])
    plant = P.plant_params(encoder_offset=offset)
    s = P.plant_state([0.03, 0.01, 0.2])
    assert_close(read(model, plant, s, P.rng_seed(0), ws), tw.ik_twin(model, s[:3]) + offset,
                 atol=1e-16)


def test_quantised_noisy_readings_match_the_twin_and_are_whole_counts(model, ws):
    plant = P.plant_params(counts_per_metre=CPM, noise_counts=[0.5, 1.0, 2.0, 0.0])
    rng_k = P.rng_seed(42)
    gen = tw.XorShift128Plus(rng_k.copy())
    for q in tw.random_poses(np.random.default_rng(5), 50):
        s = P.plant_state(q)
        z = read(model, plant, s, rng_k, ws)
        assert_counts_integer(z, CPM)
        assert_close(z, tw.measure_twin(model, plant, q, gen), atol=0.0, what="reading vs twin")
        assert abs(z[3] - (-q[0])) <= 0.5 / CPM * (1 + 1e-9)   # no noise: rounding only


def test_noise_statistics_and_quantisation(model, ws):
    sigma = np.array([0.0, 0.5, 2.0, 5.0])
    plant = P.plant_params(counts_per_metre=CPM, noise_counts=sigma)
    s = P.plant_state([0.02, 0.0, 0.1])
    true = tw.ik_twin(model, s[:3])
    rng = P.rng_seed(7)
    err = np.array([(read(model, plant, s, rng, ws) - true) * CPM for _ in range(4000)])
    assert np.ptp(err[:, 0]) == 0 and abs(err[0, 0]) <= 0.5      # no noise: one constant count
    std = err[:, 1:].std(axis=0)
    expected = np.sqrt(sigma[1:] ** 2 + 1.0 / 12.0)              # noise + uniform rounding
    assert_close(std, expected, rtol=0.06, what="reading std [counts]")
    assert np.all(np.abs(err[:, 1:].mean(axis=0)) < 4 * expected / np.sqrt(4000) + 0.5)


def test_seeds_reproduce_and_generators_are_independent(model, ws):
    plant = P.plant_params(counts_per_metre=CPM, noise_counts=3.0)
    s = P.plant_state([0.0, 0.0, 0.0])
    a1, a2, b = P.rng_seed(1), P.rng_seed(1), P.rng_seed(2)
    seq_a = [read(model, plant, s, a1, ws) for _ in range(20)]
    interleaved = []
    for _ in range(20):                      # a second plant drawing in between changes nothing
        read(model, plant, s, b, ws)
        interleaved.append(read(model, plant, s, a2, ws))
    assert np.array_equal(np.array(seq_a), np.array(interleaved))
    seq_b = [read(model, plant, s, P.rng_seed(2), ws) for _ in range(3)]
    assert not np.array_equal(seq_a[0], seq_b[0])
    assert P.rng_seed(5).dtype == np.uint64 and P.rng_seed(5).shape == (2,)
    with pytest.raises(ValueError, match="seed = -1"):
        P.rng_seed(-1)


def test_noise_without_quantisation_is_a_bad_input(model, ws):
    plant = P.plant_params()
    plant[L.PL_NOISE] = 1.0
    out = np.empty(4)
    st = P.plant_measure(model, plant, P.plant_state([0, 0, 0]), P.rng_seed(1), ws, out)
    assert_status(st, L.ST_BAD_INPUT)
    assert_close(out, tw.ik_twin(model, np.zeros(3)), atol=1e-16)


@pytest.mark.parametrize("slider", [1, 2, 4])
def test_encoder_offset_raises_the_fk_residual(model, ws, slider):
    q = P.plant_state([0.04, -0.02, 0.15])
    base = P.plant_params(counts_per_metre=CPM, noise_counts=0.5)
    offset = np.zeros(4)
    offset[slider - 1] = 5e-4
    faulty = P.plant_params(counts_per_metre=CPM, noise_counts=0.5, encoder_offset=offset)
    res = []
    for plant in (base, faulty):
        z = read(model, plant, q, P.rng_seed(3), ws)
        res.append(K.forward_kinematics_checked(model, z, pose_guess=q[:3])[1])
    assert res[0] < 1e-6 and res[1] > 1e-4


def test_plant_energy_wrapper(model):
    s = P.plant_state([0.01, 0.02, 0.1], [0.1, 0.2, 0.3])
    t, u = P.plant_energy(model, s)
    assert_close(t, tw.kinetic_twin(model, s[:3], s[3:6]), rtol=1e-12)
    assert_close(u, tw.potential_twin(model, s[:3]), rtol=1e-12)
    with pytest.raises(ValueError, match="pstate: shape"):
        P.plant_energy(model, np.zeros(6))


# ----------------------------------------------------------------------------- no allocation
@pytest.mark.skipif(__import__("numba").config.DISABLE_JIT,
                    reason="needs the JIT (NUMBA_DISABLE_JIT=1)")
def test_model_and_plant_kernels_allocate_nothing(model):
    """NRT allocation counts do not grow with the number of kernel calls inside a jitted loop."""
    import numba
    from numba.core.runtime import _nrt_python, rtsys

    @numba.njit
    def drive(n, m, q, qd, zs, jj, ws, o4, pose, info, mm, cc, gg, pl, s, rng, w):
        acc = 0
        for _ in range(n):
            acc += K.inverse_kinematics(m, q, zs) + K.jacobian(m, q, jj)
            acc += K.jacobian_dot(m, q, qd, jj) + K.workspace_margins(m, q, .02, 200., ws, o4)
            acc += K.forward_kinematics(m, zs, w, q, 10., 1e-12, ws, pose, info)
            acc += D.dynamics_terms(m, q, qd, mm, cc, gg)
            acc += int(D.kinetic_energy(m, q, qd) > 0) + int(D.potential_energy(m, q) > 0)
            acc += P.plant_step(m, pl, s, o4, s[L.PS_T] + 1e-3, ws)
            acc += P.plant_measure(m, pl, s, rng, ws, o4)
        return acc

    q = np.array([0.03, 0.01, 0.1])
    args = (model, q, np.array([0.1, 0.2, 0.3]), np.empty(4), np.empty((4, 3)), np.zeros(L.WS_SIZE),
            np.zeros(4), np.empty(3), np.empty(2), np.empty((3, 3)), np.empty((3, 3)), np.empty(3),
            P.plant_params(counts_per_metre=CPM, noise_counts=1.0), P.plant_state(q, [0.1, 0, 0]),
            P.rng_seed(1), np.ones(4))
    enabled = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    try:
        drive(1, *args)
        a = rtsys.get_allocation_stats()
        drive(1, *args)
        b = rtsys.get_allocation_stats()
        drive(50, *args)
        c = rtsys.get_allocation_stats()
    finally:
        if not enabled:
            _nrt_python.memsys_disable_stats()
    assert c.alloc - b.alloc == b.alloc - a.alloc      # only the argument boxing, once per call


def test_plant_params_are_read_by_name_from_their_slots():
    """``plant_of``: every field of PlantParams is its PL_* slot (4 per slider, 3 per axis)."""
    pl = np.arange(L.PL_SIZE, dtype=np.float64) + 0.5
    pp = P.plant_of(pl)
    slots = {"visc": (L.PL_VISC, 4), "coul": (L.PL_COUL, 4), "veps": (L.PL_VEPS, 0),
             "fsat": (L.PL_FSAT, 4), "cpm": (L.PL_CPM, 4), "noise": (L.PL_NOISE, 4),
             "dist_amp": (L.PL_DIST_AMP, 3), "dist_freq": (L.PL_DIST_FREQ, 3),
             "dist_phase": (L.PL_DIST_PHASE, 3), "dist_bias": (L.PL_DIST_BIAS, 3),
             "dt_sub": (L.PL_DT_SUB, 0), "enc_offset": (L.PL_ENC_OFFSET, 4),
             "eta": (L.PL_ETA, 4), "foff": (L.PL_FOFF, 4), "amp_bw": (L.PL_AMP_BW, 4)}
    assert set(slots) == set(P.PlantParams._fields)
    seen = []
    for name, (off, n) in slots.items():
        got = getattr(pp, name)
        want = pl[off] if n == 0 else tuple(pl[off:off + n])
        assert got == want, name
        seen += [off] if n == 0 else list(range(off, off + n))
    assert sorted(seen) == list(range(L.PL_SIZE))         # every slot, once


def test_inertia_and_gravity_are_named():
    """dynamics.Inertia and Gravity by field name against the twins (M, dM/dq, G)."""
    model = tw.paper_model(g=9.81)
    rng = np.random.default_rng(21)
    for q in tw.random_poses(rng, 20):
        mi = D.inertia_terms(model, float(q[0]), float(q[2]))
        gr = D.gravity_terms(model, float(q[0]), float(q[2]))
        assert mi.status == L.ST_OK and gr.status == L.ST_OK
        m = tw.mass_matrix_twin(model, q)
        np.testing.assert_allclose([mi.m11, mi.m12, mi.m22, mi.m23, mi.m33],
                                   [m[0, 0], m[0, 1], m[1, 1], m[1, 2], m[2, 2]], rtol=1e-12)
        dm = tw.mass_matrix_derivatives_twin(model, q)
        np.testing.assert_allclose([mi.a, mi.b, mi.c, mi.d],
                                   [dm[0][0, 0], dm[0][0, 1], dm[2][1, 2], dm[2][2, 2]],
                                   rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose([gr.g1, gr.g2, gr.g3], tw.gravity_twin(model, q),
                                   rtol=1e-12, atol=1e-9)
