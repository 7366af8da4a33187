"""A lockstep UMAC run does not depend on when the card's background work happens.

In lockstep (``EMU RESET LOCKSTEP``) the card's servo clock moves only with the host's cycle
lines, and its PLCs scan once after every request (:mod:`sim_hal.emulator`), so the card's
answers, its scan counter and the number of the host's polls of it
(``UmacHardware._check_heartbeat_plc``) depend only on the lines it receives. The server's
background thread still ticks on the wall clock (timed faults), the host's start-up checks
wait on it, and a reply may reach the host in pieces. None of that may change the run.

Each case forces one extreme of that scheduling through a hook on the card's command
interpreter or the backend's reply decoder, with no load and no sleep, and compares the run
with a plain one column by column (every column but the stage timings) and the card's state
after it:

* the server's tick run three times before every host line (the tick thread may run at any
  point): the scan counter and the card's command count too are those of the plain run;
* a PLC scan before and after every host line, the cycle line's scan landing after its
  lockstep step and before its commands;
* every poll of the scan counter repeated as if the PLC had not scanned yet (more polls);
* every cycle reply taken by the backend's general path (a reply split across segments).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hal.umac import cycle_codec
from rtctl.config.loader import load_config
from rtctl.runtime.runner import run
from rtctl.runtime.telemetry import load_record
from sim_hal import emulator_card
from sim_hal.emulator import Emulator

ROOT = Path(__file__).resolve().parents[1]
UMAC_YAML = ROOT / "config" / "umac.yaml"
LOCKSTEP = ["hal.umac.exchange_timeout_fraction=50", "hal.umac.heartbeat.timeout_servo_cycles=1500",
            "gain_check.enabled=false"]
DURATION_S = 0.6            # past the lead-in (0.33 s): the platform moves on the circle
SCAN_VARIABLE = load_config(UMAC_YAML).hal.umac.heartbeat.scan_variable.upper()
STATE_KEYS = ("servo_cycle", "pose", "counts", "zs_m", "outputs_pct", "dac", "amp_enabled",
              "enables", "heartbeat_cycle", "killed_by_heartbeat", "plc_kill_cycle")


@pytest.fixture(scope="module")
def emu():
    cfg = load_config(UMAC_YAML)
    emu = Emulator(cfg, port=0, lockstep_s=1.0 / float(cfg.loop.rate_hz))
    emu.start()
    yield emu
    emu.stop()


def _run(emu, path: Path, keys=STATE_KEYS):
    """One lockstep run on the card just reset: (record, the card's state after it)."""
    emu.reset(lockstep_s=emu.lockstep_ns * 1e-9)
    out = run(load_config(UMAC_YAML, [*LOCKSTEP, f"hal.umac.port={emu.port}"]), hal="umac",
              duration=DURATION_S, mode="fast", record_path=path, signals=False, status=False)
    assert out.exit_code == 0, out
    state = emu.state()
    state["scan_counter"] = emu.card.get_var(SCAN_VARIABLE[0], int(SCAN_VARIABLE[1:]))
    return load_record(path), {k: state[k] for k in keys}


def _assert_same_run(got, want):
    (rec, state), (ref, ref_state) = got, want
    assert len(rec) == len(ref) and rec.columns == ref.columns
    for name in ref.columns:
        if name.endswith("_ns"):                    # stage timings: the machine's, not the run's
            continue
        a, b = rec[name], ref[name]
        same = (a == b) | (np.isnan(a) & np.isnan(b))
        assert same.all(), f"{name}: first differs at cycle {int(np.argmin(same))}"
    assert state == ref_state


@pytest.fixture(scope="module")
def plain(emu, tmp_path_factory):
    return _run(emu, tmp_path_factory.mktemp("lockstep") / "plain.npz")


def _hook_execute(monkeypatch, before):
    """Run ``before(card, text)`` ahead of every host line the card executes; it returns how
    many extra times to run the line first (0: just once, as sent)."""
    orig = emulator_card.Card.execute

    def execute(card, text, port):
        if port.name == "plc":
            return orig(card, text, port)
        for _ in range(before(card, text)):
            orig(card, text, port)
        return orig(card, text, port)
    monkeypatch.setattr(emulator_card.Card, "execute", execute)


def test_the_wall_clock_tick_changes_nothing(emu, tmp_path, monkeypatch):
    keys = (*STATE_KEYS, "scan_counter", "commands")
    plain = _run(emu, tmp_path / "plain.npz", keys)

    def ticks(card, text):
        for _ in range(3):
            emu._tick()
        return 0
    _hook_execute(monkeypatch, ticks)
    _assert_same_run(_run(emu, tmp_path / "ticks.npz", keys), plain)


def test_plc_scans_anywhere_change_nothing(emu, plain, tmp_path, monkeypatch):
    orig = emulator_card.Card.execute
    lines = []

    def scan_around(card, text, port):
        if port.name == "plc":
            return orig(card, text, port)
        lines.append(text)
        card.scan_plcs()                  # a cycle line's lockstep step is already taken
        out = orig(card, text, port)
        card.scan_plcs()
        return out
    monkeypatch.setattr(emulator_card.Card, "execute", scan_around)
    _assert_same_run(_run(emu, tmp_path / "scans.npz"), plain)
    assert any(t.upper().startswith("P100=") for t in lines)      # the hook saw cycle lines


def test_more_polls_of_the_plc_scan_counter_change_nothing(emu, plain, tmp_path, monkeypatch):
    polls = []

    def slow_tick(card, text):
        if text.strip().upper() == SCAN_VARIABLE:
            polls.append(text)
            return 5                      # the host would have polled five more times
        return 0
    _hook_execute(monkeypatch, slow_tick)
    _assert_same_run(_run(emu, tmp_path / "polls.npz"), plain)
    assert polls                          # the start-up checks polled it


def test_split_replies_change_nothing(emu, plain, tmp_path, monkeypatch):
    monkeypatch.setattr(cycle_codec.CycleReply, "decode", lambda self, buf, n: -1)
    got = _run(emu, tmp_path / "general.npz")
    assert got[0].meta["hal_info"]["general_replies"] >= len(got[0])
    _assert_same_run(got, plain)
