"""Offline closed loop on the paper's circle (no wall clock): tracking figures, force limits,
baselines, the raw start of the paper, determinism, no per-cycle allocation, `rtctl compare`.

Transient window: figures are taken for t >= lead-in + 0.5 s (the lead-in is planned at
activation from the measured start pose, ~0.33 s for the default circle), errors on the true
plant pose.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rtctl.model import layout as L
from rtctl.cli.main import main
from rtctl.analysis.compare import CONTROLLERS, compare, comparison_table
from rtctl.config.build import build_core_arrays, build_plant_arrays
from rtctl.config.loader import load_config, load_default
from rtctl.analysis.simulate import closed_loop, simulate, simulate_config

ROOT = Path(__file__).resolve().parents[1]
DURATION = 2.5
EY_MAX, EZ_MAX = 0.5e-3, 0.8e-3          # the paper's figures [m]


@pytest.fixture(scope="module")
def disturbed():
    return load_config(ROOT / "config" / "disturbed.yaml")


def _assert_tracks(res, what):
    m = res.metrics
    assert m.first_fault is None, f"{what}: {m.first_fault}"
    assert m.cycles == round(DURATION / res.dt)
    assert m.transient_s == pytest.approx(res.lead_time + 0.5)
    assert m.max_abs_ey < EY_MAX, f"{what}: max |e_y| = {m.max_abs_ey * 1e3:.3f} mm"
    assert m.max_abs_ez < EZ_MAX, f"{what}: max |e_z| = {m.max_abs_ez * 1e3:.3f} mm"


def test_disturbed_config_is_the_specified_case(disturbed):
    """+20 % masses, tau_d = [5 sin 2 pi t, 5 cos 2 pi t, 0.5 sin 4 pi t], slider friction."""
    p = disturbed.plant
    assert p.mass_scale == 1.2
    t = np.linspace(0, 1, 7)
    d = p.disturbance
    tau_d = [a * np.sin(2 * np.pi * f * t + ph) + b for a, f, ph, b in
             zip(d.amplitude, d.frequency, d.phase, d.bias)]
    np.testing.assert_allclose(tau_d, [5 * np.sin(2 * np.pi * t), 5 * np.cos(2 * np.pi * t),
                                       0.5 * np.sin(4 * np.pi * t)], atol=1e-12)
    fr = p.drive_train.friction
    assert min(fr.viscous) > 0 and min(fr.coulomb) > 0


@pytest.mark.parametrize("law", ["printed", "reaching"])
def test_adaptive_smc_nominal(law):
    cfg = load_default([f"controller.law={law}"])
    assert cfg.loop.rate_hz == 2000.0 and cfg.trajectory.lead_in.enabled
    _assert_tracks(simulate_config(cfg, DURATION), f"nominal, {law} law")


@pytest.mark.parametrize("law", ["printed", "reaching"])
def test_adaptive_smc_with_mass_error_disturbance_and_friction(disturbed, law):
    # the paper's ideal actuators: the rotors' 64 kg per slider slow the adaptation (tau_hat_z
    # reaches 131 N of the 154 N by the end of the run with the default drive train)
    ideal = [f"{w}.drive_train.{k}" for w in ("machine", "plant") for k in (
        "rotor_inertia=[0, 0, 0, 0]", "screw_efficiency=[1, 1, 1, 1]",
        "amplifier_bandwidth_hz=[.inf, .inf, .inf, .inf]")]
    cfg = load_config(disturbed.source, [f"controller.law={law}"] + ideal)
    res = simulate_config(cfg, DURATION)
    _assert_tracks(res, f"disturbed, {law} law")
    # tau_hat estimates tau_d (M qdd + C qd + G = tau - tau_d): on Z, the extra weight of the
    # +20 % masses. With (35) it adapts in ~0.2 s; with the reaching form, whose stiff loop
    # leaves little s to adapt on, it moves the same way but slowly (derivation below)
    extra_weight = 0.2 * 9.81 * (8.103 + 11.815 * 2 + 16.401 + 10.875 * 2 + 8.525)
    last = res.t > DURATION - 1.0
    mean_z = np.mean(res.out[last, L.SIG_TAUHAT + 1])
    if law == "printed":
        assert mean_z == pytest.approx(extra_weight, rel=0.1)
    else:
        assert mean_z == pytest.approx(_reaching_adaptation(cfg, extra_weight, res.t[last]),
                                       rel=0.15)


def _reaching_adaptation(cfg, weight, t):
    """The mean of tau_hat_z over the times ``t`` predicted for the reaching form.

    On Z the reaching form leaves ``M_zz A_zz^-1 (s_dot + k s) = weight - tau_hat_z`` (the
    controller's nominal model; the circle's accelerations and the 1 Hz disturbance average
    out over the 1 s window of whole revolutions). Its reaching rate k = 400 1/s settles ``s``
    within ms, so ``s_z = A_zz (weight - tau_hat_z) / (M_zz k)`` and the adaptation
    ``tau_hat_dot = gamma A_zz s_z`` is a first-order lag,
    ``tau_hat_z = weight (1 - exp(-lambda t))`` with ``lambda = gamma <A_zz^2> / (M_zz k)``.
    ``A_zz = 1 + Gamma_z cos^2(alpha)`` on the circle, whose mean square over a revolution is
    ``1 + Gamma + 3/8 Gamma^2``; tau_hat starts at 0 at t = 0 (it adapts during the lead-in).
    The switching term, neglected, lowers s a little: the simulation gives 0.95 of this.
    Dropping A_zz from the adaptation (0.83) or doubling its rate (1.9) leaves the 15 % band.
    """
    from rtctl.model.dynamics import mass_matrix_checked
    g = cfg.controller.gains
    m_zz = mass_matrix_checked(build_core_arrays(cfg).model, np.zeros(3))[1, 1]
    gam = float(g.Gamma[1])
    lam = float(g.gamma[1]) * (1.0 + gam + 0.375 * gam * gam) / (m_zz * float(g.k[1]))
    return float(np.mean(weight * (1.0 - np.exp(-lam * t))))


def test_forces_stay_within_limits_with_the_lead_in(disturbed):
    cfg = load_config(disturbed.source)
    res = simulate_config(cfg, DURATION)
    F = res.forces
    assert np.all(F <= np.array(cfg.allocation.force_max)) and np.all(F >= cfg.allocation.force_min)
    assert not np.any(res.status & L.ST_FORCE_LIMIT)
    # tight bounds: the allocation holds them (saturated / least-error), nothing trips. On z
    # sliders 1-3 give at most 3 eta b; the +20 % plant's weight takes 1.2 x 769 = 923 N and
    # its M_zz is 1.2 x 271.5 = 326 kg with the rotors (docs/model.md section 8). b = 450 N
    # (enough before the rotors and eta) leaves 292 N: 0.9 m/s^2, below the target's ~2.6
    # m/s^2, and the following error trips during the lead-in. b = 650 N leaves 832 N:
    # 2.55 m/s^2, the target's peak, so the bounds are met (saturated) yet followed.
    b = 650.0
    tight = load_config(disturbed.source, [f"allocation.force_max=[{b}, {b}, {b}, {b}]",
                                           f"allocation.force_min=[-{b}, -{b}, -{b}, -{b}]"])
    res = simulate_config(tight, DURATION)
    assert np.abs(res.forces).max() <= b + 1e-9
    assert np.any(res.status & (L.ST_FORCE_SATURATED | L.ST_ALLOC_INFEASIBLE))
    assert res.metrics.first_fault is None
    # without the lead-in (the paper's raw start) the same limits are broken at once
    raw = load_config(ROOT / "config" / "paper_raw_start.yaml",
                      ["supervisor.force_trip=[3500, 3500, 3500, 3500]"])
    res = simulate_config(raw, 0.2)
    assert res.metrics.peak_force.max() > 3500.0
    first = res.metrics.first_fault
    assert first["names"] == ["force_limit"] and first["cycle"] == 0


@pytest.mark.parametrize("case", ["nominal", "disturbed"])
def test_baselines_run_on_the_same_cases(disturbed, case):
    cfg = load_default() if case == "nominal" else disturbed
    for name in ("smc", "pd_gravity", "computed_torque"):
        res = simulate_config(cfg, DURATION, controller=name)
        assert res.metrics.cycles == round(DURATION / res.dt), name
        assert np.all(np.isfinite(res.out)) and np.all(np.isfinite(res.q_true)), name
        assert not np.any(res.status & (L.ST_NONFINITE | L.ST_BAD_INPUT)), name
        m = res.metrics
        assert all(math.isfinite(v) for v in (m.max_abs_ey, m.max_abs_ez, m.rms_ec)), name


def test_paper_raw_start_printed_law_is_slow_reaching_form_is_fast():
    """Errata section 5: with (35) the error decays with M / (k A) ~ 0.25 s (not the claimed
    0.07 s); the reaching form converges within 0.07 s at the price of ~0.5 MN."""
    path = ROOT / "config" / "paper_raw_start.yaml"
    printed = simulate_config(load_config(path), 1.5).metrics
    reaching = simulate_config(load_config(path, ["controller.law=reaching"]), 1.5).metrics
    assert printed.t_converge > 0.5
    assert 8.0e3 < printed.peak_force.max() < 9.0e3          # errata: 8.4 kN
    assert reaching.t_converge < 0.07
    assert 3.0e5 < reaching.peak_force.max() < 8.0e5          # errata: ~0.5 MN


def test_runs_are_deterministic_and_the_seed_matters(default_config):
    a = simulate_config(default_config, 0.3)
    b = simulate_config(default_config, 0.3)
    np.testing.assert_array_equal(a.out, b.out)
    c = simulate_config(load_default(["plant.encoders.seed=2"]), 0.3)
    assert not np.array_equal(a.out[:, L.SIG_Q], c.out[:, L.SIG_Q])


def test_measurement_delay_is_applied(default_config):
    """One cycle of delay: the controller sees the reading of the previous cycle."""
    arrays, plant = build_core_arrays(default_config), build_plant_arrays(default_config)
    d0 = simulate(arrays, plant, 0.05, delay_cycles=0)
    d1 = simulate(arrays, plant, 0.05, delay_cycles=1)
    np.testing.assert_allclose(d1.out[1:6, L.SIG_Q:L.SIG_Q + 3], d1.q_true[0:5, 0:3], atol=1e-6)
    np.testing.assert_allclose(d0.out[1:6, L.SIG_Q:L.SIG_Q + 3], d0.q_true[1:6, 0:3], atol=1e-6)
    with pytest.raises(ValueError, match="delay_cycles"):
        simulate(arrays, plant, 0.05, delay_cycles=11)
    with pytest.raises(ValueError, match="duration_s"):
        simulate(arrays, plant, 0.0)


def test_no_allocation_per_cycle(default_config):
    """NRT allocations of one closed_loop call do not grow with the number of cycles."""
    nrt = pytest.importorskip("numba.core.runtime._nrt_python")
    if not hasattr(nrt, "memsys_enable_stats"):
        pytest.skip("this numba cannot switch allocation statistics on at run time")
    from rtctl.control.core import Core
    from sim_hal.plant import rng_seed
    arrays, plant = build_core_arrays(default_config), build_plant_arrays(default_config)

    def allocations(n):
        core = Core(arrays)
        core.activate(np.zeros(3), 0.0)
        pm, pl, ps = (np.array(plant.model), np.array(plant.plant), np.array(plant.pstate0))
        rec = (np.zeros((n, L.OUT_SIZE)), np.zeros(n, dtype=np.int64), np.zeros((n, 6)))
        args = (core.params, core.opts, pm, pl, core.cstate, ps, rng_seed(1), np.zeros((1, 4)),
                core.dt, 0, 0, core.ws, np.zeros(L.WS_SIZE), core.inp, core.out) + rec
        closed_loop(*args)                      # compiled and warm
        nrt.memsys_enable_stats()
        try:
            before = nrt.memsys_get_stats_alloc()
            assert closed_loop(*args) == n
            return nrt.memsys_get_stats_alloc() - before
        finally:
            nrt.memsys_disable_stats()
    assert allocations(10) == allocations(400)


def test_compare_table_and_cli(tmp_path, capsys):
    cfg = load_default()
    results = compare(cfg, ["asmc", "pd_gravity"], 0.6)
    table = comparison_table(results)
    assert "asmc" in table and "pd_gravity" in table and "chatter" in table
    with pytest.raises(ValueError, match="controllers entry"):
        compare(cfg, ["lqr"], 0.1)
    png = tmp_path / "cmp.png"
    assert main(["compare", "--duration", "0.4", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in CONTROLLERS) and png.stat().st_size > 10_000
    assert main(["compare", "--controllers", "asmc,nope", "--duration", "0.1"]) == 2
    assert main(["compare", "--duration", "-1"]) == 2
