"""``rtctl plot RUN [--out DIR]``: PNG figures of a run record (see :mod:`rtctl.cli.plotting`).

RUN is a final record (``runs/latest.npz``), a partial one (``runs/latest.partial``), or the
``.npz`` path of a run that is still going or was killed (its partial directory is read).
The figures go to DIR (default: ``<RUN without .npz>_plots/``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rtctl.cli import EXIT_OK, EXIT_USAGE, write_err, write_out

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``plot`` subcommand."""
    p = subparsers.add_parser(
        "plot", help="plot a run record (PNG figures)",
        description="PNG figures of a run record: path, errors, slider forces, sliding "
        "surface s1, control output, estimate of tau_d1 (the paper's Figs. 5-10) and a "
        "loop-timing histogram.")
    p.add_argument("record", metavar="RUN", help="run record (.npz or .partial directory)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (default: <RUN>_plots next to the record)")
    return p


def run(args: argparse.Namespace) -> int:
    """Load the record, write the figures, list them on stdout; returns 0, or 2 on bad input."""
    from rtctl.cli.plotting import plot_record
    from rtctl.runtime.telemetry import load_record

    try:
        rec = load_record(args.record)
    except (FileNotFoundError, ValueError) as exc:
        write_err(f"rtctl plot: {exc}")
        return EXIT_USAGE
    src = Path(args.record)
    stem = src.name[:-4] if src.name.endswith(".npz") else src.name
    out = Path(args.out) if args.out else src.with_name(stem + "_plots")
    try:
        paths = plot_record(rec, out)
    except ValueError as exc:
        write_err(f"rtctl plot: {exc}")
        return EXIT_USAGE
    state = "complete" if rec.complete else "partial"
    write_out(f"{len(rec)} cycles ({state} record) -> {len(paths)} figures in {out}")
    for p in paths:
        write_out(f"  {p}")
    return EXIT_OK
