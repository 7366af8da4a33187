"""SimHardware: lifecycle and statuses, the plant twin, delay, pacing, saturation, fault hooks."""

from __future__ import annotations

import numpy as np
import pytest

from hal.interface import (HAL_BAD_VALUE, HAL_CLIPPED, HAL_DEVICE_ERROR, HAL_IO_ERROR,
                           HAL_NOT_ACTIVE, HAL_OK, HAL_STALE, HalError, HalState)
from rtctl.model import layout as L
from rtctl.config.build import build_plant_arrays
from rtctl.config.loader import load_default
from rtctl.model.kinematics import inverse_kinematics, inverse_kinematics_checked
from sim_hal.backend import SimFaults, SimHardware, saturate_forces
from sim_hal.plant import plant_step

DT = 5e-4
NS = 500_000


@pytest.fixture(scope="module")
def quiet_cfg():
    """Default machine without encoder noise (readings are IK of the true pose, quantised)."""
    return load_default(["plant.encoders.noise_counts=[0, 0, 0, 0]"])


def make(cfg, **kw) -> SimHardware:
    pa = build_plant_arrays(cfg)
    return SimHardware(pa.model, pa.plant, pa.pstate0, pa.seed, period_s=DT, **kw)


def active(cfg, **kw) -> SimHardware:
    hw = make(cfg, **kw)
    hw.configure()
    hw.activate()
    return hw


def hold_forces() -> np.ndarray:
    """Roughly the static forces at the home pose (a slow fall instead of free fall)."""
    return np.array([200.0, 200.0, 150.0, 0.0])


def test_lifecycle_statuses_and_refusals(quiet_cfg):
    hw = make(quiet_cfg)
    zs = np.full(4, -1.0)
    assert hw.state == HalState.UNCONFIGURED
    assert hw.read(0, zs) == HAL_NOT_ACTIVE and np.all(zs == -1.0)
    assert hw.write(0, np.ones(4)) == HAL_NOT_ACTIVE
    with pytest.raises(HalError, match="configure"):
        hw.activate()
    hw.configure()
    assert hw.state == HalState.INACTIVE
    assert hw.read(0, zs) == HAL_OK and np.all(np.isfinite(zs))
    assert hw.write(0, np.full(4, 100.0)) == HAL_NOT_ACTIVE      # commands refused
    np.testing.assert_array_equal(hw.applied, 0.0)
    hw.activate()
    assert hw.state == HalState.ACTIVE
    with pytest.raises(HalError, match="ACTIVE"):
        hw.activate()
    assert hw.write(NS, np.full(4, 100.0)) == HAL_OK
    np.testing.assert_array_equal(hw.applied, 100.0)
    hw.deactivate()
    assert hw.state == HalState.INACTIVE and np.all(hw.applied == 0.0)
    hw.deactivate()                                               # idempotent
    hw.close()
    hw.close()
    assert hw.state == HalState.FINALIZED
    assert hw.read(0, zs) == HAL_NOT_ACTIVE and hw.write(0, np.ones(4)) == HAL_NOT_ACTIVE


def test_reading_is_the_quantised_ik_of_the_plant_pose(quiet_cfg):
    hw = active(quiet_cfg)
    cpm = quiet_cfg.plant.encoders.counts_per_metre[0]
    zs = np.zeros(4)
    f = hold_forces()
    for k in range(40):
        hw.write(k * NS, f)
        assert hw.read((k + 1) * NS, zs) == HAL_OK
        true = inverse_kinematics_checked(hw.model, hw.plant_pose)
        assert np.max(np.abs(zs - true)) <= 0.5 / cpm + 1e-15
        np.testing.assert_allclose(zs * cpm, np.round(zs * cpm), atol=1e-6)


def test_write_integrates_exactly_one_period_like_the_plant_kernel(quiet_cfg):
    """Twin: the backend's plant equals direct plant_step calls with the same held forces."""
    hw = active(quiet_cfg)
    pa = build_plant_arrays(quiet_cfg)
    ps = pa.pstate0.copy()
    ws = np.zeros(L.WS_SIZE)
    rng = np.random.default_rng(11)
    for k in range(30):
        f = rng.uniform(-500, 500, size=4)
        hw.write(123456789 + k * 7, f)                     # lockstep: t_ns is ignored
        assert plant_step(pa.model, pa.plant, ps, f, (k + 1) * DT, ws) == L.ST_OK
        np.testing.assert_array_equal(hw.pstate, ps)
    assert hw.plant_time == pytest.approx(30 * DT, abs=1e-12)


def test_write_through_the_bound_entry_matches_the_plant_for_any_forces_array(quiet_cfg):
    """The loop's one forces array (refilled in place), a second one, and a strided view (a
    type the bound compiled entry was not made for: the dispatcher's path) give the plant
    kernel's result, bit for bit."""
    hw = active(quiet_cfg)
    pa = build_plant_arrays(quiet_cfg)
    ps = pa.pstate0.copy()
    ws = np.zeros(L.WS_SIZE)
    rng = np.random.default_rng(12)
    fw, other, wide = np.zeros(4), np.zeros(4), np.zeros(8)
    for k in range(24):
        f = rng.uniform(-500, 500, size=4)
        arr = (fw, fw, other, wide[::2])[k % 4]
        arr[:] = f
        hw.write(0, arr)
        assert plant_step(pa.model, pa.plant, ps, f, (k + 1) * DT, ws) == L.ST_OK
        np.testing.assert_array_equal(hw.pstate, ps)
        np.testing.assert_array_equal(hw.applied, f)


