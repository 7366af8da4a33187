"""``rtctl probe``: the decision from reply times (pure, synthetic samples) and end to end
against the emulator with an injected reply latency far larger than scheduling noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.umac.backend import UmacHardware
from rtctl.bringup.bringup_link import connect, cycle_line
from rtctl.config.build import build_core_arrays
from rtctl.config.loader import load_config, load_default
from rtctl.bringup.probe import LOST, heartbeat_needed, measure_rate, summarize
from sim_hal.emulator import Emulator

MS = 1_000_000


def _fixed(ms: float, n: int) -> np.ndarray:
    return np.full(n, int(ms * MS), dtype=np.int64)


def test_more_latency_gives_a_lower_rate_from_synthetic_samples():
    rates = (250.0, 500.0, 1000.0, 2000.0)
    # fraction 0.8: deadlines 3.2, 1.6, 0.8, 0.4 ms
    fast = summarize({r: _fixed(0.3, 2000) for r in rates}, 0.8)
    slow = summarize({r: _fixed(1.0, 2000) for r in rates}, 0.8)
    slower = summarize({r: _fixed(2.0, 2000) for r in rates}, 0.8)
    assert (fast.rate_hz, slow.rate_hz, slower.rate_hz) == (2000.0, 500.0, 250.0)
    assert summarize({r: _fixed(5.0, 2000) for r in rates}, 0.8).rate_hz is None
    # the delay to plan with: max reply / period rounded up, at least 1; the gain check
    # covers ceil(fraction)
    res = summarize({250.0: _fixed(5.0, 100)}, 2.0)
    assert (res.rate_hz, res.delay_cycles, res.max_delay_cycles) == (250.0, 2, 2)
    assert summarize({250.0: _fixed(0.1, 100)}, 2.0).delay_cycles == 1


def test_the_past_fraction_threshold_is_strict_and_lost_replies_count():
    ok = _fixed(0.1, 1000)
    one_late = ok.copy()
    one_late[7] = 10 * MS
    assert summarize({250.0: ok}, 1.0).rate_hz == 250.0
    res = summarize({250.0: one_late}, 1.0)                 # 1 of 1000 = 0.1 %: not < 0.1 %
    assert res.rate_hz is None and res.rates[0].past == 1
    assert summarize({250.0: np.append(one_late, ok[:1])}, 1.0).rate_hz == 250.0   # 1 of 1001
    lost = ok.copy()
    lost[3] = LOST
    r = summarize({250.0: lost}, 1.0).rates[0]
    assert (r.lost, r.past, r.passed) == (1, 1, False) and r.max_us == pytest.approx(100.0)
    st = summarize({500.0: one_late}, 1.0).rates[0]
    assert st.p50_us == pytest.approx(100.0) and st.max_us == pytest.approx(10_000.0)
    assert st.deadline_us == pytest.approx(2000.0)
    with pytest.raises(ValueError, match="fraction"):
        summarize({250.0: ok}, 0.0)
    assert summarize({250.0: []}, 1.0).rate_hz is None


def test_heartbeat_needed_meets_the_backend_checks():
    servo = 1.0 / 2258.8
    for rate, f in ((10.0, 2.0), (25.0, 0.8), (250.0, 2.0), (2000.0, 0.8)):
        t = heartbeat_needed(rate, f, servo, 226, 45)
        period = 1.0 / rate
        assert t >= 226
        assert t * servo >= max(3 * period, 2 * f * period)
        assert (t - 45) * servo > max(2 * period, period + f * period)
    assert heartbeat_needed(250.0, 2.0, servo, 226, 45) == 226      # already enough
    t = heartbeat_needed(10.0, 2.0, servo, 226, 45) - 1        # one less fails a check
    assert t * servo < 2 * 2.0 * 0.1 or (t - 45) * servo <= 0.3


@pytest.fixture(scope="module")
def card():
    cfg = load_default()
    with Emulator(cfg, port=0) as emu:
        yield emu


def _cfg(port: int, *extra):
    return load_default([f"hal.umac.port={port}", "hal.umac.exchange_timeout_fraction=2.0",
                         "hal.umac.heartbeat.timeout_servo_cycles=2500", "loop.rate_hz=10",
                         *extra])


def test_the_probe_sends_the_backends_cycle_line(card):
    cfg = _cfg(card.port)
    hw = UmacHardware.from_config(cfg, build_core_arrays(cfg).model, 0.1)
    hb = hw._hb
    assert cycle_line(hw) == hw._fmt_read % (hb + 1)
    assert cycle_line(hw, (0, 0, 0, 0)) == hw._fmt_write % (hb + 2, 0, 0, 0, 0)
    assert "M1101=0 M1201=0 M1301=0 M1401=0 M0 #1P#2P#3P#4P P101 P100 #1?" in cycle_line(hw, [0] * 4)


@pytest.mark.parametrize("latency_ms, rate_hz", [(60.0, 10.0), (600.0, 2.5)])
def test_the_recommended_rate_follows_the_injected_latency(card, latency_ms, rate_hz):
    """Fraction 4: deadlines 4 / rate = 1.6 s, 400 ms, 40 ms at 2.5, 10, 100 Hz. Every reply
    takes at least the injected latency, so the rates whose deadline is below it fail whatever
    the machine does (60 ms > 40 ms; 600 ms > 400 ms). The rate recommended passes with 340 ms
    (60 ms at 10 Hz) or 1 s (600 ms at 2.5 Hz) to spare: only a stall of the test process that
    long could fail it. A warm-up exchange first, so no first call's cost is measured."""
    card.reset()
    cfg = _cfg(card.port, "hal.umac.exchange_timeout_fraction=4.0",
               "hal.umac.heartbeat.timeout_servo_cycles=5000")
    hw = connect(cfg, build_core_arrays(cfg).model, 0.1)
    try:
        measure_rate(hw, 100.0, 0.05)
        card.latency_s = latency_ms * 1e-3
        samples = {r: measure_rate(hw, r, 0.25) for r in (2.5, 10.0, 100.0)}
    finally:
        card.latency_s = 0.0
        hw.close()
    assert hw.stop_confirmed
    res = summarize(samples, 4.0)
    assert res.rate_hz == rate_hz, res
    for r in res.rates:
        assert r.samples >= 1 and r.p50_us >= latency_ms * 1e3
        assert r.passed == (r.deadline_us > latency_ms * 1e3), r
    assert not any(card.state()["amp_enabled"])


