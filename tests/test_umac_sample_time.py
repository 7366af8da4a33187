"""Readings dated by the card's clock: the servo counter of each reply, unwrapped, times the
servo period from I10, from the activation's first reply (``hal.umac.cycle``).

* The date itself: unwrap across the 24-bit wrap, a stale reply keeps the date, a jump past
  the heartbeat timeout trips and dates nothing (the backend's own ``_parse``, no link).
* The loop: ``t`` and ``dt`` of the core and the record come from the HAL's sample time; a
  reading with no new time is dated one grid step on (fake HAL, fake core).
* Against the emulator (own process, servo clock in lockstep): the record's ``t_s`` is the
  servo counter on the card's grid, and with reply jitter of 0, 0.5, 1 and 2 ms (cycle line n
  reaches the card at ``n p + u_n``, ``u_n`` uniform in [0, j) from a seeded generator:
  ``EMU RESET LOCKSTEP p JITTER j SEED s``; the host runs in fast mode, so nothing depends on
  the machine's timing) the max tracking error grows by at most 20 % from 0 to 1 ms. The
  same runs dated by the host's grid (as before the card's clock was used) are measured too,
  for the record of what the dating buys.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.interface import HAL_OK, HAL_STALE, HAL_TIMEOUT, HalState
from hal.umac.backend import SERVO_COUNTER_WRAP, UmacHardware
from rtctl.config.build import build_core_arrays
from rtctl.config.loader import load_default
from rtctl.runtime.loop import Loop
from rtctl.runtime.runner import TRANSIENT_S
from sim_hal.emulator_process import start_emulator_process
from tests.test_loop import FakeCore, FakeHal, make_loop

RATE_HZ = 250.0
PERIOD_S = 1.0 / RATE_HZ
JITTERS_S = (0.0, 0.5e-3, 1e-3, 2e-3)
SEED = 7
GROWTH_MAX = 0.20            # from 0 to 1 ms of jitter, card-clock dating
# the product's UMAC controller (config/umac.yaml: 250 Hz, the reaching-law form of the
# adaptive sliding-mode law) on the paper's circle (5 cm at 1 Hz: 0.31 m/s)
BASE = [f"loop.rate_hz={RATE_HZ}", "loop.mode=fast", "loop.duration_s=2.5",
        "controller.law=reaching", "controller.gains.Lambda=[60.0, 60.0, 60.0]",
        "controller.gains.k=[40.0, 40.0, 40.0]",
        "controller.forward_kinematics.max_iterations=30", "telemetry.csv=false",
        # a 400 ms reply deadline against loopback replies of ~1 ms (the gains are checked
        # for the product's deadline in config/umac.yaml, not for this one)
        "hal.umac.exchange_timeout_fraction=100",
        "hal.umac.heartbeat.timeout_servo_cycles=4000",
        "gain_check.enabled=false"]
_I10 = float(load_default(BASE).hal.umac.emulator.i10)
SERVO_S = _I10 / 8388608.0 * 1e-3


# ----------------------------------------------------------------------------- the date
HB = 9                       # the heartbeat the line wrote, which each reply reads back


def _reply(servo: int) -> list[str]:
    return [str(servo), "0", "0", "0", "0", "0", str(HB)] + ["880000000000"] * 4


def test_the_date_unwraps_the_counter_keeps_it_on_a_stale_reply_and_trips_on_a_jump():
    cfg = load_default(BASE)
    hw = UmacHardware.from_config(cfg, build_core_arrays(cfg).model, PERIOD_S)
    hw.state, hw._servo_active, hw._servo_s = HalState.ACTIVE, True, SERVO_S
    hw._servo, hw._ticks, hw._hb = SERVO_COUNTER_WRAP - 5, -1, HB
    assert hw._parse(_reply(SERVO_COUNTER_WRAP - 1)) == HAL_OK
    assert hw.sample_time_s[0] == 0.0                       # the activation's first reply
    assert hw._parse(_reply(3)) == HAL_OK                   # across the wrap: 4 cycles on
    assert hw._ticks == 4 and hw.sample_time_s[0] == 4 * SERVO_S
    assert hw._parse(_reply(3)) == HAL_STALE and hw.sample_time_s[0] == 4 * SERVO_S
    assert hw._parse(_reply(12)) == HAL_OK and hw.sample_time_s[0] == 13 * SERVO_S
    timeout = int(cfg["hal"]["umac"]["heartbeat"]["timeout_servo_cycles"])
    assert hw._parse(_reply(12 + timeout + 1)) == HAL_TIMEOUT
    assert hw.state == HalState.ERROR and hw.sample_time_s[0] == 13 * SERVO_S


# ----------------------------------------------------------------------------- the loop
class _DatedHal(FakeHal):
    """Readings dated by a list of sample times (the same time twice: no new reading)."""

    def __init__(self, times):
        super().__init__()
        self.times = times
        self.sample_time_s = np.zeros(1)

    def read(self, t_ns, out_zs):
        self.sample_time_s[0] = self.times[len(self.reads)]
        return super().read(t_ns, out_zs)


def test_the_loop_dates_core_and_record_by_the_hal_and_steps_the_grid_on_no_new_time():
    p = 1.0 / 1000.0                                          # tests.test_loop's RATE
    times = [0.0, 0.0011, 0.0019, 0.0019, 0.0042, 0.0050]
    loop, core, hal, sup, tel, _ = make_loop(hal=_DatedHal(times), mode="fast")
    assert isinstance(loop, Loop)
    loop.run(len(times))
    rec = tel.record()
    want_t = [0.0, 0.0011, 0.0019, 0.0019 + p, 0.0042, 0.0050]
    want_dt = [p, 0.0011, 0.0008, p, 0.0042 - 0.0019 - p, 0.0008]
    np.testing.assert_allclose([c[0] for c in core.calls], want_t, rtol=0, atol=1e-15)
    np.testing.assert_allclose([c[1] for c in core.calls], want_dt, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rec["t_s"], want_t, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rec["dt_s"], want_dt, rtol=0, atol=1e-15)


def test_a_hal_without_a_sample_clock_is_dated_by_the_grid():
    loop, core, hal, sup, tel, _ = make_loop(hal=FakeHal(), core=FakeCore(), mode="fast")
    loop.run(5)
    np.testing.assert_allclose(tel.record()["t_s"], np.arange(5) / 1000.0, rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------- the card
@pytest.fixture(scope="module")
def emu():
    handle = start_emulator_process(load_default(BASE), port=0, lockstep_s=PERIOD_S)
    yield handle
    handle.stop()


def _run(emu, tmp_path, jitter_s: float, card_clock: bool, monkeypatch):
    """One UMAC run against the emulator with the jitter; (record, lead-in [s])."""
    from rtctl.runtime.runner import run
    emu.reset(lockstep_s=PERIOD_S, jitter_s=jitter_s, jitter_seed=SEED)
    with monkeypatch.context() as m:
        if not card_clock:                      # dated by the host's grid (as before)
            m.setattr(Loop, "_sample_clock", lambda self: None)
        cfg = load_default([*BASE, f"hal.umac.port={emu.port}"])
        res = run(cfg, hal="umac", record_path=tmp_path / f"j{jitter_s}-{card_clock}.npz",
                  signals=False, status=False)
    assert res.exit_code == 0 and res.fault is None, res.fault
    return res.record, res.lead_time_s


def _max_error_m(rec, lead_s: float) -> float:
    """The largest position error |(e_y, e_z)| [m] after the lead-in and the transient."""
    after = rec["t_s"] >= lead_s + TRANSIENT_S
    assert after.sum() > 100
    return float(np.max(np.hypot(rec["e_y_m"][after], rec["e_z_m"][after])))


def test_the_record_is_dated_by_the_servo_counter(emu, tmp_path, monkeypatch):
    rec, _ = _run(emu, tmp_path, 1e-3, True, monkeypatch)
    t = rec["t_s"]
    ticks = t / SERVO_S
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    np.testing.assert_allclose(ticks, np.round(ticks), rtol=0, atol=1e-6)   # the card's grid
    np.testing.assert_allclose(rec["dt_s"][1:], np.diff(t), rtol=0, atol=1e-12)
    # line n reaches the card at n p + u_n, u_n in [0, 1 ms): the card's date of reading n
    # lies within a servo cycle of that, a period and a jitter from the grid
    n = np.arange(len(t))
    late = t - n * PERIOD_S
    assert np.all(late > -1e-3 - 2 * SERVO_S) and np.all(late < 1e-3 + 2 * SERVO_S), \
        (late.min(), late.max())
    assert late.max() - late.min() > 0.5e-3               # the jitter is there


def test_tracking_error_grows_at_most_20_percent_from_0_to_1_ms_of_jitter(emu, tmp_path,
                                                                         monkeypatch, record_property):
    card, grid = {}, {}
    for j in JITTERS_S:
        card[j] = _max_error_m(*_run(emu, tmp_path, j, True, monkeypatch))
        grid[j] = _max_error_m(*_run(emu, tmp_path, j, False, monkeypatch))
    table = {f"{j * 1e3:g} ms": {"card_clock_mm": card[j] * 1e3, "host_grid_mm": grid[j] * 1e3}
             for j in JITTERS_S}
    record_property("max_tracking_error", table)
    print("max tracking error [mm] by reply jitter:", table)
    growth = card[1e-3] / card[0.0] - 1.0
    assert math.isfinite(growth) and growth <= GROWTH_MAX, table
