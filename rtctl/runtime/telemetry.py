"""The run record: one preallocated row per control cycle that survives faults, signals and kills.

While a run is going, rows live in a memory-mapped ``.npy`` file
(:func:`numpy.lib.format.open_memmap`) inside a run directory ``<record>.partial/``::

    telemetry.npy   (capacity, NCOL) float64, every page pre-faulted before the loop starts
    header.npy      (8,) int64: [valid rows, capacity, NCOL, block, format, finalised, 0, 0]
    meta.json       column names, rate, resolved config, versions (written before the loop)

A row is written by one compiled call (:func:`pack_row`), its ``valid`` column last; the
header's row count is stored every ``block_cycles`` rows (a plain memory store, no system
call). Both files are shared mappings, so the rows written so far are in the page cache and
survive a crash, SIGKILL or Ctrl-C of the writing process: :func:`load_record` trusts the
header count and extends it over the following rows whose ``valid`` flag is set.

Each completed block is also handed to the kernel for writeback (``sync_file_range``, which
starts the write and does not wait) by :meth:`Telemetry.flush_blocks`, which the loop calls
in the wait before a deadline, never between a reading and its write.

At the end :meth:`Telemetry.finalize` writes ``<record>.npz`` (``data``, ``columns`` and a
JSON string ``meta``: resolved config, versions, real-time settings applied, the fault record,
loop statistics), optionally ``<record>.csv``, and removes the run directory.

Records are never destroyed. A run directory left by a crashed run (its writer's pid, stored in
``meta.json``, is gone) is **recovered**, not deleted: :func:`recover_partial` writes its rows
and metadata to a complete ``.npz`` (``meta["recovered"]`` says when and from where) next to
it, under the name the run would have finalised to (or ``<stem>.recovered-<UTC time>.npz`` if
that exists), and only then removes the directory. :func:`recover_crashed` does this for every
crashed run directory in a folder; the runner calls it at start, ``rtctl recover`` on demand.
A new record on a path whose run directory still exists recovers that directory first.

Columns (units in the names, as everywhere in the records)
-----------------------------------------------------------
``cycle`` grid index, ``t_s`` (the reading's sample time [s] on the HAL's clock, 0 at the
activation's first reading: the card's servo counter on the UMAC, the plant's grid in the
simulation; :mod:`rtctl.runtime.loop`), ``dt_s`` (the time since the previous reading [s], the
core's ``dt``), ``core_status`` (ST_* bits), ``hal_read_status`` and
``hal_write_status`` (HAL_* bits), ``stop_state`` (0 running, 1 ramping down, 2 stopped),
``missed_total`` and ``overruns_total`` (loop), ``z1_fb_m..z4_fb_m`` (slider positions read),
``F1_cmd_n..F4_cmd_n`` (forces written to the HAL), the core's outputs with units
(``F1_ctrl_n``, ``qd_y_m``, ``q_y_m``, ``e_y_m``, ``s_y_m_s``, ``tau_y_n``, ``tauhat_y_n``, ...;
see :data:`OUT_COLUMNS`), the stage timings ``lateness_ns``, ``read_ns``, ``compute_ns``,
``write_ns``, ``wake_late_ns`` (the wake-up's lateness, before the spin), ``start_ns`` (the
cycle's start on the loop's clock, from the loop's start) and ``valid``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import datetime
import json
import math
import os
import platform
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rtctl.model import layout as L
from rtctl.model._jit import kernel

__all__ = [
    "COLUMNS", "OUT_COLUMNS", "NCOL", "CYC_SIZE", "Telemetry", "Record", "load_record",
    "pack_row", "versions", "partial_dir_for", "FORMAT_VERSION", "recover_partial",
    "recover_crashed", "crashed_partials", "new_run_path", "point_latest",
]

FORMAT_VERSION = 1

# ----------------------------------------------------------------------------- columns
_UNITS_LIN = {"y": "m", "z": "m", "b": "rad"}


def _out_column(name: str) -> str:
    """Record name (with unit) of a core output slot named in rtctl.model.layout.OUT_NAMES."""
    if name[0] == "F" and name[1:].isdigit():
        return f"{name}_ctrl_n"
    base, _, axis = name.rpartition("_")
    lin = _UNITS_LIN.get(axis, "")
    if base in ("qd", "q", "e"):
        return f"{name}_{lin}"
    if base in ("qd_dot", "qdot", "s"):
        return f"{name}_{lin}_s"
    if base == "qd_ddot":
        return f"{name}_{lin}_s2"
    if base in ("tau", "tauhat"):
        return f"{name}_{'nm' if axis == 'b' else 'n'}"
    simple = {"ec": "ec_m", "fk_res": "fk_res_m", "alloc_err": "alloc_err_n", "alpha": "alpha_rad"}
    return simple.get(name, name)


OUT_COLUMNS = tuple(_out_column(n) for n in L.OUT_NAMES)

# per-cycle scalars filled by the loop into a (CYC_SIZE,) float64 array, in this order
CYC_NAMES = ("cycle", "t_s", "dt_s", "core_status", "hal_read_status", "hal_write_status",
             "stop_state", "missed_total", "overruns_total",
             "lateness_ns", "read_ns", "compute_ns", "write_ns", "wake_late_ns", "start_ns")
CYC_SIZE = len(CYC_NAMES)
(CYC_CYCLE, CYC_T, CYC_DT, CYC_CORE_ST, CYC_HAL_RD, CYC_HAL_WR, CYC_STOP, CYC_MISSED,
 CYC_OVERRUNS, CYC_LATE, CYC_READ, CYC_COMPUTE, CYC_WRITE, CYC_WAKE, CYC_START) = range(CYC_SIZE)
_N_HEAD = 9   # CYC_NAMES[:9] come first in a row, the four timings after the core outputs

COLUMNS = (
    CYC_NAMES[:_N_HEAD]
    + tuple(f"z{i}_fb_m" for i in range(1, 5))
    + tuple(f"F{i}_cmd_n" for i in range(1, 5))
    + OUT_COLUMNS
    + CYC_NAMES[_N_HEAD:]
    + ("valid",)
)
NCOL = len(COLUMNS)
COL = {name: i for i, name in enumerate(COLUMNS)}
_C_ZS = COL["z1_fb_m"]
_C_FCMD = COL["F1_cmd_n"]
_C_OUT = COL[OUT_COLUMNS[0]]
_C_TIMING = COL["lateness_ns"]
_C_VALID = COL["valid"]
assert len(set(COLUMNS)) == NCOL


@kernel
def pack_row(cyc, zs, f_cmd, core_out, row, data):
    """Copy one cycle into ``data[row]`` (``valid`` written last).

    Parameters
    ----------
    cyc : (CYC_SIZE,) float64
        Per-cycle scalars in the order of ``CYC_NAMES``.
    zs : (4,) float64
        Slider positions read from the HAL [m].
    f_cmd : (4,) float64
        Forces written to the HAL [N].
    core_out : (OUT_SIZE,) float64
        The core's output vector.
    row : int
        Row to fill; ignored (status ST_BAD_INPUT) when outside ``data``.
    data : (capacity, NCOL) float64
        The record, modified in place.

    Returns
    -------
    int
        ST_OK, or ST_BAD_INPUT if ``row`` is out of range.
    """
    if row < 0 or row >= data.shape[0]:
        return L.ST_BAD_INPUT
    for i in range(_N_HEAD):
        data[row, i] = cyc[i]
    for i in range(4):
        data[row, _C_ZS + i] = zs[i]
        data[row, _C_FCMD + i] = f_cmd[i]
    for i in range(L.OUT_SIZE):
        data[row, _C_OUT + i] = core_out[i]
    for i in range(CYC_SIZE - _N_HEAD):
        data[row, _C_TIMING + i] = cyc[_N_HEAD + i]
    data[row, _C_VALID] = 1.0
    return L.ST_OK


# ----------------------------------------------------------------------------- metadata, paths
def versions() -> dict[str, str]:
    """Versions of the interpreter and of the numerical stack, for the record's metadata."""
    import numba

    import rtctl
    return {"python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "rtctl": rtctl.__version__,
            "platform": platform.platform()}


