"""rtctl tune: candidate generation, the gain check over the uncertainty set, scoring, the
choice, and the command (overlay written only when a candidate passed, and it loads)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from rtctl.model import layout as L
from rtctl.cli.main import main
from rtctl.config.loader import load_config
from rtctl.analysis.gaincheck import check_gains
from rtctl.analysis.simulate import simulate_config
from rtctl.analysis.tuning import robust
from rtctl.analysis.tuning.search import Evaluation, choose, evaluate, make_setup
from rtctl.analysis.tuning.space import round_sig, search_space

REPO = Path(__file__).resolve().parents[1]
BASE = [str(REPO / "config" / "default.yaml"), str(REPO / "config" / "umac.yaml")]
ONE_POSE = "gain_check.poses=[[0.0, 0.0, 0.0]]"
# a small problem: one pose, the mass range and Coulomb friction, short runs
ROTOR = "tune.uncertainty.rotor_inertia=[0.000163, 0.000163]"
AMP = "tune.uncertainty.amplifier_bandwidth=[900, 900]"
TINY = [ONE_POSE, ROTOR, AMP, "tune.duration_s=1.2", "tune.uncertainty.viscous=[0, 0]",
        "tune.search.points=2", "tune.search.refine_steps=0",
        "tune.search.Lambda=[10, 60]", "tune.search.k_reaching=[40, 50]"]


@pytest.fixture(scope="module")
def tiny_cfg():
    return load_config(BASE, TINY)


# ----------------------------------------------------------------------------- candidates
def test_grid_is_log_spaced_rounded_and_keeps_the_axis_ratios():
    cfg = load_config(BASE, ["tune.search.Lambda=[10, 1000]", "tune.search.k_reaching=[5, 500]",
                             "tune.search.points=3", "controller.gains.Lambda=[60, 60, 30]"])
    space = search_space(cfg)
    assert [d.gain for d in space.dims] == ["Lambda", "k"]
    assert space.dims[1].key == "tune.search.k_reaching"        # the reaching law's k range
    assert space.dims[0].grid() == [10.0, 100.0, 1000.0]
    assert space.dims[1].grid() == [5.0, 50.0, 500.0]
    assert len(space.grid()) == 9 and (10.0, 500.0) in space.grid()
    assert space.configured == (60.0, 40.0)
    assert space.gains((100.0, 50.0)) == {"Lambda": [100.0, 100.0, 50.0], "k": [50.0, 50.0, 50.0]}
    assert round_sig(21.544) == 21.5 and round_sig(0.0012345) == 0.00123


def test_refinement_neighbours_halve_the_step_and_stay_inside_the_ranges():
    cfg = load_config(BASE, ["tune.search.Lambda=[10, 1000]", "tune.search.k_reaching=[5, 500]",
                             "tune.search.points=3"])
    space = search_space(cfg)
    inner = space.neighbours((100.0, 50.0), 1)         # log step ln 10, halved: x / sqrt(10)
    assert len(inner) == 8 and (100.0, 50.0) not in inner
    assert {p[0] for p in inner} == {31.6, 100.0, 316.0}
    assert {p[1] for p in inner} == {15.8, 50.0, 158.0}
    edge = space.neighbours((1000.0, 5.0), 2)           # clipped at the corner, no duplicates
    assert len(edge) == 3 and len(set(edge)) == 3
    assert all(10 <= a <= 1000 and 5 <= b <= 500 for a, b in edge)


def test_printed_law_searches_k_printed_and_gamma_only_when_asked():
    cfg = load_config(BASE, ["controller.law=printed", "tune.search.gamma_points=2"])
    space = search_space(cfg)
    assert [d.key for d in space.dims] == ["tune.search.Lambda", "tune.search.k_printed",
                                          "tune.search.gamma"]
    assert space.dims[2].ratio == (1.0, 1.0, 0.01)       # gamma [2000, 2000, 20]


@pytest.mark.parametrize("sets, named", [
    (["controller.type=pd_gravity"], "controller.type = 'pd_gravity'"),
    (["tune.search.Lambda=[100, 10]"], "tune.search.Lambda = [100, 10]"),
])
def test_bad_search_settings_name_the_key(sets, named):
    with pytest.raises(ValueError, match=named.replace("[", r"\[").replace("]", r"\]")):
        search_space(load_config(BASE, sets))


def test_corners_of_the_uncertainty_set():
    cfg = load_config(BASE, ["tune.uncertainty.mass_scale=[0.7, 1.3]", ROTOR, AMP,
                             "tune.uncertainty.viscous=[0, 20]",
                             "tune.uncertainty.coulomb=[5, 5]"])
    sim = robust.corner_patches(cfg)
    assert len(sim) == 4                                   # equal ends give one value
    assert {"plant": {"mass_scale": 1.3, "drive_train": {
        "rotor_inertia": [1.63e-4] * 4, "amplifier_bandwidth_hz": [900.0] * 4,
        "friction": {"viscous": [20.0] * 4, "coulomb": [5.0] * 4}}}} in sim
    check = robust.corner_values(cfg, for_check=True)      # Coulomb stays out of the check
    assert [(v["mass_scale"], v["viscous"]) for v in check] == [(0.7, 0.0), (0.7, 20.0),
                                                                (1.3, 0.0), (1.3, 20.0)]
    assert all("coulomb" not in v and v["rotor_inertia"] == 1.63e-4 for v in check)
    default = load_config(BASE)
    assert len(robust.corner_values(default)) == 32                # the default set: 2^5
    assert {v["amplifier_bandwidth"] for v in robust.corner_values(default)} == {600.0, 900.0}
    assert len(robust.corner_values(default, for_check=True)) == 16


# ----------------------------------------------------------------------------- gain check
def test_check_at_the_nominal_plant_equals_the_product_gain_check():
    cfg = load_config(BASE, [ONE_POSE, "tune.uncertainty.mass_scale=[1, 1]", ROTOR, AMP,
                             "tune.uncertainty.viscous=[0, 0]", "tune.margin.extra_delay_cycles=0",
                             "tune.margin.max_spectral_radius=0.999"])
    verdict = robust.robust_check(cfg, 250.0, 1)
    report = check_gains(cfg, 1, 250.0)
    assert verdict.ok and report.ok
    assert verdict.radius_fast == pytest.approx(report.radius, abs=1e-9)


def test_the_amplifier_lag_of_the_check_is_the_corner_plants():
    """A machine modelled with ideal amplifiers, a plant with 600 Hz ones: the check over that
    corner equals the product's check of a machine whose amplifiers lag at 600 Hz (the
    controller does not use the bandwidth; the lag states must follow the plant). Lambda =
    400, k = 200 at 1 kHz, delay 1: stable with ideal amplifiers, not with the lag."""
    sets = [ONE_POSE, "tune.uncertainty.mass_scale=[1, 1]", ROTOR,
            "tune.uncertainty.viscous=[0, 0]", "tune.margin.extra_delay_cycles=0",
            "tune.margin.max_spectral_radius=0.999",
            "controller.gains.Lambda=[400, 400, 400]", "controller.gains.k=[200, 200, 200]"]
    inf4, bw4 = "[.inf, .inf, .inf, .inf]", "[600, 600, 600, 600]"
    ideal = load_config(BASE, sets + [f"machine.drive_train.amplifier_bandwidth_hz={inf4}",
                                      "tune.uncertainty.amplifier_bandwidth=[600, 600]"])
    slow = load_config(BASE, sets + [f"machine.drive_train.amplifier_bandwidth_hz={bw4}",
                                     f"plant.drive_train.amplifier_bandwidth_hz={bw4}"])
    verdict, report = robust.robust_check(ideal, 1000.0, 1), check_gains(slow, 1, 1000.0)
    assert verdict.radius_fast == pytest.approx(report.radius, abs=1e-9)
    assert not verdict.ok and "amp 600 Hz" in verdict.failed
    assert check_gains(ideal, 1, 1000.0).ok                 # the same gains, no lag: stable


def test_the_check_takes_the_plants_drive_train_but_not_its_constant_offset():
    """config/drive_train.yaml's plant: its screw efficiency and the legs' rotation enter the
    check's plant; its force offset (a constant, no linear term) is the machine's."""
    cfg = load_config(BASE + [str(REPO / "config" / "drive_train.yaml")], [ONE_POSE])
    lm = robust.perturbed_loop(cfg, cfg)
    assert list(lm.plant[L.PL_ETA:L.PL_ETA + 4]) == [0.85] * 4
    assert list(lm.plant[L.PL_AMP_BW:L.PL_AMP_BW + 4]) == [600.0] * 4 and lm.lag
    assert list(lm.plant[L.PL_FOFF:L.PL_FOFF + 4]) == [0.0] * 4
    assert lm.model[L.MODEL_LEG_ROT] == 1.0
    assert lm.model[L.MODEL_MR1] == pytest.approx(1.956e-4 * (2 * math.pi / 0.01) ** 2)


def test_check_rejects_gains_that_only_the_nominal_plant_holds():
    """Lambda = 60, k = 40 at 250 Hz, delay 1 pass the product's check (nominal plant) at
    delays 1 and 2, and every corner at delay 1, but not the lighter plants (30 % less
    rigid-body mass, or the rotor without brake) with the second cycle of delay."""
    sets = [ONE_POSE, AMP, "tune.uncertainty.viscous=[0, 0]",
            "tune.margin.max_spectral_radius=0.999"]
    assert check_gains(load_config(BASE, sets), 1, 250.0).ok
    assert check_gains(load_config(BASE, sets), 2, 250.0).ok
    light = sets + ["tune.uncertainty.mass_scale=[0.7, 0.7]"]
    assert robust.robust_check(load_config(BASE, light + [ROTOR,
                                                          "tune.margin.extra_delay_cycles=0"]),
                               250.0, 1).ok
    late = robust.robust_check(load_config(BASE, light + [ROTOR]), 250.0, 1)
    assert not late.ok and "mass x0.7" in late.failed and "delay 2" in late.failed
    rotor = robust.robust_check(load_config(BASE, sets + ["tune.uncertainty.mass_scale=[1, 1]"]),
                                250.0, 1)
    assert not rotor.ok and "rotor 0.000143" in rotor.failed and "delay 2" in rotor.failed


# ----------------------------------------------------------------------------- scoring, choice
def _ev(point, passed=True, err=1e-3, force=100.0, fault=""):
    e = Evaluation(point, {}, "grid", passed, 0.9, 0.09, "" if passed else "x",
                   err if passed and not fault else math.inf, "", force, fault)
    return e


def test_choice_is_the_lowest_worst_error_among_the_qualified():
    evs = [_ev((1,), err=3e-4), _ev((2,), err=2e-4, force=500.0), _ev((3,), err=2e-4, force=400.0),
           _ev((4,), passed=False), _ev((5,), fault="force_limit at 1 s")]
    assert choose(evs).point == (3,)                      # tie on the error: lower peak force
    assert choose([_ev((4,), passed=False), _ev((5,), fault="trip")]) is None
    assert choose([]) is None


def test_score_is_the_worst_corner_of_the_closed_loop(tiny_cfg):
    setup = make_setup(tiny_cfg, 250.0, 1)
    gains = {"Lambda": [10.0] * 3, "k": [50.0] * 3}
    ev = evaluate(setup, (10.0, 50.0), gains)
    assert ev.passed and ev.qualified and len(ev.per_plant) == 4
    errs = [e for _, e, _ in ev.per_plant]
    assert ev.worst_error == max(errs) and min(errs) < ev.worst_error
    label, err, peak = ev.per_plant[0]                     # the same run as rtctl compare's
    cfg = setup.config(gains, {"plant": {"mass_scale": 0.7, "drive_train": {
        "rotor_inertia": [1.63e-4] * 4, "amplifier_bandwidth_hz": [900.0] * 4,
        "friction": {"viscous": [0.0] * 4, "coulomb": [0.0] * 4}}}})
    m = simulate_config(cfg, 1.2, record=False).metrics
    assert label == "mass x0.7, rotor 0.000163, amp 900 Hz, visc 0, coul 0"
    assert err == max(m.max_abs_ey, m.max_abs_ez) and peak == float(m.peak_force.max())


# ----------------------------------------------------------------------------- the command
def test_tune_writes_gains_that_pass_and_load_as_an_overlay(tmp_path, capsys):
    out = tmp_path / "tuned.yaml"
    args = ["tune", "--rate", "250", "--delay", "1", "--out", str(out), "--jobs", "1"]
    for c in BASE:
        args += ["--config", c]
    for s in TINY:
        args += ["--set", s]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "chosen:" in text and "configured" in text and out.exists()
    command = out.read_text().splitlines()[0]               # the header repeats the command
    assert command.startswith("# rtctl tune --config ") and f"--set {TINY[-1]}" in command
    tuned = load_config(BASE + [str(out)], TINY)
    assert tuned.controller.law == "reaching" and tuned.loop.rate_hz == 250.0
    chosen = (tuned.controller.gains.Lambda[0], tuned.controller.gains.k[0])
    assert chosen in search_space(tuned).grid() + [(60.0, 40.0)]
    # the chosen gains pass the product's gain check at that rate and delay ...
    gc_args = ["gain-check", "--rate", "250", "--delay", "1", "--set", ONE_POSE]
    for c in BASE + [str(out)]:
        gc_args += ["--config", c]
    assert main(gc_args) == 0
    # ... and at every corner of the uncertainty set, with the margin
    verdict = robust.robust_check(tuned, 250.0, 1)
    assert verdict.ok and verdict.radius_fast < tuned.tune.margin.max_spectral_radius
    assert verdict.checks == 2 * 2 * 4                     # delays 1, 2 x masses x angles


def test_tune_exits_1_and_writes_nothing_when_no_gain_can_pass(tmp_path, capsys):
    out = tmp_path / "tuned.yaml"
    args = ["tune", "--rate", "20", "--delay", "3", "--out", str(out), "--jobs", "1"]
    for c in BASE:
        args += ["--config", c]
    for s in TINY + ["tune.search.Lambda=[100, 600]", "tune.search.k_reaching=[100, 400]"]:
        args += ["--set", s]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "no candidate passed at 20 Hz with 3 cycle(s) of delay" in err
    assert "nothing written" in err and not out.exists()
    assert not list(tmp_path.iterdir())


def test_tune_rejects_a_bad_rate(capsys):
    assert main(["tune", "--rate", "5", "--jobs", "1"]) == 2
    assert "--rate = 5.0: must be in [10, 20000]" in capsys.readouterr().err
