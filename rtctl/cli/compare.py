"""``rtctl compare [--config FILE] [--duration S] [--controllers LIST] [--plot PNG] [--set K=V]``.

Runs the offline closed loop (simulated plant, no wall clock) once per controller on the same
configuration and prints the comparison table (max |e_y|, |e_z| after the transient, RMS
contour error, time to converge within 0.1 mm, peak and RMS force, chattering); optionally a
figure. Exit code 0, or 2 for a usage or configuration error.
"""

from __future__ import annotations

import argparse

from rtctl.cli import EXIT_OK, EXIT_USAGE, add_config_option, config_from_args, write_err, write_out

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``compare`` subcommand."""
    parser = subparsers.add_parser(
        "compare", help="compare the controllers in the offline closed loop",
        description=__doc__.split("\n\n")[1] if __doc__ else None)
    add_config_option(parser)
    parser.add_argument("--duration", metavar="S", type=float, default=None,
                        help="simulated seconds per controller (default: loop.duration_s)")
    parser.add_argument("--controllers", metavar="LIST",
                        default="asmc,smc,pd_gravity,computed_torque",
                        help="comma-separated controllers (default: all four)")
    parser.add_argument("--plot", metavar="PNG", default=None, help="also save a figure")
    return parser


def run(args: argparse.Namespace) -> int:
    """Print the comparison table (and save the figure); 0, or 2 for bad input."""
    from rtctl.analysis.compare import compare, comparison_table, plot_comparison

    cfg = config_from_args(args)
    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    if args.duration is not None and not args.duration > 0:
        write_err(f"rtctl compare: --duration = {args.duration!r}: must be > 0 (unit s)")
        return EXIT_USAGE
    try:
        results = compare(cfg, names, args.duration, record=args.plot is not None)
    except ValueError as exc:
        write_err(f"rtctl compare: {exc}")
        return EXIT_USAGE
    write_out(comparison_table(results))
    if args.plot:
        write_out(f"figure: {plot_comparison(results, args.plot)}")
    return EXIT_OK
