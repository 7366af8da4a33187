"""``rtctl latency`` on an injected clock: wake-up and cycle-start lateness, missed deadlines,
the live histogram line and the rate rule. No assertion here depends on the machine's timing:
the clock is a counter that a fake sleeper advances by the time asked for plus a scripted
oversleep.
"""

from __future__ import annotations

import io
import json
import re
import sys

import numpy as np
import pytest

from rtctl.cli.main import main
from rtctl.runtime.latency import (MARGIN, STANDARD_RATES_HZ, Percentiles, format_table,
                                   holdable_rate, required_period_ns, run_latency)

US = 1_000
P = 1_000_000            # period at 1 kHz [ns]
SPIN_US = 300.0


class ScriptedClock:
    """Integer-ns clock: each read advances ``tick``; sleep k oversleeps ``overs[k % len]``."""

    def __init__(self, overs, tick=100):
        self.now = 10**12
        self.tick = tick
        self.overs = list(overs)
        self.k = 0

    def clock(self):
        self.now += self.tick
        return self.now

    def sleep(self, s):
        self.now += int(s * 1e9) + self.overs[self.k % len(self.overs)]
        self.k += 1


# 8 sleeps 10 us late (inside the spin window), one 500 us late (the cycle starts 200 us
# late), one 1.5 ms late (1.2 ms past the deadline: an overrun that skips one deadline)
PATTERN = [10 * US] * 8 + [500 * US, 1500 * US]


def _run(pattern=PATTERN, seconds=1.0, work=None, live=None, **kw):
    c = ScriptedClock(pattern)
    return run_latency(1000.0, seconds, spin_window_us=SPIN_US, work=work, clock=c.clock,
                       sleeper=c.sleep, live=live, skip=0, **kw), c


def test_wake_up_and_cycle_start_lateness_follow_the_scripted_sleeps():
    r, _ = _run()
    assert r.cycles == 1000
    # every cycle slept: the wake-up latency is the oversleep (+ one clock tick)
    assert r.wake.n == 1000
    assert r.wake.p50 == pytest.approx(10 * US, abs=300)
    assert r.wake.max == pytest.approx(1500 * US, abs=300)
    assert r.wake_past_deadline == 200          # both long sleeps overshoot the spin window
    # the spin absorbs the short oversleeps: those cycles start within a few clock ticks
    assert r.start.p50 < 1 * US
    # one cycle in ten starts 200 us late, one in ten 1.2 ms late (skipped period included)
    late = np.sort(np.array([r.start.p99, r.start.max]))
    assert late == pytest.approx([1200 * US, 1200 * US], abs=2 * US)
    assert r.missed == 100 and r.overruns == 100
    assert r.spun_only == 0


def test_missed_deadlines_do_not_stop_the_test():
    # every sleep overshoots by 2.5 periods: each cycle is an overrun, none trips a stop
    r, _ = _run(pattern=[2_500 * US], seconds=0.2)
    assert r.cycles == 200
    assert r.overruns == 200 and r.missed == 200 * 2
    assert r.start.p50 == pytest.approx(2_200 * US, abs=2 * US)   # 2.5 ms - the 0.3 ms spin


def test_holdable_rate_rule_on_the_measured_figures():
    work = Percentiles(1, 50 * US, 50 * US, 50 * US, 50 * US)
    r, _ = _run(work=(work, "test"))
    # p99.9 start lateness 1.2 ms + work 50 us, times 2 = 2.5 ms: 250 Hz (4 ms), not 500 Hz (2 ms)
    assert required_period_ns(r.start, r.work) == pytest.approx(2 * 1250 * US, abs=5 * US)
    assert r.holdable_hz == 250.0
    clean, _ = _run(pattern=[5 * US], work=(work, "test"))
    # a clean wait (start lateness below a microsecond): 2 x (~0.2 + 50) us -> 10 kHz (100 us)
    assert clean.holdable_hz == 10000.0
    assert clean.missed == 0 and clean.wake_past_deadline == 0


def test_holdable_rate_boundaries():
    def p(x):
        return Percentiles(1, x, x, x, x)
    # a period exactly equal to the requirement holds
    assert holdable_rate(p(0.0), p(50_000 / MARGIN)) == 20000.0          # 50 us period
    assert holdable_rate(p(0.0), p(50_000 / MARGIN + 1)) == 10000.0
    assert holdable_rate(p(1e9), None) is None                     # not even 100 Hz
    assert holdable_rate(p(0.0), None) == max(STANDARD_RATES_HZ)
    assert holdable_rate(p(float("nan")), None) is None


