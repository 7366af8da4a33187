"""Records are never destroyed: one record per run with ``latest`` pointing to it, crashed runs
recovered (at the next start and by ``rtctl recover``), blocks handed to writeback outside the
read -> write window, and a SIGKILLed ``rtctl run`` keeping every cycle it ran."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest

from rtctl.model import layout as L
from rtctl.runtime import telemetry as T
from rtctl.config.loader import load_default
from rtctl.runtime.runner import run
from tests.faults import REPEATS, SubprocessRun, assert_record_intact, wait_until

BASE = ["loop.mode=fast", "loop.realtime.gc=none", "telemetry.csv=false"]


def _rows(tel, n, start=0):
    rng = np.random.default_rng(start)
    for k in range(start, start + n):
        cyc = rng.normal(size=T.CYC_SIZE)
        cyc[0] = k
        tel.append(cyc, rng.normal(size=4), rng.normal(size=4), rng.normal(size=L.OUT_SIZE))


def _dead_pid() -> int:
    p = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                       capture_output=True, text=True, check=True)
    return int(p.stdout)


def _crash(tel) -> None:
    """Leave ``tel``'s run directory as a dead process would: no finalisation, dead pid."""
    meta = tel.run_dir / "meta.json"
    doc = json.loads(meta.read_text())
    doc["pid"] = _dead_pid()
    meta.write_text(json.dumps(doc))
    tel._mm.flush()
    tel._hdr.flush()


def test_each_run_writes_its_own_record_and_latest_points_to_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "latest.npz").write_bytes(b"an older layout's record")
    cfg = load_default(BASE)
    a = run(cfg, duration=0.02, signals=False)
    b = run(cfg, duration=0.03, signals=False)
    assert a.record_path != b.record_path
    for res, n in ((a, 40), (b, 60)):
        assert res.record_path.absolute().parent == tmp_path / "runs"
        assert res.record_path.name.startswith("run-") and res.record_path.suffix == ".npz"
        assert len(T.load_record(res.record_path)) == n
    latest = tmp_path / "runs" / "latest.npz"
    assert latest.is_symlink() and os.readlink(latest) == b.record_path.name
    assert len(T.load_record(latest)) == 60 and T.load_record(latest).complete
    kept = list((tmp_path / "runs").glob("kept-*.npz"))            # not overwritten
    assert len(kept) == 1 and kept[0].read_bytes() == b"an older layout's record"


def test_a_left_over_run_directory_is_recovered_not_deleted(tmp_path):
    path = tmp_path / "x.npz"
    old = T.Telemetry(path, 100, block_cycles=16, meta={"who": "old"})
    _rows(old, 37)
    _crash(old)
    new = T.Telemetry(path, 100, block_cycles=16, meta={"who": "new"})     # same path
    assert new.recovered == [path]
    rec = T.load_record(path)      # the new run's directory shadows it while it runs
    assert len(rec) == 0
    new.close()
    import shutil
    shutil.rmtree(new.run_dir)
    rec = T.load_record(path)
    assert rec.complete and len(rec) == 37 and rec.meta["who"] == "old"
    assert rec.meta["recovered"]["rows"] == 37
    np.testing.assert_array_equal(rec["cycle"], np.arange(37))


def test_recover_verb_and_the_next_start_recover_crashed_runs(tmp_path, monkeypatch, capsys):
    from rtctl.cli.main import main
    runs = tmp_path / "runs"
    a = T.Telemetry(runs / "run-a.npz", 100, block_cycles=16, meta={"who": "a"})
    _rows(a, 21)
    _crash(a)
    live = T.Telemetry(runs / "run-live.npz", 100, meta={"who": "this process"})
    _rows(live, 5)
    assert T.crashed_partials(runs) == [a.run_dir]           # the live one is left alone
    assert main(["recover", str(runs)]) == 0
    assert f"-> {runs / 'run-a.npz'}" in capsys.readouterr().out
    rec = T.load_record(runs / "run-a.npz")
    assert rec.complete and len(rec) == 21 and rec.meta["recovered"]["from"].endswith(
        "run-a.partial")
    assert live.run_dir.exists() and len(T.load_record(live.run_dir)) == 5
    assert main(["recover", str(runs)]) == 0 and "nothing to recover" in capsys.readouterr().out
    b = T.Telemetry(runs / "run-b.npz", 100, block_cycles=16, meta={"who": "b"})
    _rows(b, 9)
    _crash(b)
    monkeypatch.chdir(tmp_path)
    res = run(load_default(BASE), duration=0.01, signals=False)       # the next start
    assert res.exit_code == 0
    rec = T.load_record(runs / "run-b.npz")
    assert rec.complete and len(rec) == 9 and rec.meta["who"] == "b"
    live.finalize()


