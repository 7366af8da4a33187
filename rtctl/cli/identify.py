"""``rtctl identify --hal sim|umac [--config FILE ...] [--set KEY=VALUE ...] [--output PATH]``.

Runs the excitation (``identify.excitation``: sums of sines on every axis within the limits,
tracked by the configured controller through the same path as ``rtctl run``), records each
run under ``identify.record_dir``, fits the base parameters of ``J^T F = Y theta`` by weighted
least squares, validates them on a second trajectory and prints the table. The overlay with
the identified ``machine.*`` keys is written to ``identify.output`` (or ``--output``) only
when every check of ``identify.checks`` passes. Exit code 0 when the fit passes, 1 when a
check fails or a run did not end normally, 2 for a usage or configuration error.
See ``docs/identification.md``.
"""

from __future__ import annotations

import argparse
import json

from rtctl.cli import (EXIT_FAULT, EXIT_OK, EXIT_USAGE, add_config_option, add_hal_option,
                       config_from_args, write_err, write_out)

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``identify`` subcommand."""
    parser = subparsers.add_parser(
        "identify", help="fit the machine's dynamic parameters from excitation runs",
        description=__doc__.split("\n\n")[1] if __doc__ else None)
    add_config_option(parser)
    add_hal_option(parser)
    parser.add_argument("--output", metavar="PATH", default=None,
                        help="overlay to write (default: identify.output)")
    parser.add_argument("--json", metavar="FILE", default=None,
                        help="also write the fit's figures as JSON")
    return parser


def run(args: argparse.Namespace) -> int:
    """Identify, print the table; 0 when the fit passes its checks."""
    from rtctl.bringup.identify import IdentifyError, identify
    from rtctl.logs import get_logger

    overrides = list(args.overrides or [])
    if args.output is not None:
        overrides.append(f"identify.output={args.output}")
    cfg = config_from_args(args, overrides)
    try:
        result = identify(cfg, args.hal, log=get_logger("rtctl.identify", backend=args.hal))
    except IdentifyError as exc:
        write_err(f"rtctl identify: {exc}")
        return EXIT_FAULT
    except ValueError as exc:
        write_err(f"rtctl identify: {exc}")
        return EXIT_USAGE
    write_out(result.table())
    if args.json is not None:
        doc = {"fit": result.fit.to_dict(), "design_condition": result.design_condition,
               "excitation": [s.to_dict() for s in result.excitation],
               "validation": [s.to_dict() for s in result.validation],
               "overlay": result.overlay,
               "records": [None if p is None else str(p) for p in result.records]}
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1)
    if result.overlay_path is not None:
        write_out(f"overlay written: {result.overlay_path}")
    elif not result.fit.passed:
        write_out("overlay NOT written: a check failed")
    return EXIT_OK if result.fit.passed else EXIT_FAULT
