"""``rtctl commission``: each injected mis-wiring of the emulated machine is found and named
with the key and value that fix it, a correct card passes and writes its overlay, and every
exit (a mismatch, a guard, a signal) leaves the amplifiers off. The card runs in lockstep (its
servo clock advances one loop period per cycle line), so the pushes are deterministic."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from rtctl.cli.main import build_parser, main
from rtctl.bringup.commission import WIRINGS, fit_scale, predicted, response_matrix, rest_wiring
from rtctl.bringup.commission_match import fit_wirings, judge_mapping, push_response, step_travel
from rtctl.config.build import build_core_arrays
from rtctl.config.loader import load_config, load_default
from rtctl.model.kinematics import inverse_kinematics_checked
from sim_hal.emulator import Emulator
from sim_hal.emulator_wiring import parse_wiring

RATE = 250.0
CPM = 13107200.0


@pytest.fixture(scope="module")
def card():
    with Emulator(load_default(), port=0, lockstep_s=1 / RATE) as emu:
        yield emu


def _wire(card, *specs) -> None:
    """The machine's wiring (applied at power-on, as EMU RESET builds the card)."""
    card._wiring = [parse_wiring(s) for s in specs]
    card.reset(1 / RATE)


def _args(card, out, *extra):
    return ["commission", "--hal", "umac", "--set", f"hal.umac.port={card.port}",
            "--set", f"loop.rate_hz={RATE}", "--set", "commission.rest_pose=[0,0,0]",
            "--set", "hal.umac.heartbeat.timeout_servo_cycles=2500",
            # the backend's own reads at configure: a 200 ms deadline (the emulator shares
            # this process; its replies are not what is tested)
            "--set", "hal.umac.exchange_timeout_fraction=50", "--out", str(out), *extra]


# at the rest pose (0, 0, 0), mirror-symmetric about y = 0, a reversed slider 4 and swapped
# sliders 1 and 2 look the same to every reading and push: both fixes are named
BOTH = ("hal.umac.motors.sign[3] = -1", "hal.umac.motors.numbers = [2, 1, 3, 4]")


@pytest.mark.parametrize("spec, key, value", [
    ("sign:2", "hal.umac.motors.sign[1] = -1", None),
    ("sign:4", BOTH, None),
    ("swap:1,2", BOTH, None),
    ("scale:2:1.02", "hal.umac.motors.counts_per_metre[1] = ", CPM * 1.02),
    ("scale:4:0.98", "hal.umac.motors.counts_per_metre[3] = ", CPM * 0.98),
    ("offset:4:0.001", "hal.umac.motors.offset_m[3] = ", 0.001),
])
def test_each_miswiring_is_found_and_named(card, tmp_path, capsys, spec, key, value):
    _wire(card, spec)
    out = tmp_path / "commission.yaml"
    try:
        code = main(_args(card, out))
    finally:
        state = card.state()
        _wire(card)
    err = capsys.readouterr().err
    assert code == 1, err
    assert all(k in err for k in ((key,) if isinstance(key, str) else key)), err
    if value is not None:
        got = float(err.split(key)[1].split()[0])
        assert got == pytest.approx(value, rel=2e-3, abs=2e-5), err
    assert not out.exists()
    assert not any(state["amp_enabled"])


def test_a_correct_card_passes_and_writes_an_overlay_that_composes(card, tmp_path, capsys):
    _wire(card)
    out = tmp_path / "commission.yaml"
    code = main(_args(card, out))
    text = capsys.readouterr()
    assert code == 0, text.err
    assert "| mapping/sign | pass |" in text.out and "| scale | pass |" in text.out
    # the prediction (rotor inertias in M, screw efficiency, amplifier lag) sizes each push
    # as the emulated drive train moves it: the fitted gains are 1 within 1.5 %
    gains = text.out.split("| mapping/sign | pass |")[1].split("gains [")[1].split("]")[0]
    np.testing.assert_allclose([float(g) for g in gains.split(",")], 1.0, atol=0.015)
    assert "| I169 DAC limit | 26214 | 26214 | ok |" in text.out
    assert not any(card.state()["amp_enabled"])
    assert card.state()["enables"] == 32     # 4 amplifiers enabled per push, 2 pushes per motor
    m = load_config([out])["hal"]["umac"]["motors"]
    assert list(m["numbers"]) == [1, 2, 3, 4] and list(m["sign"]) == [1, 1, 1, 1]
    np.testing.assert_allclose(m["offset_m"], 0.0, atol=2e-6)


def test_a_guard_kills_at_once_and_names_the_limit(card, tmp_path, capsys):
    _wire(card)
    out = tmp_path / "commission.yaml"
    # 50 um: the first push (motor 1) moves slider 1 about 0.1 mm
    code = main(_args(card, out, "--set", "commission.travel_m=0.00005"))
    err = capsys.readouterr().err
    assert code == 1 and "farther than commission.travel_m" in err, err
    state = card.state()
    assert not any(state["amp_enabled"]) and state["enables"] == 4     # the first push only
    assert not out.exists()


def test_sigterm_during_a_push_kills_the_motors(card, tmp_path, capsys):
    from rtctl.cli.commission import run
    _wire(card)
    out = tmp_path / "commission.yaml"
    args = build_parser().parse_args(_args(card, out))
    seen = []

    def sleep(seconds):
        seen.append(card.state()["amp_enabled"])
        os.kill(os.getpid(), signal.SIGTERM)       # delivered here: the handler raises

    code = run(args, sleep=sleep)
    assert code == 128 + signal.SIGTERM, capsys.readouterr().err
    assert seen == [[True] * 4]                     # it came with the amplifiers on
    assert not any(card.state()["amp_enabled"]) and not out.exists()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


