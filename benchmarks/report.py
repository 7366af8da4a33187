"""Budgets, figures of a benchmark run and the JSON record they are written to.

The budgets (:data:`BUDGETS` and the constants below it) are fractions of the cycle period at
the default rate of ``config/default.yaml``; the issue's absolute targets at 2 kHz (500 us)
are noted next to each.

Every benchmark records its figures here *before* it asserts, so a failing budget still
leaves its numbers in the record. At the end of the session ``conftest.py`` calls
:meth:`Results.write`, which writes ``benchmarks/results/latest.json`` and a timestamped copy
``benchmarks/results/<UTC time>.json`` with:

* ``machine``: host name, OS, CPU model (``/proc/cpuinfo``), logical CPU count, the CPU set the
  process ran on, the load average before and after;
* ``versions``: python, numpy, numba, rtctl (and pytest-benchmark);
* ``period_s`` / ``rate_hz``: the default cycle period the budgets are fractions of;
* ``benches``: per bench ``median_ns``, ``p90_ns``, ``p99_ns``, ``mean_ns``, ``n``, the budgets
  (ns and fraction of the period) and whether they were met;
* ``ratios``: measured ratios against an in-run reference, with their floors;
* ``figures``: other measured values (start-up times, stage breakdowns, profiles).

Timings are in nanoseconds unless a key says otherwise.
"""

from __future__ import annotations

import gc
import json
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from rtctl.runtime.telemetry import jsonable

__all__ = ["BUDGETS", "FUSED_SPEEDUP_MIN", "KERNEL_SPEEDUP_MIN", "FAST_RUN_MEAN_FRAC",
           "WARM_START_MAX_S", "Bench", "assert_budget", "Figures", "Results", "RESULTS",
           "figures_from", "sample_calls", "cpu_model", "machine_info", "RESULTS_DIR"]

RESULTS_DIR = Path(__file__).resolve().parent / "results"

# ----------------------------------------------------------------------------- budgets
# (median, p99) as fractions of the cycle period at the default rate (2 kHz: 500 us).
BUDGETS = {
    # the fused per-cycle call: 2 us median (issue target), 10 us p99
    "fused_step": (0.004, 0.02),
    # the fused call when the allocation is infeasible (3^4 active-set enumeration, bounded):
    # a tenth of the period, and half of it at p99 (a 25 us call's p99 on a shared machine is
    # set by preemption)
    "fused_step_infeasible": (0.1, 0.5),
    # each kernel called on its own from Python (dispatch of up to 18 arrays included); no
    # target was set for these: their sum is bounded by the fused step's budget
    "kernel": (0.01, 0.04),
    # one whole sim cycle: HAL read, step, HAL write, telemetry row: 10 us median (issue target)
    "sim_cycle": (0.02, 0.1),
    # the codec's encode + decode of one cycle's exchange: 10 us (issue target)
    "codec_cycle": (0.02, 0.1),
    # the same with the bytes-level kernels (hal.umac.cycle_codec): 5 us (issue target)
    "codec_cycle_kernels": (0.01, 0.05),
    # one loopback round trip against the card emulator in its own process; the median budget
    # is replaced by hal.umac.exchange_timeout_fraction of the configuration (the backend's own
    # per-exchange deadline, 0.8 by default)
    "emulator_round_trip": (0.8, 1.0),
    # loop lateness in excess of the bare loop's (same wait, no work): (median, p90); the p99
    # is recorded, not asserted: on a shared machine both loops overrun a few cycles in a
    # hundred, and the p99 then measures the other processes, not the loop
    "loop_lateness_excess": (0.01, 0.02),
}
# speed-up of the fused kernel over the plain-NumPy step (issue target), and of each kernel
# over its NumPy piece
FUSED_SPEEDUP_MIN = 20.0
KERNEL_SPEEDUP_MIN = 5.0
# mean wall time per cycle of a fast-mode run (10 s of simulated control): at least 10x faster
# than real time (no target was set; the run adds the supervisor and the loop's bookkeeping to
# the sim cycle, and its mean includes every slow cycle)
FAST_RUN_MEAN_FRAC = 0.1
# process start to the end of the first cycle with the numba cache populated [s]
WARM_START_MAX_S = 2.0


