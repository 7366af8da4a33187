"""The run record's format: its columns, the compiled row writer :func:`pack_cycle`, the
metadata helpers and :class:`Record`, the rows as read back.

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

import math
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rtctl.model import layout as L
from rtctl.model._jit import kernel

__all__ = [
    "COLUMNS", "OUT_COLUMNS", "NCOL", "COL", "CYC_NAMES", "CYC_SIZE", "Record", "pack_row",
    "pack_cycle", "ROW_BLOCK_END", "versions", "partial_dir_for", "jsonable", "FORMAT_VERSION",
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
_N_HEAD = 9   # CYC_NAMES[:9] come first in a row, the timings after the core outputs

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
assert COLUMNS[:_N_HEAD] == CYC_NAMES[:_N_HEAD]                     # pack_cycle's stores
assert COLUMNS[_C_TIMING:_C_TIMING + CYC_SIZE - _N_HEAD] == CYC_NAMES[_N_HEAD:]


#: :func:`pack_cycle`'s flag (not an ST_* bit): the row completed a block of the record
ROW_BLOCK_END = 1 << 30


@kernel
def pack_cycle(cycle, t_s, dt_s, core_status, hal_read_status, hal_write_status, stop_state,
               missed_total, overruns_total, lateness_ns, read_ns, compute_ns, write_ns,
               wake_late_ns, start_ns, zs, f_cmd, core_out, row, data, header, block):
    """Store one cycle in ``data[row]`` and, when the row ends a block of ``block`` rows, the
    row count in ``header[0]``: the loop's one call per row.

    Parameters
    ----------
    cycle ... start_ns : float
        The per-cycle scalars, named and ordered as ``CYC_NAMES``.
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
    header : (8,) int64
        The record's header; ``header[0]`` (valid rows) set at the end of each block.
    block : int
        Rows per block (>= 1).

    Returns
    -------
    int
        ST_OK, ST_BAD_INPUT if ``row`` is out of range, or :data:`ROW_BLOCK_END` when the row
        completed a block.
    """
    if row < 0 or row >= data.shape[0]:
        return L.ST_BAD_INPUT
    data[row, CYC_CYCLE] = cycle
    data[row, CYC_T] = t_s
    data[row, CYC_DT] = dt_s
    data[row, CYC_CORE_ST] = core_status
    data[row, CYC_HAL_RD] = hal_read_status
    data[row, CYC_HAL_WR] = hal_write_status
    data[row, CYC_STOP] = stop_state
    data[row, CYC_MISSED] = missed_total
    data[row, CYC_OVERRUNS] = overruns_total
    for i in range(4):
        data[row, _C_ZS + i] = zs[i]
        data[row, _C_FCMD + i] = f_cmd[i]
    for i in range(L.OUT_SIZE):
        data[row, _C_OUT + i] = core_out[i]
    data[row, _C_TIMING] = lateness_ns
    data[row, _C_TIMING + 1] = read_ns
    data[row, _C_TIMING + 2] = compute_ns
    data[row, _C_TIMING + 3] = write_ns
    data[row, _C_TIMING + 4] = wake_late_ns
    data[row, _C_TIMING + 5] = start_ns
    data[row, _C_VALID] = 1.0
    if (row + 1) % block == 0:
        header[0] = row + 1
        return ROW_BLOCK_END
    return L.ST_OK


@kernel
def pack_row(cyc, zs, f_cmd, core_out, row, data, header, block):
    """:func:`pack_cycle` with the per-cycle scalars in a (CYC_SIZE,) array ``cyc``, in the
    order of ``CYC_NAMES`` (:meth:`rtctl.runtime.telemetry.Telemetry.append`)."""
    return pack_cycle(cyc[0], cyc[1], cyc[2], cyc[3], cyc[4], cyc[5], cyc[6], cyc[7], cyc[8],
                      cyc[9], cyc[10], cyc[11], cyc[12], cyc[13], cyc[14], zs, f_cmd,
                      core_out, row, data, header, block)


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

