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
from rtctl.commission import WIRINGS, fit_scale, match_wirings, predicted, response_matrix, rest_wiring
from rtctl.config.build import build_core_arrays
from rtctl.config.loader import load_config, load_default
from rtctl.kinematics import inverse_kinematics_checked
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


@pytest.mark.parametrize("spec, key, value", [
    ("sign:2", "hal.umac.motors.sign[1] = -1", None),
    ("sign:4", "hal.umac.motors.sign[3] = -1", None),
    ("swap:1,2", "hal.umac.motors.numbers = [2, 1, 3, 4]", None),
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
    assert key in err, err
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
    assert "| I169 DAC limit | 26214 | 26214 | ok |" in text.out
    assert not any(card.state()["amp_enabled"])
    assert card.state()["enables"] == 32     # 4 amplifiers enabled per push, 2 pushes per motor
    m = load_config([out])["hal"]["umac"]["motors"]
    assert list(m["numbers"]) == [1, 2, 3, 4] and list(m["sign"]) == [1, 1, 1, 1]
    np.testing.assert_allclose(m["offset_m"], 0.0, atol=2e-6)


def test_a_guard_kills_at_once_and_names_the_limit(card, tmp_path, capsys):
    _wire(card)
    out = tmp_path / "commission.yaml"
    code = main(_args(card, out, "--set", "commission.travel_m=0.0001"))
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


def test_pushes_name_the_wiring_that_explains_them(model):
    p = response_matrix(model, [0.0, 0.0, 0.0])
    for w in WIRINGS:
        best, cos = match_wirings(p, 3.0 * predicted(p, w))[0]
        assert min(cos) > 0.999
        assert np.allclose(predicted(p, best), predicted(p, w))


def test_fit_scale_finds_the_one_slider():
    rng = np.random.default_rng(3)
    n_dz = rng.normal(size=(50, 4)) * 1e-3
    n_dz[:, 2] = 0.0
    n_dz[:, 3] = -(n_dz[:, 0] + n_dz[:, 1])        # consistent motion: n . dz = 0
    k, err, _ = fit_scale(0.02 * n_dz[:, 1], n_dz)
    assert k == 1 and err == pytest.approx(0.02)