# ----------------------------------------------------------------------------- statistics
@dataclass(frozen=True)
class Figures:
    """Order statistics of one bench's per-call samples [ns]."""

    median: float
    p90: float
    p99: float
    mean: float
    n: int

    def as_dict(self) -> dict:
        return {"median_ns": self.median, "p90_ns": self.p90, "p99_ns": self.p99,
                "mean_ns": self.mean, "n": self.n}


def figures_from(samples_ns) -> Figures:
    """Median, 90th and 99th percentile and mean of ``samples_ns`` (array_like, ns)."""
    x = np.asarray(samples_ns, dtype=np.float64)
    if x.size == 0:
        raise ValueError("samples_ns: empty; at least one sample is needed")
    p50, p90, p99 = np.percentile(x, [50.0, 90.0, 99.0])
    return Figures(float(p50), float(p90), float(p99), float(x.mean()), int(x.size))


def sample_calls(target: Callable, setup: Callable[[], tuple], rounds: int,
                 warmup_rounds: int = 10) -> np.ndarray:
    """Per-call durations [ns] of ``target(*args, **kwargs)``, ``rounds`` times, GC disabled.

    The same method as ``benchmark.pedantic(target, setup=..., iterations=1)``: ``setup()``
    returns ``(args, kwargs)`` and runs outside the timed region before every call; only the
    call sits between the two clock reads (``time.perf_counter_ns``). Used for references
    measured next to a pytest-benchmark bench in the same test.
    """
    if rounds < 1:
        raise ValueError(f"rounds = {rounds!r}: must be >= 1")
    clock = time.perf_counter_ns
    for _ in range(warmup_rounds):
        args, kwargs = setup()
        target(*args, **kwargs)
    out = np.empty(rounds)
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        for i in range(rounds):
            args, kwargs = setup()
            t0 = clock()
            target(*args, **kwargs)
            out[i] = clock() - t0
    finally:
        if enabled:
            gc.enable()
    return out


