"""``rtctl run --hal umac`` end to end against the card emulator in its own process, compared with
``rtctl run --hal sim`` on the same configuration (config/umac.yaml: 250 Hz, reaching-law gains
that pass the gain check with one cycle of delay, ``hal.sim.delay_cycles = 1``).

The default run is deterministic: the emulated card's servo clock is in lockstep (every cycle
line advances it by exactly one host period, ``EMU RESET LOCKSTEP``) and both runs are in fast
mode, so neither the machine's load nor the link's timing can change a figure. The reply
deadline is 50 periods (200 ms) and the heartbeat timeout 1500 servo cycles (0.66 s of card
time) so that a loaded machine cannot trip them either; in lockstep the card's time passes
only with the host's cycle lines, so the watchdog still never fires in a healthy run. What is
checked:

* both runs end normally (exit code 0, every cycle recorded, no fault);
* the emulated card is left with zero outputs and every amplifier killed, by the host's stop
  (not by the heartbeat PLC), and its plant never left the workspace;
* tracking after the transient (lead-in + ``rtctl.runtime.runner.TRANSIENT_S``) within |e_y| < 0.5
  mm, |e_z| < 0.8 mm for both; the UMAC maxima within what the card's servo clock adds (below);
* the card returns to its power-on state on ``EMU RESET``: a second run on the same emulator
  (in this process, through ``rtctl.runtime.runner.run``) records the very same cycles as the first.

Why the UMAC maxima may exceed the sim's: the card runs the plant in servo cycles of
``I10 / 8388608`` ms (0.443 ms) and takes its reading at the first servo cycle boundary at or
before the host's grid time, so a reading is older than the sim's by up to one servo period
and the platform is up to ``v T_servo`` (v = 0.31 m/s: 0.14 mm) away from where the sim reads
it; the output's DAC (1/26214 of full scale) and the 76 nm encoder counts add far less.

The real-time version (wall-clock card, real-time host; its figures depend on the machine's
load) is ``-m slow``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtctl.config.loader import load_config
from rtctl.runtime.runner import TRANSIENT_S
from rtctl.runtime.telemetry import load_record
from sim_hal.emulator_process import start_emulator_process

ROOT = Path(__file__).resolve().parents[1]
UMAC_YAML = ROOT / "config" / "umac.yaml"
DURATION_S = 3.0
COMMON = ["--config", str(UMAC_YAML), "--duration", str(DURATION_S)]
# the lockstep card advances only on cycle lines, so the delay is exactly one cycle whatever
# the reply deadline; the 50-period deadline would make the gain check cover 50 cycles of
# delay, which no gains pass, so it is off here (the shipped gains pass at every delay
# config/umac.yaml's deadline accepts: tests/test_umac_stop_and_limits.py)
LOCKSTEP = ["hal.umac.exchange_timeout_fraction=50", "hal.umac.heartbeat.timeout_servo_cycles=1500", "gain_check.enabled=false"]
TIMEOUT_S = 300.0           # generous: a fresh numba cache compiles for about a minute


def _command(hal: str, record: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "rtctl.cli.main", "run", "--hal", hal, "--record", str(record),
            *COMMON, *extra]


def _sets(overrides) -> list[str]:
    return [a for s in overrides for a in ("--set", s)]


def _tracking(path: Path) -> dict:
    """Max, 95th percentile and RMS of |e_y|, |e_z| [mm] after lead-in + TRANSIENT_S, the
    largest reference speed [m/s], the period [s] and the link statistics, from the record."""
    rec = load_record(path)
    after = rec["t_s"] >= float(rec.meta["lead_in_s"]) + TRANSIENT_S
    out = {"rows": len(rec), "samples": int(after.sum()), "fault": rec.meta.get("fault"),
           "dt_s": float(rec.meta["dt_s"]), "lead_in_s": float(rec.meta["lead_in_s"]),
           "v_max": float(np.max(np.hypot(rec["qd_dot_y_m_s"], rec["qd_dot_z_m_s"]))),
           "link": (rec.meta.get("hal_info") or {}).get("link", {})}
    for axis in ("y", "z"):
        e = np.abs(rec[f"e_{axis}_m"][after]) * 1e3
        out[f"max_{axis}"], out[f"p95_{axis}"] = float(e.max()), float(np.percentile(e, 95))
        out[f"rms_{axis}"] = float(np.sqrt(np.mean(e * e)))
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The sim run (started first, it overlaps the emulator's start-up), the lockstep UMAC run
    on a card just reset, and the card's state after it, after ``EMU RESET`` and after an
    in-process repeat of the UMAC run."""
    from rtctl.runtime.runner import run
    tmp = tmp_path_factory.mktemp("umac_run")
    cfg = load_config(UMAC_YAML)
    dt = 1.0 / float(cfg.loop.rate_hz)
    sim = subprocess.Popen(_command("sim", tmp / "sim.npz", "--fast"), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        card = start_emulator_process(cfg, port=0, lockstep_s=dt)
    except BaseException:
        sim.kill()
        raise
    try:
        out, err = sim.communicate(timeout=TIMEOUT_S)
        assert sim.returncode == 0, f"rtctl run --hal sim: exit {sim.returncode}\n{out}\n{err}"
        card.reset(lockstep_s=dt)
        power_on = card.state()
        port = f"hal.umac.port={card.port}"
        done = subprocess.run(_command("umac", tmp / "umac.npz", "--fast",
                                       *_sets([*LOCKSTEP, port])),
                              capture_output=True, text=True, timeout=TIMEOUT_S)
        state = card.state()
        card.reset(lockstep_s=dt)
        again = card.state()
        # the repeat polls for each reply (hal.umac.link_io) where the first run blocked: in
        # lockstep the card's answers do not depend on when they are read, so neither does it
        repeat = run(load_config(UMAC_YAML, [*LOCKSTEP, port, "hal.umac.receive_spin_us=2000"]),
                     hal="umac", duration=DURATION_S, mode="fast",
                     record_path=tmp / "repeat.npz", signals=False, status=False)
    finally:
        card.stop()
    assert done.returncode == 0, (f"rtctl run --hal umac: exit {done.returncode}\n"
                                  f"{done.stdout}\n{done.stderr[-4000:]}")
    return {"sim": _tracking(tmp / "sim.npz"), "umac": _tracking(tmp / "umac.npz"),
            "card": state, "power_on": power_on, "after_reset": again,
            "summary": done.stdout, "repeat": repeat,
            "records": (load_record(tmp / "umac.npz"), load_record(tmp / "repeat.npz"))}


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
    # lockstep: the card's clock moved by exactly the cycle lines the host sent
    assert card["servo_cycle"] > runs["umac"]["rows"] * 9


def test_umac_tracks_the_circle_like_sim(runs, record_property):
    sim, umac = runs["sim"], runs["umac"]
    for key in ("max_y", "max_z", "p95_y", "p95_z", "rms_y", "rms_z"):
        record_property(f"sim_{key}_mm", sim[key])
        record_property(f"umac_{key}_mm", umac[key])
    figures = [f"{name}: max |e_y| {r['max_y']:.3f}, |e_z| {r['max_z']:.3f}; rms {r['rms_y']:.3f}, "
               f"{r['rms_z']:.3f}" for name, r in (("sim", sim), ("umac", umac))]
    sys.stderr.write(f"\ntracking after the transient [mm], lockstep: {'; '.join(figures)}\n")
    # both start at the power-on pose (the circle's centre): the same lead-in, the same samples
    assert umac["lead_in_s"] == pytest.approx(sim["lead_in_s"], abs=umac["dt_s"])
    assert umac["samples"] == sim["samples"]
    servo_s = float(load_config(UMAC_YAML).hal.umac.emulator.i10) / 8388608.0 * 1e-3
    servo_mm = umac["v_max"] * servo_s * 1e3                 # see the module docstring
    for axis, bound in (("y", 0.5), ("z", 0.8)):
        assert sim[f"max_{axis}"] < bound and umac[f"max_{axis}"] < bound, (axis, sim, umac)
        assert umac[f"max_{axis}"] < sim[f"max_{axis}"] + servo_mm, (axis, servo_mm, sim, umac)
        assert umac[f"rms_{axis}"] < sim[f"rms_{axis}"] + servo_mm, (axis, servo_mm, sim, umac)


def test_reset_returns_the_card_to_its_power_on_state(runs):
    """After a whole run (the platform moved, the servo clock ran, the amplifiers were used),
    ``EMU RESET`` gives the card it had at power-on, and a repeat of the run is the run (bit
    for bit, though the repeat polls for its replies and the first run blocked)."""
    pose0 = list(load_config(UMAC_YAML).plant.initial_pose)
    keys = ("servo_cycle", "pose", "counts", "outputs_pct", "amp_enabled", "heartbeat_cycle",
            "killed_by_heartbeat", "plc_kill_cycle")
    assert runs["card"]["pose"] != pytest.approx(pose0, abs=1e-3)     # the run moved it
    for key in keys:
        assert runs["after_reset"][key] == runs["power_on"][key], key
    assert runs["power_on"]["pose"] == pytest.approx(pose0, abs=1e-9)
    first, repeat = runs["records"]
    assert runs["repeat"].exit_code == 0 and len(repeat) == len(first)
    for name in ("e_y_m", "e_z_m", "e_b_rad", "F1_cmd_n", "F2_cmd_n", "F3_cmd_n", "F4_cmd_n"):
        np.testing.assert_array_equal(repeat[name], first[name], err_msg=name)


@pytest.mark.slow
@pytest.mark.realtime
def test_umac_in_real_time_ends_normally_and_tracks(tmp_path):
    """The wall-clock version: real-time host, wall-clock card. Its figures depend on the
    machine (a reading late by dt reads the platform ``v dt`` further along the circle; a stall
    of the machine longer than the reply deadline is a timeout), so it is not in the default
    run. Printed with ``-s``."""
    cfg = load_config(UMAC_YAML)
    card = start_emulator_process(cfg, port=0)
    try:
        done = subprocess.run(_command("umac", tmp_path / "umac.npz",
                                       "--set", f"hal.umac.port={card.port}"),
                              capture_output=True, text=True, timeout=TIMEOUT_S)
        state = card.state()
    finally:
        card.stop()
    assert done.returncode == 0, f"{done.stdout}\n{done.stderr[-4000:]}"
    umac = _tracking(tmp_path / "umac.npz")
    sys.stderr.write(f"\nreal-time UMAC run [mm]: {umac}\n")
    assert not any(state["amp_enabled"]) and not state["killed_by_heartbeat"]
    deadline_s = cfg.hal.umac.exchange_timeout_fraction * umac["dt_s"]
    for axis, bound in (("y", 0.5), ("z", 0.8)):
        assert umac[f"p95_{axis}"] < bound, (axis, umac)
        assert umac[f"max_{axis}"] < bound + umac["v_max"] * deadline_s * 1e3, (axis, umac)