def test_blocks_go_to_writeback_between_a_write_and_the_next_read(tmp_path):
    """The loop flushes a completed block only in the wait, never inside read -> write."""
    from rtctl.runtime.supervisor import Supervisor
    from tests.test_loop import FakeClock, FakeCore, FakeHal
    events: list[str] = []

    class Hal(FakeHal):
        def read(self, t_ns, out_zs):
            events.append("read")
            return super().read(t_ns, out_zs)

        def write(self, t_ns, forces):
            events.append("write")
            return super().write(t_ns, forces)

    tel = T.Telemetry(tmp_path / "w.npz", 200, block_cycles=16)
    orig = tel.flush_blocks
    flushed: list[int] = []

    def flush():
        events.append("flush")
        orig()
        flushed.append(tel._flushed_rows)
    tel.flush_blocks = flush
    from rtctl.runtime.loop import Loop
    clock = FakeClock()
    loop = Loop(FakeCore(), Hal(), Supervisor(L.ST_TRIP_DEFAULT, 1e-3), tel, rate_hz=1000.0,
                mode="realtime", clock=clock.clock, sleeper=clock.sleep)
    loop.warm_up()
    loop.run(100)
    assert flushed == [16, 32, 48, 64, 80, 96]
    for i, e in enumerate(events):
        if e == "flush":
            assert events[i - 1] == "write" and events[i + 1] == "read"
    tel.finalize()


@pytest.mark.parametrize("rep", range(REPEATS))
def test_sigkill_of_a_cli_run_keeps_every_cycle_and_the_next_run_recovers_it(tmp_path, rep):
    args = ["run", "--hal", "sim", "--realtime", "--duration", "60", "--trajectory", "hold",
            "--set", "loop.overrun.max_in_window=2000", "--set", "hal.sim.pacing=lockstep",
            "--set", "telemetry.block_cycles=64"]
    killed = SubprocessRun(args, tmp_path, f"killed{rep}")
    rng = np.random.default_rng(40 + rep)
    try:
        assert killed.wait_event("loop_start", 120.0), killed.stderr()[-2000:]
        latest = tmp_path / "runs" / "latest.npz"
        assert wait_until(lambda: killed.proc.poll() is not None or len(T.load_record(latest)),
                          60.0), killed.stderr()[-2000:]
        threading.Event().wait(float(rng.uniform(0.2, 0.6)))
        seen = T.load_record(latest)                    # rows visible before the kill
        assert killed.proc.poll() is None and len(seen) > 0, killed.stderr()[-2000:]
        target = tmp_path / "runs" / os.readlink(latest)
        killed.proc.send_signal(signal.SIGKILL)
        assert killed.proc.wait(30.0) == -signal.SIGKILL
    finally:
        killed.kill()
    assert T.partial_dir_for(target).is_dir() and not target.exists()
    at_kill = T.load_record(T.partial_dir_for(target))
    nxt = SubprocessRun(["run", "--hal", "sim", "--fast", "--duration", "0.05"], tmp_path,
                        f"next{rep}")
    assert nxt.wait(120.0) == 0, nxt.stderr()[-2000:]
    assert any(e.get("event") == "record_recovered" for e in nxt.log())
    rec = T.load_record(target)
    assert rec.complete and rec.meta["recovered"]["rows"] == len(rec)
    # every cycle before the kill: as many rows as the run directory held at the kill, at
    # least every row that was visible before it, none missing in between
    assert len(rec) == len(at_kill) >= len(seen)
    np.testing.assert_array_equal(rec.data[: len(seen)], seen.data)
    assert_record_intact(rec)
    assert rec["cycle"][-1] + 1 == len(rec) + rec["missed_total"][-1]
    assert np.all(rec["stop_state"] == 0)
    assert os.readlink(tmp_path / "runs" / "latest.npz") != target.name   # the next run's