def partial_dir_for(record_path: str | os.PathLike) -> Path:
    """The run directory used while recording ``record_path`` (``x.npz`` -> ``x.partial/``)."""
    p = Path(record_path)
    stem = p.name[:-4] if p.name.endswith(".npz") else p.name
    return p.with_name(stem + ".partial")


def jsonable(obj: Any, *, strict: bool = False) -> Any:
    """``obj`` as plain JSON types (numpy scalars and arrays, tuples, paths converted).

    ``strict=True`` also writes non-finite floats as strings ("nan", "inf"), for readers that
    accept only standard JSON; otherwise they stay floats (``json`` writes NaN / Infinity).
    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v, strict=strict) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, strict=strict) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist(), strict=strict)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return str(v) if strict and not math.isfinite(v) else v
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return repr(obj)


# ----------------------------------------------------------------------------- writer
class Telemetry:
    """Preallocated per-cycle record (memory-mapped when ``record_path`` is given).

    Parameters
    ----------
    record_path : path or None
        Final ``.npz`` path; None keeps the record in memory only (no files).
    capacity : int
        Maximum number of rows (cycles) in the run, >= 1.
    block_cycles : int
        The header's row count is updated every this many rows, >= 1.
    meta : dict, optional
        Metadata known at start (config, rate, versions); written to ``meta.json`` at once.
    """

    def __init__(self, record_path: str | os.PathLike | None, capacity: int, *,
                 block_cycles: int = 4096, meta: dict | None = None) -> None:
        if not isinstance(capacity, (int, np.integer)) or capacity < 1:
            raise ValueError(f"capacity = {capacity!r}: must be an integer >= 1")
        if not isinstance(block_cycles, (int, np.integer)) or block_cycles < 1:
            raise ValueError(f"block_cycles = {block_cycles!r}: must be an integer >= 1")
        self.capacity = int(capacity)
        self.block = int(block_cycles)
        self.meta: dict = dict(meta or {})
        self.n = 0
        self.record_path = None if record_path is None else Path(record_path)
        self.run_dir: Path | None = None
        self.final_path: Path | None = None
        self._mm = None
        self._hdr = None
        self._fd = -1
        self._flushed_rows = 0
        self.flush_due = False       # a block completed and was not handed to writeback yet
        self.recovered: list[Path] = []
        if self.record_path is None:
            self.data = np.zeros((self.capacity, NCOL))
            self.header = np.zeros(8, dtype=np.int64)
        else:
            self._open_files()
        self.header[1:6] = (self.capacity, NCOL, self.block, FORMAT_VERSION, 0)
        self.data.fill(0.0)          # pre-fault every page before the loop starts
        self.header[0] = 0           # (and the header's)
        self._cyc = np.zeros(CYC_SIZE)
        self._z4 = np.zeros(4)
        self._o = np.zeros(L.OUT_SIZE)

    def _open_files(self) -> None:
        run_dir = partial_dir_for(self.record_path)
        if run_dir.exists():      # an earlier run on this path did not finalise: keep its rows
            if (run_dir / "telemetry.npy").exists():
                self.recovered.append(recover_partial(run_dir))
            else:
                shutil.rmtree(run_dir)          # no rows in it: nothing to keep
        run_dir.mkdir(parents=True)
        self.run_dir = run_dir
        self._mm = np.lib.format.open_memmap(run_dir / "telemetry.npy", mode="w+",
                                             dtype=np.float64, shape=(self.capacity, NCOL))
        self._hdr = np.lib.format.open_memmap(run_dir / "header.npy", mode="w+",
                                              dtype=np.int64, shape=(8,))
        # plain ndarray views over the shared mappings: what the compiled kernel writes into
        self.data = self._mm.view(np.ndarray)
        self.header = self._hdr.view(np.ndarray)
        self._offset = int(self._mm.offset)
        self._row_bytes = NCOL * 8
        try:
            self._fd = os.open(run_dir / "telemetry.npy", os.O_RDWR)
        except OSError:
            self._fd = -1
        self._write_meta_json()

    def _write_meta_json(self) -> None:
        if self.run_dir is None:
            return
        doc = {"columns": list(COLUMNS), "format": FORMAT_VERSION, "pid": os.getpid(),
               "meta": jsonable(self.meta)}
        tmp = self.run_dir / "meta.json.tmp"
        tmp.write_text(json.dumps(doc, indent=1))
        os.replace(tmp, self.run_dir / "meta.json")

    # -- before the loop -------------------------------------------------------------
    def warm_up(self) -> None:
        """Compile :func:`pack_row` with the very arrays the loop uses, then clear row 0."""
        pack_row(self._cyc, self._z4, self._z4, self._o, 0, self.data)
        self.data[0, :] = 0.0

    # -- in the cycle ------------------------------------------------------------------
    def append(self, cyc: np.ndarray, zs: np.ndarray, f_cmd: np.ndarray,
               core_out: np.ndarray) -> int:
        """Store one cycle; returns the row index, or -1 when the record is full."""
        i = self.n
        if i >= self.capacity:
            return -1
        pack_row(cyc, zs, f_cmd, core_out, i, self.data)
        i += 1
        self.n = i
        if i % self.block == 0:
            self.header[0] = i
            self.flush_due = True
        return i - 1

    def flush_blocks(self) -> None:
        """Start the writeback of the rows completed since the last call and of the header
        (``sync_file_range(SYNC_FILE_RANGE_WRITE)``: queued, not waited for). For the wait
        before a deadline; costs one or two system calls, allocates nothing."""
        self.flush_due = False
        fd = self._fd
        if fd < 0:
            return
        lo, hi = self._flushed_rows, int(self.header[0])
        if hi > lo:
            _start_writeback(fd, self._offset + lo * self._row_bytes, (hi - lo) * self._row_bytes)
            self._flushed_rows = hi

    @property
    def full(self) -> bool:
        return self.n >= self.capacity

    # -- after the loop ----------------------------------------------------------------
    def flush(self) -> None:
        """Store the row count and push the mapped pages to disk (not for the cycle)."""
        self.header[0] = self.n
        if self._mm is not None:
            self._mm.flush()
            self._hdr.flush()

    def rows(self) -> np.ndarray:
        """The valid rows so far, (n, NCOL) (a view)."""
        return self.data[: self.n]

    def record(self) -> "Record":
        """The rows so far as a :class:`Record` (copy), with the metadata known so far."""
        return Record(self.rows().copy(), COLUMNS, dict(self.meta), complete=False,
                      path=self.final_path)

    def finalize(self, meta: dict | None = None, *, csv: bool = False) -> Path | None:
        """Write the final ``.npz`` (and CSV on request), remove the run directory.

        Idempotent; returns the ``.npz`` path (None for an in-memory record). If writing the
        npz fails, the run directory is left in place (:func:`load_record` reads it).
        """
        if meta:
            self.meta.update(meta)
        self.header[0] = self.n
        if self.record_path is None:
            return None
        if self.final_path is not None:
            return self.final_path
        self.flush()
        self._write_meta_json()
        path = self.record_path
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        meta_json = json.dumps(jsonable(self.meta))
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, data=np.ascontiguousarray(self.rows()),
                                columns=np.array(COLUMNS), meta=np.array(meta_json))
        os.replace(tmp, path)
        if csv:
            csv_path = path.with_suffix(".csv")
            np.savetxt(csv_path, self.rows(), delimiter=",", header=",".join(COLUMNS),
                       comments="", fmt="%.17g")
        self.final_path = path
        self.close()
        if self.run_dir is not None and self.run_dir.exists():
            shutil.rmtree(self.run_dir, ignore_errors=True)
        return path

    def close(self) -> None:
        """Replace the mappings by an in-memory copy of the rows; no appends afterwards."""
        if self._fd >= 0:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = -1
        if self._mm is not None:
            self._mm.flush()
            self._hdr.flush()
            self.data = np.array(self.data[: self.n])
            self.header = np.array(self.header)
            self.capacity = self.n
        self._mm = None
        self._hdr = None


# ----------------------------------------------------------------------------- reader
@dataclass
class Record:
    """A run record: ``data`` (n, NCOL), column names, metadata.

    ``rec["e_y_m"]`` is one column; ``rec.cols("F", "_cmd_n")`` stacks ``F1_cmd_n..F4_cmd_n``.
    ``complete`` is True for a finalised ``.npz``, False for a partial memmap.
    """

    data: np.ndarray
    columns: tuple[str, ...]
    meta: dict = field(default_factory=dict)
    complete: bool = True
    path: Path | None = None

    def __post_init__(self) -> None:
        self.columns = tuple(self.columns)
        self._index = {c: i for i, c in enumerate(self.columns)}

    def __len__(self) -> int:
        return int(self.data.shape[0])

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self._index[name]]
        except KeyError:
            raise KeyError(f"no column {name!r} in the record (columns: "
                           f"{', '.join(self.columns[:12])}, ...)") from None

    def cols(self, prefix: str, suffix: str = "", names: Sequence[str] = ("1", "2", "3", "4")
             ) -> np.ndarray:
        """Columns ``prefix + n + suffix`` for n in ``names`` stacked as (n_rows, len(names))."""
        return np.column_stack([self[f"{prefix}{n}{suffix}"] for n in names])

    @property
    def fault(self) -> dict | None:
        return self.meta.get("fault")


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


# ----------------------------------------------------------------------------- writeback
_SYNC_FILE_RANGE_WRITE = 2


def _writeback_fn():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.sync_file_range
    except (OSError, AttributeError):
        return None
    fn.argtypes = (ctypes.c_int, ctypes.c_int64, ctypes.c_int64, ctypes.c_uint)
    fn.restype = ctypes.c_int
    return fn


_SYNC_RANGE = _writeback_fn()


def _start_writeback(fd: int, offset: int, nbytes: int) -> None:
    if _SYNC_RANGE is not None:
        _SYNC_RANGE(fd, offset, nbytes, _SYNC_FILE_RANGE_WRITE)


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
