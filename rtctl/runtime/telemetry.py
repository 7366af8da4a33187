"""The run record: one preallocated row per control cycle that survives faults, signals and kills.

While a run is going, rows live in a memory-mapped ``.npy`` file
(:func:`numpy.lib.format.open_memmap`) inside a run directory ``<record>.partial/``::

    telemetry.npy   (capacity, NCOL) float64, every page pre-faulted before the loop starts
    header.npy      (8,) int64: [valid rows, capacity, NCOL, block, format, finalised, 0, 0]
    meta.json       column names, rate, resolved config, versions (written before the loop)

A row is written by one compiled call (:func:`pack_cycle`), its ``valid`` column last; the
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

The format (columns, :func:`pack_row`, :class:`Record`) is :mod:`rtctl.runtime.record_format`;
reading and recovery (:func:`load_record`, :func:`recover_crashed`) :mod:`rtctl.runtime.records`.
This module re-exports both, so ``telemetry.COL``, ``telemetry.load_record`` keep working.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import shutil
from pathlib import Path

import numpy as np

from rtctl.model import layout as L
from rtctl.model._jit import compiled_entry
from rtctl.runtime.record_format import (  # noqa: F401 - re-exported: the record's names
    COL, COLUMNS, CYC_CORE_ST, CYC_CYCLE, CYC_COMPUTE, CYC_DT, CYC_HAL_RD, CYC_HAL_WR, CYC_LATE,
    CYC_MISSED, CYC_NAMES, CYC_OVERRUNS, CYC_READ, CYC_SIZE, CYC_START, CYC_STOP, CYC_T,
    CYC_WAKE, CYC_WRITE, FORMAT_VERSION, NCOL, OUT_COLUMNS, ROW_BLOCK_END, Record, jsonable,
    pack_cycle, pack_row, partial_dir_for, versions)
from rtctl.runtime.records import (  # noqa: F401 - re-exported
    crashed_partials, load_record, new_run_path, point_latest, recover_crashed,
    recover_partial)

__all__ = [
    "COLUMNS", "OUT_COLUMNS", "NCOL", "CYC_SIZE", "Telemetry", "Record", "load_record",
    "pack_row", "versions", "partial_dir_for", "FORMAT_VERSION", "recover_partial",
    "recover_crashed", "crashed_partials", "new_run_path", "point_latest",
]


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
        """Compile (or load) :func:`pack_row` and :func:`pack_cycle` (float scalars, arrays of
        the loop's types); row -1: nothing is written."""
        pack_row(self._cyc, self._z4, self._z4, self._o, -1, self.data, self.header,
                 self.block)
        pack_cycle(*self._cyc, self._z4, self._z4, self._o, -1, self.data, self.header,
                   self.block)

    def cycle_writer(self, zs: np.ndarray, f_cmd: np.ndarray, core_out: np.ndarray):
        """The loop's row writer for these very arrays: ``put(*scalars) -> row`` stores one
        cycle (the ``CYC_NAMES`` scalars, then ``zs``, ``f_cmd`` and ``core_out`` as they are
        at the call) like :meth:`append`; -1 when the record is full.

        It calls :func:`pack_cycle`'s compiled entry for exactly these arrays (float scalars:
        ints are taken as floats): no array of scalars to fill, no matching of 22 argument
        types per row. :meth:`warm_up` first, or the first call compiles. (22, not 20: CPython
        3.11 parks up to 2000 freed 20-tuples, the argument tuple of a 20-argument call, so
        such a call keeps a new block per call for its first 2000 calls.)
        """
        data, header, block = self.data, self.header, self.block
        args = (0.0,) * CYC_SIZE + (zs, f_cmd, core_out, -1, data, header, block)
        pack_cycle(*args)                 # compiled (or loaded) now, not in the cycle; row -1
        pack = compiled_entry(pack_cycle, args) or pack_cycle

        def put(cycle, t_s, dt_s, core_st, hal_rd, hal_wr, stop, missed, overruns, late,
                read, compute, write, wake, start) -> int:
            i = self.n
            if i >= self.capacity:        # (also after close(): capacity = n)
                return -1
            if pack(cycle, t_s, dt_s, core_st, hal_rd, hal_wr, stop, missed, overruns, late,
                    read, compute, write, wake, start, zs, f_cmd, core_out, i, data, header,
                    block) == ROW_BLOCK_END:
                self.flush_due = True
            self.n = i + 1
            return i
        return put

    def append(self, cyc: np.ndarray, zs: np.ndarray, f_cmd: np.ndarray,
               core_out: np.ndarray) -> int:
        """Store one cycle; returns the row index, or -1 when the record is full."""
        i = self.n
        if i >= self.capacity:
            return -1
        if pack_row(cyc, zs, f_cmd, core_out, i, self.data, self.header,
                    self.block) == ROW_BLOCK_END:
            self.flush_due = True
        self.n = i + 1
        return i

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

