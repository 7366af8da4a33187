"""The run record: row packing by name, block-wise header, crash survival, npz/CSV round trip."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from rtctl.model import layout as L
from rtctl.runtime import telemetry as T


def _cycle_inputs(rng, k):
    """Seeded per-cycle inputs (cyc, zs, f_cmd, out) for row k."""
    cyc = rng.normal(size=T.CYC_SIZE)
    cyc[0] = k
    return cyc, rng.normal(size=4), rng.normal(size=4), rng.normal(size=L.OUT_SIZE)


def test_columns_are_unique_named_with_units_and_cover_every_output():
    assert len(set(T.COLUMNS)) == T.NCOL == len(T.COLUMNS)
    assert len(T.OUT_COLUMNS) == L.OUT_SIZE
    for name in ("t_s", "F1_cmd_n", "F4_cmd_n", "z1_fb_m", "e_y_m", "e_b_rad", "s_y_m_s",
                 "tau_b_nm", "tauhat_y_n", "F1_ctrl_n", "lateness_ns", "compute_ns", "valid"):
        assert name in T.COLUMNS
    assert T.COLUMNS[-1] == "valid"


def _writer(tel):
    """``append``-like function over :meth:`Telemetry.cycle_writer` (the loop's writer): the
    arrays are its own, filled before each call."""
    zs, f, out = np.zeros(4), np.zeros(4), np.zeros(L.OUT_SIZE)
    put = tel.cycle_writer(zs, f, out)

    def append(cyc, zs_k, f_k, out_k):
        zs[:], f[:], out[:] = zs_k, f_k, out_k
        return put(*cyc.tolist())
    return append


@pytest.mark.parametrize("writer", ["append", "cycle_writer"])
def test_pack_row_puts_every_value_under_its_name(writer):
    rng = np.random.default_rng(1)
    tel = T.Telemetry(None, 8)
    tel.warm_up()
    append = tel.append if writer == "append" else _writer(tel)
    rows = [_cycle_inputs(rng, k) for k in range(5)]
    for k, r in enumerate(rows):
        assert append(*r) == k
    rec = tel.record()
    assert len(rec) == 5
    for k, (cyc, zs, f, out) in enumerate(rows):
        for i, name in enumerate(T.CYC_NAMES):
            assert rec[name][k] == cyc[i]
        for i in range(4):
            assert rec[f"z{i + 1}_fb_m"][k] == zs[i]
            assert rec[f"F{i + 1}_cmd_n"][k] == f[i]
            assert rec[f"F{i + 1}_ctrl_n"][k] == out[L.OUT_F + i]
        for a, axis in enumerate("yzb"):
            assert rec[T.OUT_COLUMNS[L.SIG_E + a]][k] == out[L.SIG_E + a]
            assert rec[T.OUT_COLUMNS[L.SIG_TAUHAT + a]][k] == out[L.SIG_TAUHAT + a]
        assert rec["e_y_m"][k] == out[L.SIG_E]
        assert rec["s_z_m_s"][k] == out[L.SIG_S + 1]
        assert rec["valid"][k] == 1.0


def test_capacity_full_append_refused_and_bad_arguments_raise():
    tel = T.Telemetry(None, 2)
    r = _cycle_inputs(np.random.default_rng(2), 0)
    assert tel.append(*r) == 0 and tel.append(*r) == 1
    assert tel.append(*r) == -1 and tel.full and tel.n == 2
    with pytest.raises(ValueError, match="capacity = 0"):
        T.Telemetry(None, 0)
    with pytest.raises(ValueError, match="block_cycles = -1"):
        T.Telemetry(None, 4, block_cycles=-1)
    assert T.pack_row(*r, 5, tel.data, tel.header, tel.block) == L.ST_BAD_INPUT
    put = _writer(T.Telemetry(None, 2))
    assert put(*r) == 0 and put(*r) == 1 and put(*r) == -1


@pytest.mark.parametrize("writer", ["append", "cycle_writer"])
def test_header_count_and_writeback_flag_move_in_blocks(writer):
    rng = np.random.default_rng(5)
    tel = T.Telemetry(None, 40, block_cycles=16)
    tel.warm_up()
    append = tel.append if writer == "append" else _writer(tel)
    for k in range(37):
        append(*_cycle_inputs(rng, k))
        assert tel.header[0] == 16 * ((k + 1) // 16) and tel.n == k + 1
        assert tel.flush_due == ((k + 1) % 16 == 0)
        tel.flush_due = False             # (what flush_blocks does)


def test_header_count_moves_in_blocks_and_partial_load_recovers_the_rest(tmp_path):
    rng = np.random.default_rng(3)
    path = tmp_path / "run.npz"
    tel = T.Telemetry(path, 100, block_cycles=16, meta={"rate_hz": 2000.0})
    tel.warm_up()
    rows = [_cycle_inputs(rng, k) for k in range(37)]
    for k, r in enumerate(rows):
        tel.append(*r)
        assert tel.header[0] == 16 * ((k + 1) // 16)
    run_dir = T.partial_dir_for(path)
    assert (run_dir / "telemetry.npy").exists()
    rec = T.load_record(path)          # the npz does not exist yet: the partial is read
    assert not rec.complete and len(rec) == 37
    assert rec.meta["rate_hz"] == 2000.0
    np.testing.assert_array_equal(rec["F3_cmd_n"], [r[2][2] for r in rows])
    tel.finalize({"fault": None})


def test_finalize_writes_npz_csv_with_metadata_and_removes_partial(tmp_path):
    rng = np.random.default_rng(4)
    path = tmp_path / "sub" / "x.npz"
    tel = T.Telemetry(path, 50, block_cycles=8, meta={"config": {"loop": {"rate_hz": 1000.0}}})
    tel.warm_up()
    rows = [_cycle_inputs(rng, k) for k in range(21)]
    for r in rows:
        tel.append(*r)
    out = tel.finalize({"fault": {"source": "core", "names": ["force_limit"]},
                        "versions": T.versions()}, csv=True)
    assert out == path and path.exists()
    assert not T.partial_dir_for(path).exists()
    assert tel.finalize() == path          # idempotent
    rec = T.load_record(path)
    assert rec.complete and len(rec) == 21
    assert rec.fault["names"] == ["force_limit"]
    assert rec.meta["config"]["loop"]["rate_hz"] == 1000.0
    assert set(rec.meta["versions"]) >= {"python", "numpy", "numba", "rtctl"}
    np.testing.assert_array_equal(rec["z2_fb_m"], [r[1][1] for r in rows])
    csv = np.genfromtxt(path.with_suffix(".csv"), delimiter=",", names=True)
    np.testing.assert_array_equal(csv["tau_y_n"], rec["tau_y_n"])
    assert len(csv) == 21
    # the in-memory copy survives the finalisation
    assert len(tel.record()) == 21 and tel.append(*rows[0]) == -1


def test_load_record_errors_name_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        T.load_record(tmp_path / "nope.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        T.load_record(junk)
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(ValueError, match="telemetry.npy"):
        T.load_record(tmp_path / "empty_dir")
    rec = T.Record(np.zeros((2, T.NCOL)), T.COLUMNS)
    with pytest.raises(KeyError, match="no column 'bogus'"):
        rec["bogus"]


def test_rows_survive_sigkill_of_the_writer(tmp_path):
    """A process killed with SIGKILL mid-run leaves every row it wrote (no finalisation)."""
    path = tmp_path / "killed.npz"
    script = textwrap.dedent(f"""
        import os, signal
        import numpy as np
        from rtctl.model import layout as L
        from rtctl.runtime import telemetry as T
        rng = np.random.default_rng(5)
        tel = T.Telemetry({str(path)!r}, 1000, block_cycles=64, meta={{"who": "child"}})
        tel.warm_up()
        for k in range(203):
            cyc = rng.normal(size=T.CYC_SIZE); cyc[0] = k
            tel.append(cyc, rng.normal(size=4), rng.normal(size=4), rng.normal(size=L.OUT_SIZE))
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert proc.returncode == -9, proc.stderr.decode()
    assert not path.exists()
    rec = T.load_record(path)
    assert len(rec) == 203 and not rec.complete
    assert rec.meta == {"who": "child"}
    np.testing.assert_array_equal(rec["cycle"], np.arange(203))
    rng = np.random.default_rng(5)
    expect = []
    for k in range(203):
        rng.normal(size=T.CYC_SIZE)
        rng.normal(size=4)
        expect.append(rng.normal(size=4))
        rng.normal(size=L.OUT_SIZE)
    np.testing.assert_array_equal(rec.cols("F", "_cmd_n"), np.array(expect))
    meta = json.loads((T.partial_dir_for(path) / "meta.json").read_text())
    assert meta["columns"] == list(T.COLUMNS)


def test_a_running_partial_shadows_an_older_final_record(tmp_path):
    rng = np.random.default_rng(6)
    path = tmp_path / "latest.npz"
    old = T.Telemetry(path, 10)
    for k in range(4):
        old.append(*_cycle_inputs(rng, k))
    old.finalize()
    new = T.Telemetry(path, 10)
    for k in range(7):
        new.append(*_cycle_inputs(rng, k))
    rec = T.load_record(path)
    assert not rec.complete and len(rec) == 7
    new.finalize()
    rec = T.load_record(path)
    assert rec.complete and len(rec) == 7