def test_cli_writes_an_overlay_that_composes_and_the_backend_accepts(card, tmp_path, capsys):
    from rtctl.cli.main import main
    card.reset()
    base = tmp_path / "base.yaml"
    base.write_text(f"hal:\n  umac:\n    port: {card.port}\n    exchange_timeout_fraction: 20.0\n"
                    "    heartbeat:\n      timeout_servo_cycles: 2500\n"
                    "loop:\n  rate_hz: 250\n", encoding="utf-8")
    out = tmp_path / "probe.yaml"
    # deadlines of 2 s and 1 s against loopback replies of about a millisecond
    code = main(["probe", "--hal", "umac", "--config", str(base), "--rates", "10,20",
                 "--seconds", "0.2", "--out", str(out)])
    captured = capsys.readouterr()
    text = captured.out
    assert code == 0, captured.err
    assert "recommended loop.rate_hz = 20" in text and "| 10 |" in text
    cfg = load_config([base, out])
    assert cfg["loop"]["rate_hz"] == 20.0
    assert cfg["hal"]["umac"]["exchange_timeout_fraction"] == 20.0
    timeout = cfg["hal"]["umac"]["heartbeat"]["timeout_servo_cycles"]
    assert timeout > 2500                       # raised to cover 2 deadlines of 1 s at 20 Hz
    assert timeout * card.card.servo_period_s >= 2 * 20.0 / 20.0
    hw = connect(cfg, build_core_arrays(cfg).model, 1.0 / 20.0)        # the backend accepts it
    hw.close()
    assert not any(card.state()["amp_enabled"])


def test_cli_refuses_bad_rates_and_writes_nothing(tmp_path, capsys):
    from rtctl.cli.main import main
    out = tmp_path / "probe.yaml"
    assert main(["probe", "--hal", "umac", "--rates", "10,abc", "--out", str(out)]) == 2
    assert "--rates" in capsys.readouterr().err and not out.exists()
    assert main(["probe", "--hal", "umac", "--rates", "0.5", "--out", str(out)]) == 2
