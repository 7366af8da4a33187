"""``rtctl recover [PATH]``: turn the records of runs that did not finalise into complete files.

Usage::

    rtctl recover              # every crashed run directory under runs/
    rtctl recover runs/x.partial
    rtctl recover runs/x.npz   # the run directory of that record, if it is left over

A run killed before it could finalise (SIGKILL, power loss, a crash) leaves its rows in
``<record>.partial/``. This writes them, with the metadata known at the start, to a complete
``.npz`` (``rtctl.runtime.telemetry.recover_partial``) and prints each file written. A run directory
whose writer is still running is left alone. ``rtctl run`` does the same at start for the
folder it records into. Exit code 0 (also when there was nothing to recover), 1 if a directory
could not be read, 2 if PATH does not exist.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rtctl.cli import EXIT_FAULT, EXIT_OK, EXIT_USAGE, write_err, write_out

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``recover`` subcommand."""
    p = subparsers.add_parser(
        "recover", help="recover the records of runs that did not finalise",
        description="Write the rows of crashed runs' <record>.partial/ directories to "
        "complete .npz records (never deleting a row).")
    p.add_argument("path", metavar="PATH", nargs="?", default="runs",
                   help="a folder (default: runs), a run directory (*.partial) or a record "
                   "(.npz) whose run directory is left over")
    return p


def run(args: argparse.Namespace) -> int:
    """Recover; returns the exit code."""
    from rtctl.runtime.telemetry import crashed_partials, partial_dir_for, recover_partial

    p = Path(args.path)
    if p.suffix == ".npz" and not p.name.endswith(".partial"):
        p = partial_dir_for(p.parent / p.resolve().name if p.is_symlink() else p)
    if (p / "telemetry.npy").exists():
        targets = [p]
    elif p.is_dir():
        targets = crashed_partials(p)
    else:
        write_err(f"rtctl recover: PATH = {str(args.path)!r}: no such folder, run directory "
                  "or left-over record")
        return EXIT_USAGE
    if not targets:
        write_out(f"nothing to recover in {p}")
        return EXIT_OK
    code = EXIT_OK
    for d in targets:
        try:
            out = recover_partial(d)
        except (OSError, ValueError) as exc:
            write_err(f"rtctl recover: {d}: {exc}")
            code = EXIT_FAULT
            continue
        write_out(f"recovered {d} -> {out}")
    return code
