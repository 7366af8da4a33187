"""``rtctl soak``: minutes of real-time ``--hal umac`` against the card emulator, with jitter.

Usage::

    rtctl soak --minutes 10 [--jitter-us 500] [--latency-us 0] [--config FILE]
               [--set KEY=VALUE ...] [--record PATH] [--json PATH] [--max-missed N]
    python -m rtctl.cli.soak --minutes 10 --jitter-us 500

Starts the emulator on a free loopback port with the given reply delay, runs the controller
against it (:mod:`rtctl.runtime.soak`: PD + gravity compensation holding a fixed pose at 100 Hz
unless ``--set`` says otherwise) and prints the deadline misses, the lateness p50 / p99 / p99.9 /
max, the link's round trip and the fault, if any. Ctrl-C ends the run early with a safe stop and the
report. Exit code 0: no fault (and at most ``--max-missed`` missed cycles); 1: a fault or too
many misses; 2: bad arguments or configuration.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from rtctl.cli import (EXIT_FAULT, EXIT_OK, EXIT_USAGE, add_config_option, config_from_args,
                       run_verb, write_err, write_out)

__all__ = ["add_parser", "run", "main"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``soak`` subcommand."""
    p = subparsers.add_parser("soak", help="soak test: real-time UMAC run against the emulator",
                              description=__doc__.split("\n\n")[0] if __doc__ else None)
    _arguments(p)
    return p


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=float, default=10.0,
                   help="run length in minutes (default 10)")
    p.add_argument("--jitter-us", dest="jitter_us", type=float, default=500.0,
                   help="uniform random extra delay of every card reply [us] (default 500)")
    p.add_argument("--latency-us", dest="latency_us", type=float, default=0.0,
                   help="fixed extra delay of every card reply [us] (default 0)")
    add_config_option(p, set_help="override a key after the soak preset, e.g. --set loop.rate_hz=250")
    p.add_argument("--record", metavar="PATH", default="runs/soak.npz",
                   help="record file (.npz; default runs/soak.npz)")
    p.add_argument("--json", dest="json_path", metavar="PATH", default=None,
                   help="also write the report as JSON")
    p.add_argument("--max-missed", dest="max_missed", type=int, default=None,
                   help="fail when more grid cycles than this were missed (default: no limit)")
    p.add_argument("--late-fraction", dest="late_fraction", type=float, default=0.1,
                   help="a cycle waking later than this fraction of a period counts as late")


def _check(args) -> str | None:
    if not (math.isfinite(args.minutes) and args.minutes > 0):
        return f"--minutes = {args.minutes!r}: must be > 0 and finite"
    for name in ("jitter_us", "latency_us"):
        v = getattr(args, name)
        if not (math.isfinite(v) and 0 <= v <= 1e6):
            return f"--{name.replace('_', '-')} = {v!r}: must be in [0, 1e6] (unit us)"
    if args.max_missed is not None and args.max_missed < 0:
        return f"--max-missed = {args.max_missed!r}: must be >= 0"
    if not (0 < args.late_fraction <= 1):
        return f"--late-fraction = {args.late_fraction!r}: must be in (0, 1]"
    return None


def run(args: argparse.Namespace) -> int:
    """Run the soak and print its report; returns the exit code."""
    from hal.interface import HalError
    from rtctl.config.spec import ConfigErrors
    from rtctl.runtime.soak import report_json, soak
    from sim_hal.emulator_process import start_emulator_process

    problem = _check(args)
    if problem:
        write_err(f"rtctl soak: {problem}")
        return EXIT_USAGE
    cfg = config_from_args(args, overrides=[])     # --set goes on after the preset
    try:
        report = soak(cfg, args.minutes, start_emulator=start_emulator_process,
                      jitter_us=args.jitter_us, latency_us=args.latency_us,
                      record_path=args.record, overrides=args.overrides,
                      late_fraction=args.late_fraction, max_missed=args.max_missed)
    except ConfigErrors:               # the --set overrides: rtctl.cli.config_error (exit 2)
        raise
    except ValueError as exc:
        write_err(f"rtctl soak: {exc}")
        return EXIT_USAGE
    except (HalError, RuntimeError) as exc:
        write_err(f"rtctl soak: {type(exc).__name__}: {exc}")
        return EXIT_FAULT
    write_out(report.table())
    if args.json_path:
        with open(args.json_path, "w", encoding="utf-8") as fh:
            json.dump(report_json(report), fh, indent=1)
    return EXIT_OK if report.exit_code == 0 else EXIT_FAULT


def main(argv: list[str] | None = None) -> int:
    """``python -m rtctl.cli.soak``: the same command without the ``rtctl`` front end."""
    from rtctl.logs import configure_logging
    p = argparse.ArgumentParser(prog="rtctl soak", description=__doc__.split("\n\n")[0])
    _arguments(p)
    p.add_argument("--log-json", action="store_true", help="log one JSON object per line")
    args = p.parse_args(argv)
    configure_logging(json=args.log_json, level="info", cache=argv is None)
    return run_verb(run, args, "soak")


if __name__ == "__main__":
    sys.exit(main())
