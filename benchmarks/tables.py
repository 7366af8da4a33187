"""Markdown tables of one benchmark run's JSON (``python3 -m benchmarks.report --markdown``).

The README's per-cycle table and the "Figures" table of ``docs/benchmarks.md`` are this output
for one record (``benchmarks/results/latest.json``), pasted between their marker comments
(``<!-- bench-table:readme -->`` ... ``<!-- /bench-table -->``). Each row takes its figures
from the record alone: medians, p99 and max as measured, the target from the budgets recorded
with the bench, the reference measured in the same run. A bench missing from the record
gives no row (a partial run renders what it ran).
"""

from __future__ import annotations

from typing import Any, Callable

__all__ = ["render", "readme_table", "docs_table", "ROWS"]

MARK_BEGIN = "<!-- bench-table:{name} -->"
MARK_END = "<!-- /bench-table -->"


def _us(ns: float | None) -> str:
    if ns is None:
        return ""
    us = ns / 1e3
    if us >= 1000:
        return f"{us / 1e3:.2f} ms"
    if us >= 100:
        return f"{us:.0f} us"
    if us >= 10:
        return f"{us:.1f} us"
    return f"{us:.2f} us"


def _ratio(rec: dict, name: str) -> float | None:
    r = rec.get("ratios", {}).get(name)
    return None if r is None else float(r["value"])


def _bench(rec: dict, name: str) -> dict | None:
    return rec.get("benches", {}).get(name)


def _target(b: dict) -> str:
    if "budget_median_ns" in b:
        return f"<= {_us(b['budget_median_ns'])}"
    return ""


def _met(b: dict, extra_ok: bool | None = None) -> str:
    oks = [b[k] for k in ("median_ok", "p99_ok") if k in b]
    if extra_ok is not None:
        oks.append(extra_ok)
    if not oks:
        return "recorded"
    return "met" if all(oks) else "**missed**"


# ----------------------------------------------------------------------------- row builders
# each returns (label, median, p99, max, target, same-run reference, ok) or None
Row = tuple[str, str, str, str, str, str, str]


def _simple(name: str, label: str, ref: Callable[[dict], str] | None = None,
            ratio_ok: str | None = None) -> Callable[[dict], Row | None]:
    def build(rec: dict) -> Row | None:
        b = _bench(rec, name)
        if b is None:
            return None
        extra = None
        if ratio_ok is not None:
            r = rec.get("ratios", {}).get(ratio_ok)
            extra = None if r is None or "ok" not in r else bool(r["ok"])
        return (label, _us(b.get("median_ns")), _us(b.get("p99_ns")), _us(b.get("max_ns")),
                _target(b), ref(rec) if ref else "", _met(b, extra))
    return build


def _fused_ref(rec: dict) -> str:
    n, r = _bench(rec, "numpy_step"), _ratio(rec, "speedup_fused_step")
    if n is None or r is None:
        return ""
    return f"NumPy twin {_us(n['median_ns'])}: {r:.0f}x"


def _kernels(rec: dict) -> Row | None:
    stages = ("fk", "dynamics", "control_law", "allocation")
    bs = [_bench(rec, f"kernel_{s}") for s in stages]
    if any(b is None for b in bs):
        return None
    rs = [_ratio(rec, f"speedup_{s}") for s in stages]
    ref = "NumPy: " + " / ".join("" if r is None else f"{r:.0f}x" for r in rs)
    ok = _met({"median_ok": all(b.get("median_ok", True) for b in bs)})
    return ("FK / dynamics / law / allocation alone",
            " / ".join(_us(b["median_ns"]) for b in bs), "", "", _target(bs[0]), ref, ok)


def _bare_ref(rec: dict) -> str:
    b, r = _bench(rec, "bare_cycle_sim_lower_bound"), _ratio(rec, "product_over_bare_cycle_sim")
    if b is None or r is None:
        return ""
    return f"bare cycle (lower bound) {_us(b['median_ns'])}: {r:.2f}x (<= 2x)"


def _fast_run(rec: dict) -> Row | None:
    f = rec.get("figures", {}).get("fast_run")
    if f is None:
        return None
    ok = f["mean_frac_of_period"] <= f.get("budget_mean_frac", float("inf"))
    return (f"{f['duration_s']:g} s of simulated control, fast mode (mean per cycle)",
            _us(f["mean_wall_per_cycle_ns"]), "", "", "", f"{f['realtime_factor']:.0f}x real time",
            "met" if ok else "**missed**")


