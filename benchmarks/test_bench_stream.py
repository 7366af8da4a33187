"""The product loop's timing with the live stream on against off, in the same run.

The loop is :class:`rtctl.runtime.loop.Loop` with the real core, the sim backend, the supervisor and
an in-memory telemetry record, built as the runner builds it; "on" adds a
:class:`rtctl.runtime.stream.TelemetryStream` at 50 Hz to a UDP socket on 127.0.0.1, started before
the real-time set-up as the runner starts it. The runs alternate (off, on, off, on, ...) so
both see the same machine load.

* real-time mode at the default rate, ``CYCLES_RT`` cycles per run, the configured spin window
  and real-time set-up: cycle-start lateness (``lateness_ns``) and cycle work (read + step +
  write + checks); asserted: the median over the (off, on) pairs of the ratio of their median
  works <= ``WORK_RATIO_MAX`` (pairs, not pooled samples: the load of a shared machine moves a
  run's median by tens of percent), and the cycle-start lateness excess of "on" over "off"
  (median over the pairs of each pair's excess, median and p90) within the loop bench's
  budget (``loop_lateness_excess``);
* fast mode, ``CYCLES_FAST`` cycles per run (the sender then has ~30x more rows per second of
  wall time to send): the same work ratio <= ``WORK_RATIO_MAX``; the wall time per cycle on /
  off is recorded (the sender's share of the interpreter).
"""

from __future__ import annotations

import socket

import numpy as np

from report import BUDGETS, RESULTS, figures_from
from rtctl.runtime import telemetry as T

CYCLES_RT = 2000               # 1 s at 2 kHz, per run
CYCLES_FAST = 5000
REPEATS = 6                    # runs of each kind, alternating, after one run not counted
SKIP = 20
STREAM_HZ = 50.0
WORK_RATIO_MAX = 1.2


def _receiver():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


def _drain(sock) -> int:
    n = 0
    while True:
        try:
            sock.recv(65536)
            n += 1
        except BlockingIOError:
            return n


def _product_run(cfg, mode: str, cycles: int, stream_url: str | None):
    from rtctl.runtime.loop import Loop
    from rtctl.runtime.realtime import RtSettings, apply_realtime
    from rtctl.runtime.runner import activated_sim
    from rtctl.runtime.stream import TelemetryStream
    from rtctl.runtime.supervisor import Supervisor

    lc = cfg["loop"]
    rate = float(lc["rate_hz"])
    # lockstep: the plant advances one period per cycle, so a cycle missed on a loaded machine
    # does not drive it off its path (a trip would end the run early); the per-cycle work is
    # the same calls
    core, hw, zs = activated_sim(cfg, "lockstep")
    streamer = None
    try:
        sup = Supervisor.from_config(cfg, core.trip_mask, 1.0 / rate)
        tel = T.Telemetry(None, cycles + 100)
        loop = Loop(core, hw, sup, tel, rate_hz=rate, mode=mode,
                    spin_window_ns=int(float(lc["spin_window_us"]) * 1000),
                    overrun_max=cycles + 1, overrun_window=int(lc["overrun"]["window_cycles"]))
        loop.warm_up()
        loop.prime(zs)
        if stream_url is not None:
            streamer = TelemetryStream(tel, stream_url, rate_hz=rate, stream_hz=STREAM_HZ)
            streamer.start()
        rt = apply_realtime(RtSettings.from_config(lc["realtime"],
                                                   os_level=(mode == "realtime")))
        try:
            stats = loop.run(cycles)
        finally:
            rt.restore()
        stream_stats = None if streamer is None else streamer.stop()
    finally:
        if streamer is not None:
            streamer.stop()
        hw.deactivate()
        hw.close()
    rows = tel.rows()[SKIP:]
    rows = rows[rows[:, T.COL["stop_state"]] == 0]
    work = rows[:, T.COL["read_ns"]] + rows[:, T.COL["compute_ns"]] + rows[:, T.COL["write_ns"]]
    return {"late": rows[:, T.COL["lateness_ns"]], "work": work, "stats": stats,
            "stream": stream_stats, "wall_per_cycle_ns": stats.wall_s * 1e9 / max(1, stats.cycles)}


def _alternate(cfg, mode: str, cycles: int, repeats: int):
    import structlog

    sock = _receiver()
    url = f"udp://127.0.0.1:{sock.getsockname()[1]}"
    runs = {"off": [], "on": []}
    try:
        with structlog.testing.capture_logs():
            _product_run(cfg, mode, cycles, url)          # warms caches and the sender path
            _drain(sock)
            for kind in ("off", "on") * repeats:
                runs[kind].append(_product_run(cfg, mode, cycles, url if kind == "on" else None))
                _drain(sock)
    finally:
        sock.close()
    pairs = list(zip(runs["off"], runs["on"]))
    out = {"pair_work_ratios": [float(np.median(on["work"]) / np.median(off["work"]))
                                for off, on in pairs],
           "pair_late_excess_median_ns": [float(np.median(on["late"]) - np.median(off["late"]))
                                          for off, on in pairs],
           "pair_late_excess_p90_ns": [float(np.percentile(on["late"], 90)
                                             - np.percentile(off["late"], 90))
                                       for off, on in pairs]}
    for kind, rs in runs.items():
        out[kind] = {"late": np.concatenate([r["late"] for r in rs]),
                     "work": np.concatenate([r["work"] for r in rs]),
                     "wall_per_cycle_ns": float(np.mean([r["wall_per_cycle_ns"] for r in rs])),
                     "overruns": sum(r["stats"].overruns for r in rs),
                     "missed": sum(r["stats"].missed for r in rs),
                     "stop_reasons": [r["stats"].stop_reason for r in rs],
                     "stream": [r["stream"] for r in rs if r["stream"] is not None]}
    return out