# ----------------------------------------------------------------------------- machine
def cpu_model() -> str:
    """The ``model name`` line of ``/proc/cpuinfo`` (or the platform's processor string)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _cpu_mhz() -> list[float]:
    try:
        return [float(line.split(":", 1)[1]) for line in
                Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("cpu MHz")]
    except (OSError, ValueError):
        return []


def _current_cpu() -> int | None:
    """CPU the calling process last ran on (field 39 of /proc/self/stat)."""
    try:
        text = Path("/proc/self/stat").read_text()
        return int(text.rsplit(")", 1)[1].split()[36])
    except (OSError, ValueError, IndexError):
        return None


def machine_info() -> dict:
    """Host, OS, CPU model, CPU count, affinity and load average."""
    try:
        affinity = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = []
    try:
        load = list(os.getloadavg())
    except OSError:
        load = []
    return {"hostname": platform.node(), "os": platform.platform(), "machine": platform.machine(),
            "cpu_model": cpu_model(), "cpu_mhz": _cpu_mhz(), "logical_cpus": os.cpu_count(),
            "affinity": affinity, "current_cpu": _current_cpu(), "loadavg": load}


def _versions() -> dict:
    import numba

    import rtctl
    out = {"python": platform.python_version(), "numpy": np.__version__,
           "numba": numba.__version__, "rtctl": getattr(rtctl, "__version__", "unknown")}
    try:
        import pytest_benchmark
        out["pytest_benchmark"] = pytest_benchmark.__version__
    except ImportError:
        pass
    return out


def _git_commit(root: Path) -> str | None:
    """The checked-out commit (read from .git, no git process; a worktree's ``.git`` file
    names its own directory, whose ``commondir`` holds the refs)."""
    try:
        git = root / ".git"
        common = git
        if git.is_file():
            git = Path(git.read_text().split("gitdir:", 1)[1].strip())
            common = git / "commondir"
            common = (git / common.read_text().strip()).resolve() if common.exists() else git
        head = (git / "HEAD").read_text().strip()
        if head.startswith("ref:"):
            name = head.split(None, 1)[1]
            for d in (git, common):
                if (d / name).exists():
                    return (d / name).read_text().strip()
            packed = (common / "packed-refs").read_text().splitlines()
            return next((ln.split()[0] for ln in packed if ln.endswith(" " + name)), None)
        return head
    except (OSError, IndexError):
        return None


def _jsonable(obj: Any) -> Any:
    return jsonable(obj, strict=True)


# ----------------------------------------------------------------------------- the record
@dataclass
class Results:
    """Collects the figures of one session and writes them as JSON."""

    benches: dict = field(default_factory=dict)
    ratios: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    context: dict = field(default_factory=dict)
    started: float = field(default_factory=time.time)
    machine_start: dict = field(default_factory=machine_info)

    def add_bench(self, name: str, fig: Figures, *, period_s: float,
                  median_frac: float | None = None, p99_frac: float | None = None,
                  **extra) -> dict:
        """Record a bench with its budgets (fractions of ``period_s``); returns the entry."""
        period_ns = period_s * 1e9
        entry = fig.as_dict()
        entry["median_frac_of_period"] = fig.median / period_ns
        entry["p99_frac_of_period"] = fig.p99 / period_ns
        if median_frac is not None:
            entry["budget_median_frac"] = median_frac
            entry["budget_median_ns"] = median_frac * period_ns
            entry["median_ok"] = bool(fig.median <= median_frac * period_ns)
        if p99_frac is not None:
            entry["budget_p99_frac"] = p99_frac
            entry["budget_p99_ns"] = p99_frac * period_ns
            entry["p99_ok"] = bool(fig.p99 <= p99_frac * period_ns)
        entry.update(extra)
        self.benches[name] = entry
        return entry

    def add_ratio(self, name: str, value: float, *, floor: float | None = None,
                  ceiling: float | None = None, **extra) -> dict:
        """Record a measured ratio and the floor / ceiling it is asserted against."""
        entry = {"value": float(value)}
        if floor is not None:
            entry.update(floor=floor, ok=bool(value >= floor))
        if ceiling is not None:
            entry.update(ceiling=ceiling, ok=bool(value <= ceiling) and entry.get("ok", True))
        entry.update(extra)
        self.ratios[name] = entry
        return entry

    def add_figure(self, name: str, **values) -> dict:
        """Record any other measured values under ``name``."""
        self.figures.setdefault(name, {}).update(values)
        return self.figures[name]

    def __bool__(self) -> bool:
        return bool(self.benches or self.ratios or self.figures)

    def as_dict(self) -> dict:
        root = Path(__file__).resolve().parents[1]
        return _jsonable({
            "format": 1,
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.started)),
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "wall_s": time.time() - self.started,
            "command": " ".join(getattr(sys, "orig_argv", [Path(sys.executable).name] + sys.argv)),
            "git_commit": _git_commit(root),
            "machine": self.machine_start,
            "loadavg_end": machine_info()["loadavg"],
            "versions": _versions(),
            **self.context,
            "benches": self.benches,
            "ratios": self.ratios,
            "figures": self.figures,
        })

    def write(self, directory: Path = RESULTS_DIR) -> tuple[Path, Path]:
        """Write ``latest.json`` and ``<UTC time>.json`` into ``directory``; returns both paths."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        text = json.dumps(self.as_dict(), indent=1, sort_keys=False) + "\n"
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(self.started))
        stamped = directory / f"{stamp}.json"
        latest = directory / "latest.json"
        for path in (stamped, latest):
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(text)
            os.replace(tmp, path)
        return latest, stamped


#: the session's collector (filled by the benches, written by conftest at session end)
RESULTS = Results()