def _codec_ref(rec: dict) -> str:
    b, r = _bench(rec, "codec_cycle_python_same_run"), _ratio(rec, "codec_kernels_over_python")
    if b is None or r is None:
        return ""
    k = _bench(rec, "codec_cycle_kernels") or {}
    parts = "" if "encode" not in k or "decode" not in k else (
        f"encode {_us(k['encode']['median_ns'])} + decode {_us(k['decode']['median_ns'])}; ")
    ceiling = (rec.get("ratios", {}).get("codec_kernels_over_python") or {}).get("ceiling")
    limit = "" if ceiling is None else f" (<= {ceiling:g}x)"
    return f"{parts}Python codec {_us(b['median_ns'])}: {r:.2f}x{limit}"


def _echo_ref(rec: dict) -> str:
    b, r = _bench(rec, "loopback_echo_round_trip"), _ratio(rec, "emulator_over_echo")
    if b is None or r is None:
        return ""
    return f"bare TCP echo {_us(b['median_ns'])}: {r:.1f}x"


def _client_ref(key: str | None, ceiling: str = "",
                ratio: str = "transport_over_minimal_client") -> Callable[[dict], str]:
    """The minimal blocking client of the same run, and the ratio ``key`` of ``ratio``
    (its value when None)."""
    def ref(rec: dict) -> str:
        b = _bench(rec, "minimal_client_exchange")
        r = rec.get("ratios", {}).get(ratio, {})
        value = r.get("value" if key is None else key)
        if b is None or value is None:
            return ""
        return f"minimal blocking client {_us(b['median_ns'])}: {float(value):.2f}x{ceiling}"
    return ref


def _lateness(where: str, label: str) -> Callable[[dict], Row | None]:
    def build(rec: dict) -> Row | None:
        real, bare = (_bench(rec, f"loop_lateness_{k}_{where}") for k in ("real", "bare"))
        if real is None or bare is None:
            return None
        ratio = rec.get("ratios", {}).get(f"loop_lateness_{where}_p99_real_over_bare", {})
        ref = f"bare loop {_us(bare['median_ns'])} / p99 {_us(bare['p99_ns'])}"
        if "value" in ratio:
            ref += f": p99 ratio {ratio['value']:.2f} (<= {ratio.get('ceiling', 1.5):g})"
        ok = "recorded" if "ok" not in ratio else ("met" if ratio["ok"] else "**missed**")
        return (label, _us(real["median_ns"]), _us(real["p99_ns"]), _us(real.get("max_ns")),
                "", ref, ok)
    return build


def _stream(prefix: str, label: str) -> Callable[[dict], Row | None]:
    """The loop's cycle work with the live UDP stream on, against the same runs without it
    (alternating pairs in one session)."""
    def build(rec: dict) -> Row | None:
        on, off = (_bench(rec, f"{prefix}_stream_{k}_work") for k in ("on", "off"))
        r = rec.get("ratios", {}).get(f"{prefix}_stream_on_over_off_work_median")
        if on is None or off is None or r is None:
            return None
        ref = f"stream off {_us(off['median_ns'])}: work ratio {float(r['value']):.2f}"
        if "ceiling" in r:
            ref += f" (<= {r['ceiling']:g})"
        wall = _ratio(rec, f"{prefix}_stream_on_over_off_wall_per_cycle")
        if wall is not None:
            ref += f", wall per cycle {wall:.2f}x"
        late = rec.get("figures", {}).get(f"{prefix}_stream_lateness_excess")
        if late is not None:
            ref += (f"; lateness on minus off: median {late['median_ns'] / 1e3:+.2f} us, "
                    f"p90 {late['p90_ns'] / 1e3:+.1f} us")
        ok = "recorded" if "ok" not in r else ("met" if r["ok"] else "**missed**")
        return (label, _us(on["median_ns"]), _us(on["p99_ns"]), _us(on.get("max_ns")), "", ref,
                ok)
    return build


def _startup(rec: dict) -> Row | None:
    f = rec.get("figures", {}).get("startup")
    if f is None or "warm_median_s" not in f:
        return None
    budget = f.get("warm_budget_s")
    ok = "recorded" if budget is None else ("met" if f["warm_median_s"] <= budget else
                                            "**missed**")
    cold = f.get("cold_s")
    return ("warm start to the first cycle", f"{f['warm_median_s']:.2f} s", "", "",
            "" if budget is None else f"<= {budget:g} s",
            "" if cold is None else f"cold (empty cache): {cold:.0f} s", ok)


