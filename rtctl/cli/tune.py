"""``rtctl tune [--config FILE ...] [--rate HZ] [--delay N] [--out PATH] [--jobs N] [--set K=V]``.

Designs the gains of the configured law (Lambda, k; gamma when tune.search.gamma_points > 0)
for a loop rate and a measurement delay: every candidate of a log-spaced grid and its local
refinement must pass the sampled-data gain check with the margin of tune.margin at every
corner of tune.uncertainty; among those, the one with the smallest worst-case tracking error
in the offline closed loop against the same corners is chosen (docs/tuning.md). Prints the
candidates and writes the chosen gains as an overlay (--config base --config PATH). Exit 0
when a candidate passed, 1 when none did (nothing is written), 2 for bad input.
"""

from __future__ import annotations

import argparse
import sys

from rtctl.cli import (EXIT_FAULT, EXIT_OK, EXIT_USAGE, add_config_option, config_from_args,
                       config_paths, write_err, write_out)

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``tune`` subcommand."""
    parser = subparsers.add_parser(
        "tune", help="design the gains for a rate and a delay (gain check + offline closed loop)",
        description=__doc__.split("\n\n")[1] if __doc__ else None)
    add_config_option(parser)
    parser.add_argument("--rate", metavar="HZ", type=float, default=None,
                        help="loop rate to design for (default: loop.rate_hz)")
    parser.add_argument("--delay", metavar="N", type=int, default=None,
                        help="measurement delay in cycles (default: hal.sim.delay_cycles)")
    parser.add_argument("--out", metavar="PATH", default=None,
                        help="overlay to write (default: tuned-<rate>hz-d<delay>.yaml)")
    parser.add_argument("--jobs", metavar="N", type=int, default=None,
                        help="worker processes (default: the local cores)")
    parser.add_argument("--rows", metavar="N", type=int, default=25,
                        help="candidate rows to print (default 25; 0: all)")
    return parser


def _header(result, paths, argv_rates, overrides=()) -> str:
    e, s = result.chosen, result.setup
    cfg_args = " ".join([f"--config {p}" for p in paths] + [f"--set {o}" for o in overrides])
    u = s.base["tune"]["uncertainty"]
    m = s.base["tune"]["margin"]
    return "\n".join([
        f"rtctl tune {cfg_args} {argv_rates}".rstrip(),
        f"gains for {s.base['controller']['type']} ({s.base['controller']['law']} law) at "
        f"{s.rate_hz:g} Hz with {s.delay} cycle(s) of delay",
        "gain check passed at every corner of " + ", ".join(
            f"{k} {list(v)}" for k, v in u.items() if k != "coulomb")
        + f", delays {s.delay}..{s.delay + m['extra_delay_cycles']}: fast-mode radius "
        f"{e.radius:.5f} < {m['max_spectral_radius']:g}",
        f"worst max tracking error {1e3 * e.worst_error:.4f} mm ({e.worst_plant}; coulomb "
        f"{list(u['coulomb'])} N in the simulations), peak force {e.peak_force:.0f} N",
        "use: rtctl run --config BASE --config THIS_FILE",
    ])


def run(args: argparse.Namespace) -> int:
    """Tune, print the table, write the overlay; 0 chosen, 1 none passed, 2 bad input."""
    from rtctl.config.loader import write_overlay
    from rtctl.analysis.tuning.search import candidate_table, overlay_data, tune

    cfg = config_from_args(args)
    try:
        result = tune(cfg, args.rate, args.delay, args.jobs)
    except ValueError as exc:
        write_err(f"rtctl tune: {exc}")
        return EXIT_USAGE
    s = result.setup
    write_out(candidate_table(result, None if args.rows == 0 else args.rows))
    n_pass = sum(e.passed for e in result.evaluations)
    n_ok = sum(e.qualified for e in result.evaluations)
    write_out(f"{len(result.evaluations)} candidates, {n_pass} passed the gain check over the "
              f"uncertainty set, {n_ok} ran every corner without a trip")
    if result.chosen is None:
        write_err(f"rtctl tune: no candidate passed at {s.rate_hz:g} Hz with {s.delay} cycle(s) "
                  "of delay (gain check over tune.uncertainty with tune.margin, then the closed "
                  "loop without a trip); nothing written. Raise the rate, lower the delay, or "
                  "widen tune.search")
        return EXIT_FAULT
    out = args.out or f"tuned-{s.rate_hz:g}hz-d{s.delay}.yaml"
    rates = f"--rate {s.rate_hz:g} --delay {s.delay}"
    path = write_overlay(out, overlay_data(result),
                         header=_header(result, config_paths(args), rates,
                                        getattr(args, "overrides", None) or ()))
    e = result.chosen
    write_out(f"chosen: {result.space.label(e.point)} (worst max error "
              f"{1e3 * e.worst_error:.4f} mm, radius {e.radius:.5f}); overlay: {path}")
    sys.stdout.flush()
    return EXIT_OK