# ----------------------------------------------------------------------------- bench helper
class Bench:
    """Runs one pytest-benchmark bench with the conventions of this suite and records it.

    ``run(name, target, setup, rounds, budget=...)``: GC collected then disabled, one call per
    round (``iterations=1``), ``setup`` outside the timed region, ``warmup_rounds`` rounds
    first (compilation excluded: every kernel is also called before), then the per-round
    samples are turned into median / p90 / p99 and recorded with the budget.
    ``fractions``: explicit ``(median, p99)`` budgets instead of ``BUDGETS[budget]``.
    ``compiled``: dispatchers whose number of compiled signatures must not change during the
    measurement (nothing compiles in the measured rounds).
    """

    def __init__(self, benchmark, period_s: float) -> None:
        self.benchmark = benchmark
        self.period_s = period_s

    def run(self, name: str, target, setup, rounds: int, *, budget: str | None = None,
            fractions: tuple | None = None, warmup_rounds: int = 50, compiled=(), **extra):
        if getattr(self.benchmark, "disabled", False):
            import pytest
            pytest.skip("pytest-benchmark is disabled (--benchmark-disable): nothing measured")
        before = [len(d.signatures) for d in compiled]
        enabled = gc.isenabled()
        gc.collect()
        gc.disable()
        try:
            self.benchmark.pedantic(target, setup=setup, rounds=rounds, iterations=1,
                                    warmup_rounds=warmup_rounds)
        finally:
            if enabled:
                gc.enable()
        after = [len(d.signatures) for d in compiled]
        samples = np.asarray(self.benchmark.stats.stats.data) * 1e9
        fig = figures_from(samples)
        med, p99 = fractions or (BUDGETS[budget] if budget else (None, None))
        self.benchmark.extra_info.update(median_ns=fig.median, p90_ns=fig.p90, p99_ns=fig.p99)
        entry = RESULTS.add_bench(name, fig, period_s=self.period_s, median_frac=med,
                                  p99_frac=p99, budget=budget, **extra)
        assert before == after, f"{name}: a kernel compiled during the measurement"
        return fig, entry


def assert_budget(name: str, entry: dict, hint: str = "") -> None:
    """Assert the median and p99 budgets of a recorded bench (message with the figures)."""
    text = (f"{name}: median {entry['median_ns'] / 1e3:.3f} us, "
            f"p99 {entry['p99_ns'] / 1e3:.3f} us; "
            f"budget median {entry.get('budget_median_ns', float('nan')) / 1e3:.3f} us "
            f"({entry.get('budget_median_frac')} of the period), p99 "
            f"{entry.get('budget_p99_ns', float('nan')) / 1e3:.3f} us "
            f"({entry.get('budget_p99_frac')} of the period)")
    if hint:
        text += "\n" + hint
    assert entry.get("median_ok", True) and entry.get("p99_ok", True), text


# ----------------------------------------------------------------------------- command line
def main(argv: list[str] | None = None) -> int:
    """``python3 -m benchmarks.report --markdown [JSON] [--table readme|docs|all]``.

    Prints the README / ``docs/benchmarks.md`` tables of one run's record (default
    ``benchmarks/results/latest.json``). Exit 2 when the record cannot be read.
    """
    import argparse
    if __package__:
        from . import tables
    else:
        import tables
    ap = argparse.ArgumentParser(prog="python3 -m benchmarks.report",
                                 description="Render one benchmark run's JSON record.")
    ap.add_argument("json", nargs="?", default=str(RESULTS_DIR / "latest.json"),
                    help="the record (default: benchmarks/results/latest.json)")
    ap.add_argument("--markdown", action="store_true", required=True,
                    help="print the Markdown tables of the README and docs/benchmarks.md")
    ap.add_argument("--table", choices=("readme", "docs", "all"), default="all")
    args = ap.parse_args(argv)
    path = Path(args.json)
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        print(f"cannot read the benchmark record {path}: {exc}", file=sys.stderr)
        return 2
    try:
        shown = str(path.resolve().relative_to(Path(__file__).resolve().parents[1]))
    except ValueError:
        shown = str(path)
    sys.stdout.write(tables.render(rec, shown, args.table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
