"""Reading and recovering run records: :func:`load_record`, run names and the recovery of
runs that did not finalise (the writer is :class:`rtctl.runtime.telemetry.Telemetry`, the
format :mod:`rtctl.runtime.record_format`).

Records are never destroyed. A run directory left by a crashed run (its writer's pid, stored in
``meta.json``, is gone) is **recovered**, not deleted: :func:`recover_partial` writes its rows
and metadata to a complete ``.npz`` (``meta["recovered"]`` says when and from where) next to
it, under the name the run would have finalised to (or ``<stem>.recovered-<UTC time>.npz`` if
that exists), and only then removes the directory. :func:`recover_crashed` does this for every
crashed run directory in a folder; the runner calls it at start, ``rtctl recover`` on demand.
A new record on a path whose run directory still exists recovers that directory first.
"""

from __future__ import annotations

import datetime
import json
import os
import shutil
from pathlib import Path

import numpy as np

from rtctl.runtime.record_format import COL, COLUMNS, Record, jsonable, partial_dir_for

__all__ = ["load_record", "recover_partial", "recover_crashed", "crashed_partials",
           "new_run_path", "point_latest"]

_C_VALID = COL["valid"]


def _load_partial(run_dir: Path) -> Record:
    data = np.load(run_dir / "telemetry.npy", mmap_mode="r")
    try:
        header = np.load(run_dir / "header.npy")
        n = int(header[0])
    except (OSError, ValueError):
        n = 0
    valid = data[:, _C_VALID]
    cap = data.shape[0]
    n = min(max(n, 0), cap)
    while n < cap and valid[n] == 1.0:        # rows written after the last header update
        n += 1
    meta: dict = {}
    columns = COLUMNS
    meta_file = run_dir / "meta.json"
    if meta_file.exists():
        try:
            doc = json.loads(meta_file.read_text())
            meta = doc.get("meta", {})
            columns = tuple(doc.get("columns", COLUMNS))
        except (OSError, ValueError):
            pass
    return Record(np.array(data[:n]), columns, meta, complete=False, path=run_dir)



# ----------------------------------------------------------------------------- run names, recovery
def _utc_stamp() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")


def new_run_path(directory: str | os.PathLike, prefix: str = "run") -> Path:
    """A fresh ``<directory>/<prefix>-<UTC time to the microsecond>.npz`` (no file, final or
    partial, of that name exists)."""
    d = Path(directory)
    while True:
        p = d / f"{prefix}-{_utc_stamp()}.npz"
        if not p.exists() and not partial_dir_for(p).exists():
            return p


def point_latest(latest: str | os.PathLike, target: str | os.PathLike) -> Path:
    """Make ``latest`` a relative symlink to ``target`` (atomically). A regular file already at
    ``latest`` (a record of an older layout) is kept: renamed to a run name first."""
    latest, target = Path(latest), Path(target)
    latest.parent.mkdir(parents=True, exist_ok=True)
    if latest.exists() and not latest.is_symlink():
        os.replace(latest, new_run_path(latest.parent, "kept"))
    tmp = latest.with_name(f".{latest.name}.{os.getpid()}.tmp")
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(os.path.relpath(target, latest.parent), tmp)
    os.replace(tmp, latest)
    return latest


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def crashed_partials(directory: str | os.PathLike) -> list[Path]:
    """Run directories (``*.partial`` with ``telemetry.npy``) in ``directory`` whose writer is
    gone: the pid in their ``meta.json`` is neither alive nor this process's."""
    d = Path(directory)
    if not d.is_dir():
        return []
    out = []
    for run_dir in sorted(d.glob("*.partial")):
        if not (run_dir / "telemetry.npy").exists():
            continue
        try:
            pid = int(json.loads((run_dir / "meta.json").read_text()).get("pid", 0))
        except (OSError, ValueError, TypeError):
            pid = 0
        if pid == os.getpid() or _pid_alive(pid):
            continue                          # a run that is still going
        out.append(run_dir)
    return out


def recover_partial(run_dir: str | os.PathLike) -> Path:
    """Turn a run directory into a complete ``.npz`` (every valid row, the metadata known at
    start, ``meta["recovered"]``); the directory is removed only once the file is in place.

    Returns the ``.npz`` written: the run's own final name, or ``<stem>.recovered-<UTC>.npz``
    when a file of that name exists.
    """
    run_dir = Path(run_dir)
    rec = _load_partial(run_dir)
    stem = run_dir.name[:-len(".partial")] if run_dir.name.endswith(".partial") else run_dir.name
    dest = run_dir.with_name(stem + ".npz")
    if dest.exists() or dest.is_symlink():
        dest = run_dir.with_name(f"{stem}.recovered-{_utc_stamp()}.npz")
    meta = dict(rec.meta)
    meta["recovered"] = {"utc": _utc_stamp(), "from": str(run_dir), "rows": len(rec),
                         "note": "the run did not finalise (killed or crashed); every valid "
                                 "row it wrote is kept"}
    tmp = dest.with_name(dest.name + ".tmp.npz")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, data=np.ascontiguousarray(rec.data),
                            columns=np.array(rec.columns), meta=np.array(json.dumps(
                                jsonable(meta))))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, dest)
    shutil.rmtree(run_dir, ignore_errors=True)
    return dest


def recover_crashed(directory: str | os.PathLike) -> list[Path]:
    """:func:`recover_partial` for every :func:`crashed_partials` of ``directory``."""
    return [recover_partial(d) for d in crashed_partials(directory)]


def load_record(path: str | os.PathLike) -> Record:
    """Read a run record: a final ``.npz`` or a partial run directory (``*.partial``).

    Given ``x.npz`` while the partial directory ``x.partial/`` exists, the partial directory
    is read: a newer run on that path is still going, or was killed before it could finalise
    (the directory is removed when a run finalises). ``Record.complete`` tells which it was.

    Raises
    ------
    FileNotFoundError
        If neither exists.
    ValueError
        If the file is not a run record.
    """
    p = Path(path)
    if p.is_symlink():                    # runs/latest.npz -> run-<time>.npz
        p = p.parent / os.readlink(p)
    partial = partial_dir_for(p)
    if p.suffix == ".npz" and partial.is_dir() and (partial / "telemetry.npy").exists():
        return _load_partial(partial)     # a newer run is going (or died) on this path
    if p.is_dir():
        if not (p / "telemetry.npy").exists():
            raise ValueError(f"record = {str(p)!r}: a directory without telemetry.npy is not a "
                             "run record")
        return _load_partial(p)
    if p.is_file():
        try:
            with np.load(p, allow_pickle=False) as z:
                data = np.array(z["data"])
                columns = tuple(str(c) for c in z["columns"])
                meta = json.loads(str(z["meta"]))
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"record = {str(p)!r}: not a run record ({exc})") from None
        return Record(data, columns, meta, complete=True, path=p)
    raise FileNotFoundError(f"record = {str(p)!r}: no such file (nor {partial})")