ROWS: list[Callable[[dict], Row | None]] = [
    _simple("fused_step", "fused `control_step` (FK, velocity, reference, dynamics, law, "
            "allocation, limits)", _fused_ref, "speedup_fused_step"),
    _kernels,
    _simple("fused_step_infeasible", "fused step, infeasible allocation (worst case)"),
    _simple("product_cycle_sim", "the product's cycle over the sim, fast mode (`rtctl run`: "
            "HAL read, step, supervisor, HAL write, telemetry row, loop)", _bare_ref,
            "product_over_bare_cycle_sim"),
    _simple("sim_cycle", "bare sim cycle, lower bound (read, step, write, row)"),
    _fast_run,
    _simple("product_cycle_umac", "the product's cycle over the emulator link, fast mode"),
    _simple("codec_cycle_kernels", "UMAC codec, encode + decode of one cycle (kernels)",
            _codec_ref, "codec_kernels_over_python"),
    _simple("codec_cycle", "UMAC codec, encode + decode of one cycle (Python)"),
    _simple("transport_round_trip", "transport round trip, its I/O, polled (send + poll for "
            "the reply in one compiled call, `receive_spin_us`; loopback, emulator)",
            _client_ref(None, " (<= 1.0x)"), "transport_over_minimal_client"),
    _simple("transport_round_trip_blocking", "transport round trip, its I/O, blocking (the "
            "default: send, `recv_into` under the deadline)",
            _client_ref(None, " (<= 1.05x)", "transport_blocking_over_minimal_client"),
            "transport_blocking_over_minimal_client"),
    _simple("transport_exchange_cycle", "transport cycle exchange, polled (round trip + "
            "in-place decode, the backend's path)", _client_ref("with_decode_ratio")),
    _simple("transport_exchange", "transport general exchange (FIONREAD check, general "
            "parser)", _client_ref("general_path_ratio")),
    _simple("emulator_round_trip", "backend round trip (loopback, emulator)", _echo_ref),
    _lateness("wake", "loop lateness at wake-up (before the spin)"),
    _lateness("start", "loop lateness at the cycle's start"),
    _stream("loop_realtime", "cycle work with the live stream on (`--stream`, 50 Hz, "
            "real time)"),
    _stream("loop_fast", "cycle work with the live stream on (fast mode)"),
    _startup,
]


def _rows(rec: dict) -> list[Row]:
    return [r for r in (build(rec) for build in ROWS) if r is not None]


def _source(rec: dict, path: str) -> str:
    load = rec.get("machine", {}).get("loadavg")
    load_text = "" if not load else f", load average {load[0]:.1f} at the start"
    m = rec.get("machine", {})
    return (f"<!-- from {path}: run {rec.get('started_utc', '?')}, commit "
            f"{(rec.get('git_commit') or '?')[:10]}, {m.get('cpu_model', '?')}, "
            f"{m.get('logical_cpus', '?')} logical CPUs{load_text}; rendered by "
            f"python3 -m benchmarks.report --markdown -->")


def readme_table(rec: dict) -> str:
    """The README's table: bench, median, p99, max, target, reference in the same run."""
    lines = ["| bench | median | p99 | max | target | reference in the same run |",
             "|---|---|---|---|---|---|"]
    for label, med, p99, mx, target, ref, _ in _rows(rec):
        lines.append(f"| {label} | {med} | {p99} | {mx} | {target} | {ref} |")
    return "\n".join(lines)


def docs_table(rec: dict) -> str:
    """The table of ``docs/benchmarks.md``: the README's, with the budget's outcome."""
    lines = ["| bench | median | p99 | max | target | reference in the same run | result |",
             "|---|---|---|---|---|---|---|"]
    for label, med, p99, mx, target, ref, ok in _rows(rec):
        lines.append(f"| {label} | {med} | {p99} | {mx} | {target} | {ref} | {ok} |")
    return "\n".join(lines)


def render(rec: dict[str, Any], path: str = "benchmarks/results/latest.json",
           which: str = "all") -> str:
    """Markdown of ``which`` (``readme``, ``docs`` or ``all``) tables, each between its
    markers, with a comment naming the record."""
    if which not in ("readme", "docs", "all"):
        raise ValueError(f"which = {which!r}: must be one of readme, docs, all")
    parts = []
    for name, table in (("readme", readme_table), ("docs", docs_table)):
        if which in (name, "all"):
            parts.append("\n".join([MARK_BEGIN.format(name=name), _source(rec, path),
                                    "", table(rec), "", MARK_END]))
    return "\n\n".join(parts) + "\n"