def test_realtime_pacing_integrates_skipped_cycles_with_forces_held(quiet_cfg):
    hw = active(quiet_cfg, pacing="realtime")
    pa = build_plant_arrays(quiet_cfg)
    ps, ws = pa.pstate0.copy(), np.zeros(L.WS_SIZE)
    f = hold_forces()
    t0 = 10**12
    for k, t_end_cycles in ((0, 1), (1, 2), (4, 5), (5, 6)):      # cycles 2, 3 skipped
        hw.write(t0 + k * NS, f)
        plant_step(pa.model, pa.plant, ps, f, t_end_cycles * DT, ws)
        assert hw.plant_time == pytest.approx(t_end_cycles * DT, abs=1e-12)
        np.testing.assert_array_equal(hw.pstate, ps)


def test_realtime_read_after_skipped_cycles_is_as_old_as_the_gap(quiet_cfg):
    """After the loop skipped cycles, the reading describes the plant at the loop's time, so
    the controller's dt (the gap) and the motion seen in the reading cover the same span."""
    hw = active(quiet_cfg, pacing="realtime")
    pa = build_plant_arrays(quiet_cfg)
    ps, ws = pa.pstate0.copy(), np.zeros(L.WS_SIZE)
    f = hold_forces() + np.array([40.0, -40.0, 0.0, 25.0])   # not in equilibrium: it moves
    zs, twin = np.zeros(4), np.zeros(4)
    t0 = 10**12
    hw.read(t0, zs)
    hw.write(t0, f)                                          # plant -> 1 period
    plant_step(pa.model, pa.plant, ps, f, 1 * DT, ws)
    assert hw.read(t0 + 17 * NS, zs) == 0                    # 16 grid cycles skipped
    plant_step(pa.model, pa.plant, ps, f, 17 * DT, ws)       # the machine went on moving
    assert hw.plant_time == pytest.approx(17 * DT, abs=1e-12)
    np.testing.assert_array_equal(hw.pstate, ps)
    inverse_kinematics(pa.model, ps[L.PS_Q:L.PS_Q + 3], twin)
    np.testing.assert_allclose(zs, twin, atol=2.0 / pa.plant[L.PL_CPM])   # quiet: quantisation only
    hw.write(t0 + 17 * NS, f)                                # and one period on from there
    assert hw.plant_time == pytest.approx(18 * DT, abs=1e-12)


def test_measurement_delay_is_a_shift_of_the_undelayed_readings():
    cfg = load_default()                                   # with noise: same seed, same draws
    a, b = active(cfg), active(cfg, delay_cycles=3)
    assert b.measurement_delay_cycles == 3
    rng = np.random.default_rng(12)
    ra, rb = [], []
    za, zb = np.zeros(4), np.zeros(4)
    for k in range(25):
        f = rng.uniform(0, 400, size=4)
        a.read(k * NS, za)
        b.read(k * NS, zb)
        ra.append(za.copy())
        rb.append(zb.copy())
        a.write(k * NS, f)
        b.write(k * NS, f)
    np.testing.assert_array_equal(np.array(rb[3:]), np.array(ra[:-3]))
    np.testing.assert_array_equal(rb[0], rb[3])            # the pipe starts full of reading 0


def test_seed_reproduces_and_changes_the_noise():
    cfg = load_default()
    z = []
    for seed in (1, 1, 2):
        hw = active(load_default([f"plant.encoders.seed={seed}"]) if seed != 1 else cfg)
        out = np.zeros((20, 4))
        for k in range(20):
            hw.write(k * NS, np.full(4, 100.0))
            hw.read(k * NS, out[k])
        z.append(out)
    np.testing.assert_array_equal(z[0], z[1])
    assert np.any(z[0] != z[2])


def test_saturation_clips_to_the_plant_limits(quiet_cfg):
    hw = active(quiet_cfg)
    lim = np.asarray(quiet_cfg.plant.force_saturation)
    f = np.array([1e5, -1e5, 0.5 * lim[2], -2 * lim[3]])
    assert hw.write(0, f) == HAL_CLIPPED          # reported, not a fault: nothing latched
    np.testing.assert_array_equal(hw.applied, [lim[0], -lim[1], 0.5 * lim[2], -lim[3]])
    assert hw.state == HalState.ACTIVE and hw.error is None
    assert hw.write(0, 0.5 * lim) == HAL_OK
    out = np.zeros(4)
    assert saturate_forces(hw.plant, f, out) == L.ST_FORCE_SATURATED