def _record(prefix: str, res: dict, period_s: float) -> dict:
    figs = {}
    for kind in ("off", "on"):
        d = res[kind]
        fl, fw = figures_from(d["late"]), figures_from(d["work"])
        figs[kind] = (fl, fw)
        RESULTS.add_bench(f"{prefix}_stream_{kind}_work", fw, period_s=period_s,
                          overruns=d["overruns"], missed=d["missed"],
                          stop_reasons=d["stop_reasons"], stream=d["stream"],
                          wall_per_cycle_ns=d["wall_per_cycle_ns"])
        RESULTS.add_bench(f"{prefix}_stream_{kind}_lateness", fl, period_s=period_s)
    work_ratio = float(np.median(res["pair_work_ratios"]))
    RESULTS.add_ratio(f"{prefix}_stream_on_over_off_work_median", work_ratio,
                      ceiling=WORK_RATIO_MAX, pairs=res["pair_work_ratios"],
                      pooled=figs["on"][1].median / figs["off"][1].median)
    RESULTS.add_ratio(f"{prefix}_stream_on_over_off_wall_per_cycle",
                      res["on"]["wall_per_cycle_ns"] / res["off"]["wall_per_cycle_ns"])
    figs["work_ratio"] = work_ratio
    return figs


def _cfg():
    """The default configuration holding its start pose: a cycle missed on a loaded machine
    then cannot turn into a following-error trip that ends a run early (same per-cycle calls)."""
    from rtctl.config import load_default
    return load_default(["trajectory.kind=hold"])


def test_stream_leaves_realtime_loop_timing_unchanged(period_s):
    cfg = _cfg()
    res = _alternate(cfg, "realtime", CYCLES_RT, REPEATS)
    figs = _record("loop_realtime", res, period_s)
    (l_off, w_off), (l_on, w_on) = figs["off"], figs["on"]
    med_frac, p90_frac = BUDGETS["loop_lateness_excess"]
    # the median over the pairs of each pair's excess (as for the work ratio)
    ex_med = float(np.median(res["pair_late_excess_median_ns"]))
    ex_p90 = float(np.median(res["pair_late_excess_p90_ns"]))
    RESULTS.add_figure("loop_realtime_stream_lateness_excess", median_ns=ex_med, p90_ns=ex_p90,
                       pooled_median_ns=l_on.median - l_off.median,
                       pooled_p90_ns=l_on.p90 - l_off.p90, pooled_p99_ns=l_on.p99 - l_off.p99,
                       pairs_median_ns=res["pair_late_excess_median_ns"],
                       pairs_p90_ns=res["pair_late_excess_p90_ns"],
                       budget_median_ns=med_frac * period_s * 1e9,
                       budget_p90_ns=p90_frac * period_s * 1e9)
    sent = sum(s["sent"] for s in res["on"]["stream"])
    assert sent > 0, res["on"]["stream"]
    text = (f"work median on {w_on.median / 1e3:.2f} us / off {w_off.median / 1e3:.2f} us; "
            f"lateness median on {l_on.median / 1e3:.2f} / off {l_off.median / 1e3:.2f} us, "
            f"p90 on {l_on.p90 / 1e3:.2f} / off {l_off.p90 / 1e3:.2f} us; stream "
            f"{res['on']['stream']}")
    assert figs["work_ratio"] <= WORK_RATIO_MAX, text
    assert ex_med <= med_frac * period_s * 1e9, text
    assert ex_p90 <= p90_frac * period_s * 1e9, text


def test_stream_leaves_fast_loop_work_unchanged(period_s):
    cfg = _cfg()
    res = _alternate(cfg, "fast", CYCLES_FAST, REPEATS)
    figs = _record("loop_fast", res, period_s)
    w_off, w_on = figs["off"][1], figs["on"][1]
    sent = sum(s["sent"] for s in res["on"]["stream"])
    expected = REPEATS * int(np.ceil(CYCLES_FAST / round(float(cfg["loop"]["rate_hz"]) / STREAM_HZ)))
    assert sent > 0.9 * expected, res["on"]["stream"]
    assert figs["work_ratio"] <= WORK_RATIO_MAX, (
        f"work median on {w_on.median / 1e3:.2f} us / off {w_off.median / 1e3:.2f} us, "
        f"per pair {res['pair_work_ratios']}")
