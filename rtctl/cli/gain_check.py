"""``rtctl gain-check [--config FILE] [--delay N] [--rate HZ] [--set KEY=VALUE ...]``.

Linearises the sampled control loop at every ``gain_check.poses`` entry (see
:mod:`rtctl.analysis.gaincheck`) and prints the spectral radii and the verdict; on a failure
also the minimum stable rate. Exit code 0 when the check passes, 1 when it fails, 2 for a
usage or configuration error.
"""

from __future__ import annotations

import argparse

from rtctl.cli import (EXIT_FAULT, EXIT_OK, EXIT_USAGE, add_config_option, config_from_args,
                       write_err, write_out)

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``gain-check`` subcommand."""
    parser = subparsers.add_parser(
        "gain-check", help="sampled-data stability check of the gains at the loop rate",
        description=__doc__.split("\n\n")[1] if __doc__ else None)
    add_config_option(parser)
    parser.add_argument("--delay", metavar="N", type=int, default=None,
                        help="measurement delay in cycles (default: hal.sim.delay_cycles)")
    parser.add_argument("--rate", metavar="HZ", type=float, default=None,
                        help="loop rate to check (default: loop.rate_hz)")
    return parser


def run(args: argparse.Namespace) -> int:
    """Print the gain-check table; 0 passes, 1 fails, 2 bad input."""
    from rtctl.analysis.gaincheck import check_gains, minimum_stable_rate

    cfg = config_from_args(args)
    try:
        report = check_gains(cfg, args.delay, args.rate)
    except ValueError as exc:
        write_err(f"rtctl gain-check: {exc}")
        return EXIT_USAGE
    if not report.ok:
        report.min_rate_hz = minimum_stable_rate(cfg, report.delay_cycles)
    write_out(report.table())
    write_out("verdict: " + ("stable" if report.ok else "UNSTABLE at this rate and delay"))
    return EXIT_OK if report.ok else EXIT_FAULT
