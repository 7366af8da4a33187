"""``rtctl run --hal umac`` end to end against the card emulator in its own process, compared with
``rtctl run --hal sim`` on the same configuration (config/umac.yaml: 250 Hz, reaching-law gains
that pass the gain check with one cycle of delay, ``hal.sim.delay_cycles = 1``).

Both runs are subprocesses of the command line; the UMAC run is in real time (as the card
requires), the sim run in fast mode (lockstep, deterministic). What is checked:

* both runs end normally (exit code 0, every cycle recorded, no fault);
* the emulated card is left with zero outputs and every amplifier killed, by the host's stop
  (not by the heartbeat PLC), and its plant never left the workspace;
* tracking after the transient (lead-in + ``rtctl.runner.TRANSIENT_S``): the sim's maxima
  within |e_y| < 0.5 mm, |e_z| < 0.8 mm; the UMAC run within the same figures on 95 % of its
  cycles, its RMS errors within a factor of 3 of the sim's, and its maxima within what a late
  reading can show (below).

Why the UMAC maxima are bounded rather than compared: a UMAC reading is taken when the request
reaches the card (quantised to its 0.44 ms servo cycle) while the reference is evaluated on the
loop's grid, so a cycle whose reading is late by dt reads the platform ``v dt`` further along
the circle (v = 0.31 m/s: 0.31 mm per ms), at most ``v`` times the reply deadline. On the
shared 2-core development VM single cycles started up to 3 ms late or waited that long for
their reply; the largest UMAC errors (0.26 to 1.6 mm in 20 runs, 2 to 12 times the sim's) sat
on those cycles, while the 95th percentile stayed within the sim's figures and the RMS within
2.5x.

The VM also stalls a process now and then for 5 to 30 ms (a bare loopback echo sees it too).
A stall of the link trips the run, rightly: a late reply beyond the deadline is a timeout, a
shorter one makes the reading jump ahead by ``v`` times the stall, which the velocity estimate
sees as a speed above ``supervisor.velocity_max``. Such a run is repeated once when its record
shows the stall (a read or a late start of more than two periods in the last cycles before the
fault); any other fault, or a second stall, fails the test.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rtctl.config.loader import load_config
from rtctl.runner import TRANSIENT_S
from rtctl.telemetry import load_record
from sim_hal.emulator import start_emulator_process

pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parents[1]
UMAC_YAML = ROOT / "config" / "umac.yaml"
DURATION_S = 3.0
COMMON = ["--config", str(UMAC_YAML), "--duration", str(DURATION_S)]
TIMEOUT_S = 300.0           # generous: a fresh numba cache compiles for about a minute
STALL_PERIODS = 2.0         # a read or a late start this long (in periods) is a stall of the VM


def _command(hal: str, record: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "rtctl.cli.main", "run", "--hal", hal, "--record", str(record),
            *COMMON, *extra]


def _run(command: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT_S)


def _stall_before_fault(path: Path) -> float:
    """The longest read or late start [periods] in the last 3 cycles of a record (0 if none)."""
    rec = load_record(path)
    if len(rec) == 0:
        return 0.0
    tail = slice(max(0, len(rec) - 3), len(rec))
    worst = max(rec["read_ns"][tail].max(), rec["lateness_ns"][tail].max())
    return float(worst * 1e-9 / float(rec.meta["dt_s"]))


def _tracking(path: Path) -> dict:
    """Max, 95th percentile and RMS of |e_y|, |e_z| [mm] after lead-in + TRANSIENT_S, the
    largest reference speed [m/s], the period [s] and the link statistics, from the record."""
    rec = load_record(path)
    after = rec["t_s"] >= float(rec.meta["lead_in_s"]) + TRANSIENT_S
    out = {"rows": len(rec), "samples": int(after.sum()), "fault": rec.meta.get("fault"),
           "dt_s": float(rec.meta["dt_s"]),
           "v_max": float(np.max(np.hypot(rec["qd_dot_y_m_s"], rec["qd_dot_z_m_s"]))),
           "link": (rec.meta.get("hal_info") or {}).get("link", {})}
    for axis in ("y", "z"):
        e = np.abs(rec[f"e_{axis}_m"][after]) * 1e3
        out[f"max_{axis}"], out[f"p95_{axis}"] = float(e.max()), float(np.percentile(e, 95))
        out[f"rms_{axis}"] = float(np.sqrt(np.mean(e * e)))
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The sim run (started first, it overlaps the emulator's start-up), then the UMAC run
    (repeated once after a stall of the VM, see the module docstring)."""
    tmp = tmp_path_factory.mktemp("umac_run")
    t0 = time.monotonic()
    sim = subprocess.Popen(_command("sim", tmp / "sim.npz", "--fast"), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        card = start_emulator_process(load_config(UMAC_YAML), port=0)
    except BaseException:
        sim.kill()
        raise
    stalls = []
    try:
        out, err = sim.communicate(timeout=TIMEOUT_S)
        assert sim.returncode == 0, f"rtctl run --hal sim: exit {sim.returncode}\n{out}\n{err}"
        for attempt in range(2):
            card.clear()
            done = _run(_command("umac", tmp / "umac.npz", "--set", f"hal.umac.port={card.port}"))
            stall = _stall_before_fault(tmp / "umac.npz") if done.returncode == 1 else 0.0
            if stall < STALL_PERIODS:
                break
            stalls.append(round(stall, 1))
        state = card.state()
    finally:
        card.stop()
    assert done.returncode == 0, (f"rtctl run --hal umac: exit {done.returncode} (stalls of "
                                  f"{stalls} periods before)\n{done.stdout}\n{done.stderr[-4000:]}")
    return {"sim": _tracking(tmp / "sim.npz"), "umac": _tracking(tmp / "umac.npz"),
            "card": state, "summary": done.stdout, "stalls": stalls,
            "wall_s": time.monotonic() - t0}


def test_both_runs_end_normally_with_every_cycle(runs):
    cycles = int(round(DURATION_S * load_config(UMAC_YAML).loop.rate_hz))
    for name in ("sim", "umac"):
        assert runs[name]["rows"] == cycles and runs[name]["fault"] is None, runs[name]
    assert "fault: none" in runs["summary"]


def test_the_card_is_left_stopped_by_the_host(runs):
    card = runs["card"]
    assert card["outputs_pct"] == [0.0] * 4 and card["dac"] == [0] * 4
    assert not any(card["amp_enabled"]) and not any(card["amp_fault"])
    assert not card["killed_by_heartbeat"] and not card["plant_fault"]


def test_umac_tracks_the_circle_like_sim(runs, record_property):
    sim, umac = runs["sim"], runs["umac"]
    for key in ("max_y", "max_z", "p95_y", "p95_z", "rms_y", "rms_z"):
        record_property(f"sim_{key}_mm", sim[key])
        record_property(f"umac_{key}_mm", umac[key])
    link = umac["link"]
    figures = [f"{name}: max |e_y| {r['max_y']:.3f}, |e_z| {r['max_z']:.3f}; p95 {r['p95_y']:.3f}, "
               f"{r['p95_z']:.3f}; rms {r['rms_y']:.3f}, {r['rms_z']:.3f}"
               for name, r in (("sim", sim), ("umac", umac))]
    sys.stderr.write(f"\ntracking after the transient [mm]: {'; '.join(figures)}; UMAC round "
                     f"trip median {link.get('rtt_median_us', float('nan')):.0f} us, p99 "
                     f"{link.get('rtt_p99_us', float('nan')):.0f} us; runs repeated after a "
                     f"stall: {len(runs['stalls'])} (wall {runs['wall_s']:.1f} s)\n")
    assert umac["samples"] > 0.6 * umac["rows"]
    deadline_s = load_config(UMAC_YAML).hal.umac.exchange_timeout_fraction * umac["dt_s"]
    late_mm = umac["v_max"] * deadline_s * 1e3                 # see the module docstring
    for axis, bound in (("y", 0.5), ("z", 0.8)):
        assert sim[f"max_{axis}"] < bound and umac[f"p95_{axis}"] < bound, (axis, sim, umac)
        assert umac[f"rms_{axis}"] < 3.0 * sim[f"rms_{axis}"], (axis, sim, umac)
        assert umac[f"max_{axis}"] < late_mm + sim[f"max_{axis}"], (axis, late_mm, umac)