def test_live_histogram_line_matches_the_counts():
    out = io.StringIO()
    r, _ = _run(live=out, live_interval_s=0.25)
    text = out.getvalue()
    assert text.endswith("\n")
    lines = [s.strip() for s in text.split("\r") if s.strip()]
    assert 4 <= len(lines) <= 6                  # every 0.25 s of the 1 s test, and the last one
    last = lines[-1]
    got = {k: float(v) for k, v in re.findall(r"(<1us|<10us|<100us|<1ms|>=1ms)\s+([\d.]+)%", last)}
    assert got == {"<1us": 80.0, "<10us": 0.0, "<100us": 0.0, "<1ms": 10.0, ">=1ms": 10.0}
    assert "missed 100" in last
    assert float(re.search(r"wake-up max\s+([\d.]+) us", last).group(1)) == pytest.approx(
        r.wake.max / US, abs=0.2)


def test_rt_settings_are_applied_and_restored():
    from rtctl.runtime.realtime import RtSettings
    before = sys.getswitchinterval()
    r, _ = _run(seconds=0.05, rt_settings=RtSettings(fifo_priority=0, cpu=-1, mlockall=False,
                                                     timer_slack_ns=0, gc="none"))
    names = [s["name"] for s in r.realtime_steps]
    assert names[0] == "kernel" and "switch_interval" in names and "sched_fifo" in names
    assert r.rt is True
    assert sys.getswitchinterval() == before


def test_table_and_json_name_every_figure():
    work = Percentiles(1, 50 * US, 50 * US, 50 * US, 50 * US)
    r, _ = _run(work=(work, "--work-us 50"))
    table = format_table(r)
    assert "wake-up latency" in table and "cycle-start lateness" in table
    assert "missed deadlines: 100 (100 overruns)" in table
    assert "holds with margin: 250 Hz" in table
    d = r.to_dict()
    assert d["holdable_rate_hz"] == 250.0 and d["missed_deadlines"] == 100
    assert d["cycle_start_lateness"]["max_us"] == pytest.approx(1200, abs=2)
    json.dumps(d)


@pytest.mark.parametrize("argv, needle", [
    (["--rate", "0"], "--rate = 0.0"),
    (["--seconds", "-1"], "--seconds = -1.0"),
    (["--work-us", "nan"], "--work-us = nan"),
    (["--work-from", "/nonexistent/run.npz"], "--work-from = '/nonexistent/run.npz'"),
    (["--rate", "20000", "--seconds", "100000"], "--rate x --seconds"),
    (["--set", "loop.spin_window_us=-5"], "loop.spin_window_us"),
])
def test_cli_rejects_bad_arguments(argv, needle, capsys):
    assert main(["latency", *argv]) == 2
    assert needle in capsys.readouterr().err


def test_cli_short_run_writes_table_and_json(tmp_path, capsys):
    path = tmp_path / "lat.json"
    code = main(["latency", "--rate", "2000", "--seconds", "0.05", "--no-work", "--json",
                 str(path)])
    assert code == 0
    out = capsys.readouterr()
    assert "holds with margin" in out.out and "cycle-start lateness" in out.out
    assert "cycle start:" in out.err                      # the live line
    d = json.loads(path.read_text())
    assert d["cycles"] == 100 and d["rate_hz"] == 2000.0 and d["cycle_work"] is None
    assert d["cycle_start_lateness"]["n"] == 99            # the first cycle is not counted


def test_work_is_measured_on_the_product_cycle_and_read_from_a_record(tmp_path):
    from rtctl.config import load_default
    from rtctl.runtime.latency import measure_work, work_from_record
    from rtctl.runtime.runner import run
    from rtctl.runtime.telemetry import load_record

    cfg = load_default()
    w, what = measure_work(cfg, seconds=0.06, skip=20)
    assert w.n == 120 - 20 and 0 < w.p50 <= w.max       # every running cycle after the skip
    assert "2000 Hz" in what and "120 cycles" not in what
    res = run(cfg, "sim", duration=0.2, mode="fast", record_path=tmp_path / "r.npz",
              signals=False, status=False)
    rec = load_record(res.record_path)
    w2, what2 = work_from_record(res.record_path)
    running = rec["stop_state"] == 0
    expect = (rec["read_ns"] + rec["compute_ns"] + rec["write_ns"])[running]
    assert w2.n == int(running.sum()) and w2.max == float(expect.max())
    assert w2.p50 == float(np.percentile(expect, 50)) and "--hal sim" in what2


def test_ctrl_c_ends_the_test_with_the_figures_of_the_cycles_run():
    import os
    import signal

    c = ScriptedClock([10 * US])
    base = c.sleep

    def sleep(s):
        base(s)
        if c.k == 300:
            os.kill(os.getpid(), signal.SIGINT)

    before = signal.getsignal(signal.SIGINT)
    r = run_latency(1000.0, 10.0, spin_window_us=SPIN_US, clock=c.clock, sleeper=sleep,
                    skip=0, signals=True)
    # the 300th sleep is the wait of cycle 300: the stop comes before that cycle runs
    assert r.cycles == 299 and r.start.n == 299 and r.seconds == pytest.approx(0.299)
    assert r.spun_only == 0
    assert signal.getsignal(signal.SIGINT) is before