def test_nonfinite_force_latches_bad_value_and_zero_output(quiet_cfg):
    hw = active(quiet_cfg)
    st = hw.write(0, np.array([1.0, np.nan, 1.0, 1.0]))
    assert st & HAL_BAD_VALUE and hw.state == HalState.ERROR
    np.testing.assert_array_equal(hw.applied, 0.0)
    assert "non-finite" in hw.error
    assert hw.write(NS, np.full(4, 100.0)) & HAL_BAD_VALUE       # still refused, zero applied
    np.testing.assert_array_equal(hw.applied, 0.0)
    hw.deactivate()
    assert hw.state == HalState.INACTIVE


def test_plant_leaving_the_workspace_is_a_latched_device_error(quiet_cfg):
    hw = active(quiet_cfg)
    st = HAL_OK
    for k in range(400):                                   # 3 kN up on every slider: far out
        st |= hw.write(k * NS, np.array([3000.0, 3000.0, 3000.0, 3000.0]))
        if st:
            break
    assert st & HAL_DEVICE_ERROR and hw.state == HalState.ERROR
    t = hw.plant_time
    hw.write(0, np.zeros(4))
    assert hw.plant_time > t                               # the clock goes on


def run_faulted(cfg, faults, n=12):
    hw = active(cfg, faults=faults)
    twin = active(cfg)
    zs, zt = np.zeros(4), np.zeros(4)
    out = []
    for k in range(n):
        st = hw.read(k * NS, zs)
        twin.read(k * NS, zt)
        out.append((st, zs.copy(), zt.copy()))
        hw.write(k * NS, np.full(4, 150.0))
        twin.write(k * NS, np.full(4, 150.0))
    return hw, out


def test_encoder_jump_and_nan_from_cycle_k(quiet_cfg):
    _, out = run_faulted(quiet_cfg, SimFaults(jump_slider=2, jump_cycle=5, jump_m=2e-3))
    for k, (st, z, zt) in enumerate(out):
        assert st == HAL_OK
        expect = zt.copy()
        if k >= 5:
            expect[1] += 2e-3
        np.testing.assert_array_equal(z, expect)
    _, out = run_faulted(quiet_cfg, SimFaults(nan_slider=4, nan_cycle=3))
    assert [bool(np.isnan(z[3])) for _, z, _ in out] == [k >= 3 for k in range(12)]
    assert all(st == HAL_OK for st, _, _ in out)           # passed through unflagged


def test_injected_hal_fault_latches_error(quiet_cfg):
    hw, out = run_faulted(quiet_cfg, SimFaults(hal_fault_cycle=4, hal_fault_status=HAL_IO_ERROR))
    assert [st for st, _, _ in out[:4]] == [HAL_OK] * 4
    assert all(st & HAL_IO_ERROR for st, _, _ in out[4:])
    assert hw.state == HalState.ERROR and "cycle 4" in hw.error
    np.testing.assert_array_equal(hw.applied, 0.0)


def test_injected_stale_reads_repeat_the_previous_reading(quiet_cfg):
    _, out = run_faulted(quiet_cfg, SimFaults(stale_cycle=3, stale_cycles=4))
    sts = [st for st, _, _ in out]
    assert sts == [HAL_OK] * 3 + [HAL_STALE] * 4 + [HAL_OK] * 5
    for k in range(3, 7):
        np.testing.assert_array_equal(out[k][1], out[2][1])


def test_from_config_pacing_follows_the_loop_mode_unless_set():
    assert SimHardware.from_config(load_default()).pacing == "lockstep"
    assert SimHardware.from_config(load_default(["loop.mode=realtime"])).pacing == "realtime"
    hw = SimHardware.from_config(load_default(["loop.mode=realtime", "hal.sim.pacing=lockstep",
                                               "hal.sim.delay_cycles=2"]))
    assert hw.pacing == "lockstep" and hw.delay_cycles == 2 and hw.period_s == pytest.approx(DT)


def test_bad_arguments_raise_naming_the_argument(quiet_cfg):
    pa = build_plant_arrays(quiet_cfg)
    for kw, match in (({"period_s": 0.0}, "period_s = 0.0"), ({"delay_cycles": 11}, "delay_cycles"),
                      ({"pacing": "warp"}, "pacing = 'warp'")):
        args = {"period_s": DT, **kw}
        with pytest.raises(ValueError, match=match):
            SimHardware(pa.model, pa.plant, pa.pstate0, 1, **args)
    with pytest.raises(ValueError, match="model shape"):
        SimHardware(pa.model[:5], pa.plant, pa.pstate0, 1, period_s=DT)
    with pytest.raises(ValueError, match="jump_slider = 5"):
        SimFaults(jump_slider=5)
    with pytest.raises(ValueError, match="hal_fault_status"):
        SimFaults(hal_fault_status=HAL_STALE)
    outside = pa.pstate0.copy()
    outside[L.PS_Q] = 0.2                                  # |y| < 0.153 m is the workspace
    with pytest.raises(HalError, match="initial_pose"):
        SimHardware(pa.model, pa.plant, outside, 1, period_s=DT).configure()