# --------------------------------------------------------------------------- pure checks
@pytest.fixture(scope="module")
def model():
    return build_core_arrays(load_default()).model


def test_rest_readings_name_a_reversed_slider(model):
    zs = inverse_kinematics_checked(model, [0.01, 0.0, 0.02])
    assert rest_wiring(model, zs, np.zeros(4), 5e-4)[1] is None
    bad = zs.copy()
    bad[0] = -bad[0]
    residual, w = rest_wiring(model, bad, np.zeros(4), 5e-4)
    assert residual > 5e-4 and w.name == "slider 1 reversed"


MOTORS = {"numbers": [1, 2, 3, 4], "sign": [1, 1, 1, 1]}
SIGMA = np.full(4, 4e-8)        # [m] the emulator's reading noise (0.5 counts)


@pytest.fixture(scope="module")
def params():
    return build_core_arrays(load_default()).params


def _judge(pred, observed, sigma=SIGMA):
    return judge_mapping(fit_wirings(pred, observed, sigma, 0.25), MOTORS, 25.0, 0.3)


def test_step_travel_is_the_double_integral_of_the_lagged_step():
    bw, t = 900.0, 0.036
    ts = np.linspace(0.0, t, 200001)
    f = 1.0 - np.exp(-2 * np.pi * bw * ts)                # the lag's unit step response
    v = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(ts))])
    x = float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(ts)))
    assert step_travel(bw, t) == pytest.approx(x, rel=1e-8)
    assert step_travel(np.inf, t) == 0.5 * t * t
    assert step_travel(1e9, t) == pytest.approx(0.5 * t * t, rel=1e-6)


def test_the_prediction_carries_the_drive_train(params):
    """Column c is P[:, c] eta_c d_c s_c(T): the efficiency and the lag scale each push, the
    rotors are in P (without them the sliders would move 1.9 to 3.4 times farther)."""
    from rtctl.model import layout as L
    pose, d, t = [0.0, 0.0, 0.0], np.array([30.0, 30.0, 30.0, 30.0]), 0.036
    pred = push_response(params, pose, d, t)
    p = response_matrix(params[L.OFF_MODEL:L.OFF_MODEL + L.MODEL_SIZE], pose)
    np.testing.assert_allclose(pred, p * 0.9 * 30.0 * step_travel(900.0, t), rtol=1e-12)
    bare = params.copy()
    bare[L.OFF_MODEL + L.MODEL_MR1:L.OFF_MODEL + L.MODEL_MR1 + 4] = 0.0
    ratio = np.diag(push_response(bare, pose, d, t)) / np.diag(pred)
    assert np.all(ratio > 1.8), ratio


def test_pushes_name_the_wiring_that_explains_them(params):
    """Off the mirror plane each single change is named alone, from measurements with noise
    and a 10 % error of every push's size; a correct card passes."""
    rng = np.random.default_rng(5)
    pred = push_response(params, [0.01, 0.0, 0.02], np.full(4, 30.0), 0.036)
    for w in WIRINGS:
        observed = predicted(pred, w) * rng.uniform(0.9, 1.1, 4) + rng.normal(size=(4, 4)) * 4e-8
        f = _judge(pred, observed)
        if w.kind == "as configured":
            assert f.ok, f.detail
        else:
            assert not f.ok and w.name in f.detail and f.key, f.detail


def test_a_mirror_image_is_named_with_its_twin(params):
    """At y = 0 the machine is mirror-symmetric: a reversed slider 4 and swapped sliders 1 and
    2 predict the same pushes exactly, and both fixes are named, neither alone."""
    pred = push_response(params, [0.0, 0.0, 0.0], np.full(4, 30.0), 0.036)
    sign4 = next(w for w in WIRINGS if w.name == "slider 4 reversed")
    swap12 = next(w for w in WIRINGS if w.name == "sliders 1 and 2 swapped")
    np.testing.assert_allclose(predicted(pred, sign4), predicted(pred, swap12), rtol=1e-9,
                               atol=1e-15)
    f = _judge(pred, predicted(pred, swap12))
    assert not f.ok and not f.key and all(k in f.detail for k in BOTH), f.detail


def test_a_weak_signal_neither_passes_nor_names_a_wrong_wiring(params):
    """Slider 3's couplings (about 2 % of its own travel) carry its sign. Buried in noise, the
    configured wiring and a reversed slider 3 are not told from their neighbours: no pass, no
    fix named, the message asks for a larger push."""
    pred = push_response(params, [0.0, 0.0, 0.0], np.full(4, 30.0), 0.036)
    rng = np.random.default_rng(7)
    loud = np.full(4, 2e-6)                      # [m] 2 um of noise against 1.9 um couplings
    for w in WIRINGS[:1] + [w for w in WIRINGS if w.name == "slider 3 reversed"]:
        f = _judge(pred, predicted(pred, w) + rng.normal(size=(4, 4)) * loud, loud)
        assert not f.ok and not f.key, f.detail
        assert "cannot tell" in f.detail, f.detail


def test_fit_scale_finds_the_one_slider():
    rng = np.random.default_rng(3)
    n_dz = rng.normal(size=(50, 4)) * 1e-3
    n_dz[:, 2] = 0.0
    n_dz[:, 3] = -(n_dz[:, 0] + n_dz[:, 1])        # consistent motion: n . dz = 0
    k, err, _ = fit_scale(0.02 * n_dz[:, 1], n_dz)
    assert k == 1 and err == pytest.approx(0.02)
