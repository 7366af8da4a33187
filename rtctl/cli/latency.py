"""``rtctl latency``: how late this machine runs the loop's wait, and which rate it can hold.

Usage::

    rtctl latency [--rate HZ] [--seconds N] [--rt] [--config FILE] [--set KEY=VALUE ...]
                  [--work-us US | --work-from RECORD | --no-work] [--json FILE]

Runs :class:`rtctl.runtime.loop.Loop`'s own wait (absolute deadlines, sleep, then spin for
``loop.spin_window_us``) with a cycle that does nothing, at ``--rate`` (default
``loop.rate_hz``) for ``--seconds``; with ``--rt`` the real-time set-up ``loop.realtime.*``
(SCHED_FIFO, CPU pinning, mlockall, timer slack, GC freeze) is applied as ``rtctl run
--realtime`` applies it. A live histogram line goes to stderr four times a second; the table
(p50 / p99 / p99.9 / max of the wake-up latency and the cycle-start lateness, missed
deadlines, the cycle work and the rate that holds with margin) goes to stdout. The rule is in
:mod:`rtctl.runtime.latency`. Ctrl-C ends the test early; the table then covers the cycles run.
Exit code 0, or 2 on bad arguments or configuration.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from rtctl.cli import (EXIT_FAULT, EXIT_OK, EXIT_USAGE, add_config_option, config_from_args,
                       write_err, write_out)

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``latency`` subcommand."""
    p = subparsers.add_parser(
        "latency", help="latency test of the loop's wait on this machine (like cyclictest)",
        description="Run the loop's own wait with an empty cycle, print a live histogram "
        "(stderr) and a table of wake-up and cycle-start lateness, missed deadlines and the "
        "highest standard rate this machine holds with margin (stdout).")
    p.add_argument("--rate", metavar="HZ", type=float, default=None,
                   help="test rate (default: loop.rate_hz of the configuration)")
    p.add_argument("--seconds", metavar="N", type=float, default=10.0,
                   help="test length in seconds (default: 10)")
    p.add_argument("--rt", action="store_true",
                   help="apply the real-time set-up loop.realtime.* (as rtctl run --realtime)")
    add_config_option(p)
    work = p.add_mutually_exclusive_group()
    work.add_argument("--work-us", metavar="US", type=float, default=None,
                      help="cycle work for the rate rule, in microseconds (instead of measuring)")
    work.add_argument("--work-from", metavar="RECORD", default=None,
                      help="take the cycle work from a run record (e.g. a --hal umac run)")
    work.add_argument("--no-work", action="store_true",
                      help="judge the rate on lateness alone")
    p.add_argument("--work-seconds", metavar="S", type=float, default=1.0,
                   help="length of the measured sim-cycle run (default: 1)")
    p.add_argument("--json", metavar="FILE", default=None, help="also write the result as JSON")
    return p


def _positive(name: str, value, unit: str) -> str | None:
    if value is None:
        return None
    if not (math.isfinite(value) and value > 0):
        return f"rtctl latency: {name} = {value!r}: must be > 0 and finite (unit {unit})"
    return None


def run(args: argparse.Namespace) -> int:
    """Run the latency test; returns the exit code."""
    from rtctl.config.spec import ConfigErrors
    from rtctl.runtime.latency import (MAX_CYCLES, Percentiles, format_table, measure_work,
                                       run_latency, work_from_record)
    from rtctl.runtime.realtime import RtSettings

    for name, value, unit in (("--rate", args.rate, "Hz"), ("--seconds", args.seconds, "s"),
                              ("--work-seconds", args.work_seconds, "s")):
        msg = _positive(name, value, unit)
        if msg:
            write_err(msg)
            return EXIT_USAGE
    if args.work_us is not None and not (math.isfinite(args.work_us) and args.work_us >= 0):
        write_err(f"rtctl latency: --work-us = {args.work_us!r}: must be >= 0 and finite (unit us)")
        return EXIT_USAGE
    try:
        cfg = config_from_args(args)
    except ConfigErrors as exc:
        write_err(str(exc))
        return EXIT_USAGE
    lc = cfg["loop"]
    rate = float(lc["rate_hz"]) if args.rate is None else float(args.rate)
    if rate * args.seconds > MAX_CYCLES:
        write_err(f"rtctl latency: --rate x --seconds = {rate * args.seconds:.0f} cycles: must "
                  f"be <= {MAX_CYCLES}")
        return EXIT_USAGE
    rt = RtSettings.from_config(lc["realtime"], os_level=True) if args.rt else None
    if args.no_work:
        work = None
    elif args.work_us is not None:
        w = args.work_us * 1e3
        work = (Percentiles(1, w, w, w, w), f"--work-us {args.work_us:g}")
    elif args.work_from is not None:
        try:
            work = work_from_record(args.work_from)
        except (FileNotFoundError, ValueError, KeyError) as exc:
            write_err(f"rtctl latency: --work-from = {args.work_from!r}: {exc}")
            return EXIT_USAGE
    else:
        import structlog
        with structlog.testing.capture_logs():       # the sim backend's start-up log
            work = measure_work(cfg, args.work_seconds, rt_settings=rt)
    try:
        result = run_latency(rate, float(args.seconds),
                             spin_window_us=float(lc["spin_window_us"]), rt_settings=rt,
                             work=work, live=sys.stderr, signals=True)
    except ValueError as exc:
        write_err(f"rtctl latency: {exc}")
        return EXIT_USAGE
    write_out(format_table(result))
    if args.json:
        from rtctl.runtime.telemetry import jsonable
        try:
            Path(args.json).write_text(json.dumps(jsonable(result.to_dict(), strict=True),
                                                  indent=1) + "\n")
        except OSError as exc:
            write_err(f"rtctl latency: --json = {args.json!r}: {exc}")
            return EXIT_FAULT
    return EXIT_OK
