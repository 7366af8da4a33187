"""``rtctl run`` / ``rtctl plot`` end to end: subprocess runs (fast, real-time), the paper's
tracking figures, nothing compiled inside the loop, bad input. A real run stopped by each signal
is in ``test_fault_matrix_sim.py``."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtctl.cli.main import main
from rtctl.config.loader import load_default
from rtctl.runtime.telemetry import load_record, partial_dir_for

RTCTL = [sys.executable, "-m", "rtctl.cli.main"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
NO_FILE = ["telemetry.path=null"]          # in-process runs keep the record in memory


def rtctl(*args, timeout=180, cwd=None):
    return subprocess.run([*RTCTL, *args], capture_output=True, text=True, timeout=timeout,
                          env=ENV, cwd=cwd)


def assert_contiguous(rec):
    """Rows are one per executed cycle; the grid advances by 1 except where cycles were missed."""
    assert np.all(rec["valid"] == 1.0)
    c = rec["cycle"]
    steps = np.diff(c)
    assert np.all(steps >= 1)
    missed = np.diff(rec["missed_total"])
    np.testing.assert_array_equal(steps - 1, missed)


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fast") / "fast.npz"
    proc = rtctl("run", "--hal", "sim", "--fast", "--duration", "2.5", "--record", str(out))
    return proc, out


def test_fast_run_writes_a_record_that_meets_the_paper_tracking(fast_run):
    proc, out = fast_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "run summary" in proc.stdout and "fault: none" in proc.stdout
    rec = load_record(out)
    assert rec.complete and len(rec) == 5000
    np.testing.assert_array_equal(rec["cycle"], np.arange(5000))
    after = rec["t_s"] >= rec.meta["lead_in_s"] + 0.5
    assert after.sum() > 2000
    assert np.max(np.abs(rec["e_y_m"][after])) < 0.5e-3
    assert np.max(np.abs(rec["e_z_m"][after])) < 0.8e-3
    # the record is the measured motion: the path is the configured 50 mm circle
    r = np.hypot(rec["q_y_m"][after], rec["q_z_m"][after])
    np.testing.assert_allclose(r, 0.05, atol=1e-3)
    meta = rec.meta
    assert meta["config"]["controller"]["type"] == "asmc" and meta["hal"] == "sim"
    assert set(meta["versions"]) >= {"python", "numpy", "numba", "rtctl"}
    assert meta["fault"] is None and meta["loop"]["stop_reason"] == "end"
    assert {s["name"] for s in meta["realtime"]} >= {"kernel", "gc"}
    assert not partial_dir_for(out).exists()


def test_plot_writes_the_paper_figures_and_the_timing_histogram(fast_run, tmp_path, capsys):
    _, out = fast_run
    assert main(["plot", str(out), "--out", str(tmp_path / "figs")]) == 0
    pngs = sorted(p.name for p in (tmp_path / "figs").glob("*.png"))
    assert len(pngs) == 7 and "fig05_path.png" in pngs and "fig11_timing.png" in pngs
    for p in (tmp_path / "figs").glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    assert "5000 cycles (complete record)" in capsys.readouterr().out


@pytest.mark.realtime
def test_realtime_run_records_finite_lateness_statistics(tmp_path):
    out = tmp_path / "rt.npz"
    proc = rtctl("run", "--hal", "sim", "--realtime", "--duration", "2", "--record", str(out))
    # not a timing budget: on a shared non-RT machine the run may even trip; the exit code
    # must then say so (1 exactly when the record holds a fault, else 0)
    rec = load_record(out)
    assert proc.returncode == (0 if rec.fault is None else 1), proc.stderr[-3000:]
    assert rec.complete and len(rec) > 0 and rec.meta["mode"] == "realtime"
    late = rec["lateness_ns"]
    assert np.all(np.isfinite(late)) and np.all(late >= 0)
    assert np.all(late < 1e9 / rec.meta["rate_hz"])        # skip-ahead keeps it under a period
    timing = rec.meta["summary"]["timing"]
    for stage in ("lateness_ns", "read_ns", "compute_ns", "write_ns"):
        assert all(np.isfinite(v) for v in timing[stage].values())
    assert_contiguous(rec)
    if proc.returncode == 1:
        assert rec.fault is not None


def test_nothing_compiles_inside_the_loop(monkeypatch):
    """Every dispatcher used per cycle has the same signatures before and after the loop."""
    import rtctl.runtime.runner as runner
    from rtctl.control.core import control_step
    from rtctl.runtime.telemetry import pack_cycle
    from sim_hal.backend import saturate_forces, sim_write
    from sim_hal.plant import plant_measure, plant_step
    kernels = (control_step, pack_cycle, sim_write, saturate_forces, plant_measure, plant_step)
    seen = {}
    original = runner.Loop.run

    def spy(self, n):
        seen["before"] = [len(k.signatures) for k in kernels]
        stats = original(self, n)
        seen["after"] = [len(k.signatures) for k in kernels]
        return stats
    monkeypatch.setattr(runner.Loop, "run", spy)
    res = runner.run(load_default(NO_FILE), duration=0.1, signals=False)
    assert res.exit_code == 0 and len(res.record) == 200
    assert seen["before"] == seen["after"] and all(n >= 1 for n in seen["before"])


def test_runner_overrides_are_validated_and_recorded():
    from rtctl.runtime.runner import run
    res = run(load_default(NO_FILE), duration=0.05, controller="smc", trajectory="hold",
              signals=False)
    assert res.exit_code == 0
    cfg = res.record.meta["config"]
    assert cfg["controller"]["type"] == "smc" and cfg["trajectory"]["kind"] == "hold"
    from rtctl.config.spec import ConfigErrors
    with pytest.raises(ConfigErrors, match="controller.type"):
        run(load_default(NO_FILE), duration=0.05, controller="fuzzy", signals=False)
    with pytest.raises(ValueError, match="hal = 'can'"):
        run(load_default(NO_FILE), hal="can")
    with pytest.raises(ValueError, match="duration = -1"):
        run(load_default(NO_FILE), duration=-1)


@pytest.mark.parametrize("argv, message", [
    (["run", "--hal", "bogus"], "invalid choice"),
    (["run", "--duration", "-1"], "--duration = -1.0"),
    (["run", "--duration", "soon"], "invalid float value"),
    (["run", "--set", "loop.rate_hz=fast"], "loop.rate_hz = 'fast': expected a number"),
    (["run", "--set", "nonsense"], "expected dotted.key=value"),
    (["run", "--config", "/nonexistent/x.yaml"], "file not found"),
    (["run", "--controller", "fuzzy"], "controller.type"),
    (["run", "--realtime", "--fast"], "not allowed with argument"),
    (["plot", "/nonexistent/run.npz"], "no such file"),
])
def test_bad_cli_input_gives_a_clear_error_and_exit_2(argv, message, capsys, tmp_path):
    code = main([*argv, *(["--record", str(tmp_path / "x.npz")] if argv[0] == "run" else [])])
    err = capsys.readouterr().err
    assert code == 2 and message in err


def test_bad_config_file_in_a_subprocess_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("loop:\n  rate_hz: -5\ncontroller:\n  typo: 1\n")
    proc = rtctl("run", "--config", str(bad), "--record", str(tmp_path / "r.npz"), timeout=60)
    assert proc.returncode == 2
    assert "loop.rate_hz = -5" in proc.stderr and "controller.typo: unknown key" in proc.stderr
    assert not Path(tmp_path / "r.npz").exists()


def test_status_line_is_printed_between_cycles_at_most_every_interval():
    """Real-time mode on an injected clock: one status line per status_interval_s of clock."""
    import io

    from rtctl.runtime.runner import run
    state = {"now": 10**12}

    def clock():
        state["now"] += 1000
        return state["now"]

    def sleeper(s):
        state["now"] += int(s * 1e9)
    stream = io.StringIO()
    res = run(load_default(["loop.status_interval_s=0.1", *NO_FILE]), duration=0.5,
              mode="realtime", signals=False, clock=clock, sleeper=sleeper, status=True,
              status_stream=stream)
    assert res.exit_code == 0 and len(res.record) == 1000
    lines = [s for s in stream.getvalue().split("\r") if s.strip()]
    assert 4 <= len(lines) <= 6                        # 0.5 s of clock, one per 0.1 s
    assert all("late p99" in s and "|e|" in s and "F [" in s for s in lines)
    quiet = io.StringIO()
    run(load_default(NO_FILE), duration=0.05, mode="realtime", signals=False,
        clock=clock, sleeper=sleeper, status=False, status_stream=quiet)
    assert quiet.getvalue() == ""


def test_log_json_gives_one_json_event_per_line_with_the_safe_stop(tmp_path, capsys):
    import json
    code = main(["run", "--log-json", "--duration", "0.05", "--record", str(tmp_path / "j.npz")])
    captured = capsys.readouterr()
    assert code == 0 and "run summary" in captured.out
    events = [json.loads(line) for line in captured.err.splitlines() if line.strip()]
    names = [e["event"] for e in events]
    assert "safe_stop" in names and "loop_start" in names and "start_pose" in names
    stop = events[names.index("safe_stop")]
    assert stop["reason"] == "end" and stop["level"] == "info" and stop["fault"] is None
