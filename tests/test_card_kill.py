"""A card kill is final within a run (UMAC backend against the card emulator).

Whatever kills the motors on the card (the heartbeat PLC, a kill typed on another connection,
a card protection), nothing the host sends afterwards re-enables them: the per-cycle outputs
are M-variable writes to the motors' filter-result registers, never ``#nO``, and the PLC's
kill latch ``P101`` is cleared only by the enable line of a run. The host sends no output once
its last confirmed exchange is older than the heartbeat timeout less a margin, and it trips
with a named fault on the first reply that shows a kill (``P101``, the amplifier-enabled bits,
a servo-counter jump larger than the heartbeat timeout).

Every end-to-end test here ends with: the amplifiers off on the card and never enabled again
after the kill (the emulator counts every enable of a killed slider motor: ``enables``), the
fault named, exit code 1 and the record complete.

No outcome depends on the machine's load (the pattern of ``tests/test_fault_matrix_umac.py``).
The card's servo clock is in lockstep (``EMU RESET LOCKSTEP``): a cycle line advances it by
one host period, ``EMU ADVANCE n`` by exactly n servo cycles, nothing else does. So a host
stall is made, not waited for: the host is held (a blocking hook in the loop, or SIGSTOP), the
card is advanced past the heartbeat timeout (the PLC kills at its next scan), and the host goes
on. The in-process runs are in fast mode; the host's own clock sees a stall only where the test
moves it. The reply deadline (200 ms; 1 s for the SIGSTOP run) and the host's stall limit (the
heartbeat timeout less its margin: 0.42 s; 4.4 s for the SIGSTOP run) are far from anything
a loaded machine does to a loopback exchange, and no run is repeated.
"""

from __future__ import annotations

import functools
import math
import re
import signal
import time

import numpy as np
import pytest

from hal.interface import HAL_AMP_FAULT, HAL_FAULT_MASK, HAL_TIMEOUT, HalState
from hal.umac.backend import UmacHardware
from rtctl.config.build import build_core_arrays
from rtctl.config.loader import load_default
from rtctl.control.hold import hold_forces
from rtctl.model.kinematics import forward_kinematics_checked
from sim_hal.emulator_process import start_emulator_process
from sim_hal.emulator_card import KILLED, OPEN, Card
from tests.faults import (SubprocessRun, WriteHook, assert_record_intact, events, run_captured,
                          wait_until)

RATE_HZ = 100
PERIOD_S = 1.0 / RATE_HZ
HEARTBEAT_CYCLES = 1000     # servo cycles of card time (0.44 s): > 2 reply deadlines
BASE = [f"loop.rate_hz={RATE_HZ}", "loop.mode=fast", "controller.type=pd_gravity",
        "trajectory.kind=circle", "trajectory.radius=0.0", "trajectory.frequency=0.0",
        "controller.gains.kp=[20000.0, 20000.0, 200.0]",
        "controller.gains.kd=[800.0, 800.0, 8.0]",
        "supervisor.following_error_max=[0.03, 0.03, 0.2]", "telemetry.csv=false",
        # a 200 ms reply deadline against loopback replies of ~1 ms
        "hal.umac.exchange_timeout_fraction=20",
        f"hal.umac.heartbeat.timeout_servo_cycles={HEARTBEAT_CYCLES}",
        # the 20-period deadline makes the link accept 20 cycles of delay, which these gains
        # do not pass; the kill is tested here, not the gains
        "gain_check.enabled=false"]
AT = 30                     # the write (row) before which the kill or the stall happens
DURATION_S = 0.6            # 60 cycles: the kill lands in the middle

_EMU = load_default(BASE).hal.umac.emulator
SERVO_S = float(_EMU.i10) / 8388608.0 * 1e-3              # the card's servo period [s]
TICK_CYCLES = 1.0 / float(_EMU.tick_hz) / SERVO_S         # servo cycles between PLC scans
LINE_CYCLES = PERIOD_S / SERVO_S                          # servo cycles one cycle line adds
#: a stall that certainly outlasts the heartbeat timeout: the PLC's kill comes at its first
#: scan after the timeout, at most one tick later
STALL_CYCLES = HEARTBEAT_CYCLES + int(TICK_CYCLES) + 2


@pytest.fixture(scope="module")
def emu():
    handle = start_emulator_process(load_default(BASE), port=0, lockstep_s=PERIOD_S)
    yield handle
    handle.stop()


@pytest.fixture
def card(emu):
    """The shared emulator, reset to its power-on state (lockstep) before each test."""
    emu.reset(lockstep_s=PERIOD_S)
    return emu


def _cfg(port: int, *extra):
    return load_default([*BASE, f"hal.umac.port={port}", *extra])


def run_with_hook(cfg, path, action, duration=DURATION_S):
    """``rtctl.runtime.runner.run`` with ``action(n)`` before write ``AT``; the run must get
    there."""
    with WriteHook(UmacHardware, AT, action) as hook:
        out = run_captured(cfg, path, hal="umac", duration=duration)
    assert hook.fired_n == AT, (out.error, out.fault)
    return out


def stall_the_card(card) -> dict:
    """Let STALL_CYCLES of card time pass with the host silent; the PLC has killed. Returns
    the card's state at the kill."""
    state = card.state()
    assert all(state["amp_enabled"]) and not state["killed_by_heartbeat"], state
    card.advance(STALL_CYCLES)
    state = card.state()
    assert state["killed_by_heartbeat"], state
    silent = state["plc_kill_cycle"] - state["heartbeat_cycle"]
    # after the timeout, at the PLC's next scan (one per tick of card time), never before
    assert HEARTBEAT_CYCLES < silent <= HEARTBEAT_CYCLES + TICK_CYCLES + 1, (silent, state)
    return state


def assert_gap_is_the_stall(reason: str, stall: int = STALL_CYCLES) -> None:
    """The reply that tripped is the first one the card made after the stall: its servo
    counter is ahead by the stall plus the one cycle line that fetched it (a line adds a host
    period of card time, LINE_CYCLES rounded to the servo grid)."""
    m = re.search(r"servo counter advanced (\d+) servo cycles", reason)
    assert m, reason
    gap = int(m.group(1))
    assert stall + math.floor(LINE_CYCLES) <= gap <= stall + math.ceil(LINE_CYCLES), (gap, reason)


def assert_killed_for_good(state: dict, enables_at_kill: int) -> None:
    """Amplifiers off, outputs zero, and no enable of a slider motor since the kill."""
    assert not any(state["amp_enabled"]), state["amp_enabled"]
    assert state["outputs_pct"] == [0.0] * 4, state["outputs_pct"]
    assert state["enables"] == enables_at_kill, "a killed motor was enabled again"
# ----------------------------------------------------------------------------- the card itself
def test_register_writes_cannot_re_enable_a_killed_motor():
    """The mechanism on the emulated card: after a kill, the cycle's output writes change
    nothing; only ``#nO`` (sent once per run, at the enable) turns an amplifier on."""
    cfg = load_default()
    card = Card(cfg)
    port = type("P", (), {"name": "t", "motor": 1, "cs": 1})()
    outs = list(cfg.hal.umac.output.variables)
    defs = list(cfg.hal.umac.output.registers)
    assert card.execute(" ".join(f"{v}->{d}" for v, d in zip(outs, defs)), port)[1] == 0
    assert card.execute("P101=0 #1O0#2O0#3O0#4O0", port)[1] == 0
    enables = card.enables
    card.execute(" ".join(f"{v}=1000" for v in outs), port)
    assert [card.motors[n].dac for n in card.numbers] == [1000] * 4
    card.execute("#1K#2K#3K#4K", port)
    card.execute(f"P100=5 {' '.join(f'{v}=2000' for v in outs)}", port)
    assert all(card.motors[n].mode == KILLED and card.motors[n].dac == 0 for n in card.numbers)
    assert card.enables == enables
    card.execute("#1O0", port)                     # an O-command does enable a killed motor
    assert card.motors[1].mode == OPEN and card.enables == enables + 1


def test_a_reply_with_the_plc_latch_set_trips_naming_the_heartbeat_plc():
    """The cycle reply carries P101: a set latch is a card kill, named."""
    cfg = load_default()
    hw = UmacHardware.from_config(cfg, build_core_arrays(cfg).model, 0.01)
    hw.state, hw._servo, hw._servo_active = HalState.ACTIVE, 100, True
    hw._hb = 17                               # the heartbeat the line wrote, read back
    ok = ["101", "0", "0", "0", "0", "0", "17"] + ["880000000000"] * 4
    assert hw._parse(ok) & HAL_FAULT_MASK == 0
    tripped = ["102", "0", "0", "0", "0", "1", "17"] + ok[7:]
    assert hw._parse(tripped) == HAL_AMP_FAULT and hw.state == HalState.ERROR
    assert "heartbeat PLC killed the motors" in hw.error and "P101 = 1" in hw.error


# ----------------------------------------------------------------------------- end to end
def _hal_reason(out) -> str:
    """The backend's latched reason: in the log's safe_stop event and the record."""
    stop = events(out.logs, "safe_stop")[-1]
    assert stop["hal_error"] == out.record.meta["hal_info"]["error"]
    return stop["hal_error"]


def _fault_exit(out) -> None:
    assert out.error is None, repr(out.error)
    assert out.result.exit_code == 1 and out.record.complete
    assert_record_intact(out.record)
    assert out.fault is not None and out.fault.source == "hal"
    assert out.record.meta["fault"]["message"] == out.fault.message


def _backend_clock(monkeypatch):
    """Every ``UmacHardware`` made from now on runs on this clock: the wall clock plus
    ``skip_ns``, which a test moves to make the host see a stall (its stall check and its reply
    deadlines read the same clock)."""
    class Clock:
        skip_ns = 0

        def __call__(self) -> int:
            return time.monotonic_ns() + self.skip_ns

    clock = Clock()
    monkeypatch.setattr(UmacHardware, "__init__",
                        functools.partialmethod(UmacHardware.__init__, clock=clock))
    return clock


def test_in_process_stall_longer_than_the_heartbeat_timeout_trips_without_sending(tmp_path,
                                                                                 card,
                                                                                 monkeypatch):
    """The loop blocks inside a cycle (the hook before write ``AT``) while the card's time
    passes the heartbeat timeout and its PLC kills the motors; the host's clock sees the same
    stall. The next cycle sends no output and trips, naming the stall."""
    clock = _backend_clock(monkeypatch)
    seen = {}

    def stall(n):
        seen["kill"] = stall_the_card(card)
        clock.skip_ns += int(STALL_CYCLES * SERVO_S * 1e9)     # the host's clock sees it too

    out = run_with_hook(_cfg(card.port), tmp_path / "r.npz", stall)
    _fault_exit(out)
    assert list(out.fault.names) == ["timeout"]
    reason = _hal_reason(out)
    assert "host stalled" in reason and "no output sent" in reason
    # the first exchange after the stall is the read of row AT + 1: it trips before sending
    assert out.fault.cycle == int(out.record["cycle"][AT]) + 1
    assert len(out.record) == AT + 2          # the stalled cycle, then the one that tripped
    state = card.state()
    assert state["killed_by_heartbeat"]
    assert state["plc_kill_cycle"] == seen["kill"]["plc_kill_cycle"]
    assert_killed_for_good(state, seen["kill"]["enables"])


def test_a_stall_the_host_clock_missed_is_caught_by_the_reply(tmp_path, card):
    """A host whose clock did not see the stall (so the stall check passes) still sends only
    register writes: the card stays killed and the reply's servo-counter jump trips, named."""
    cfg = _cfg(card.port)
    lag = [0]
    hw = UmacHardware.from_config(cfg, build_core_arrays(cfg).model, PERIOD_S)
    hw.clock = lambda: time.monotonic_ns() - lag[0]
    hw.transport.clock = hw.clock
    zs = np.zeros(4)
    try:
        hw.configure()
        assert hw.read(0, zs) & HAL_FAULT_MASK == 0
        # the platform must not fall meanwhile: the forces that hold the measured pose
        arrays = build_core_arrays(cfg)
        pose, _, _ = forward_kinematics_checked(arrays.model, zs, max_iter=50)
        hold, _ = hold_forces(arrays.params, arrays.opts, pose)
        hw.activate(hold)
        for _ in range(5):
            assert hw.read(0, zs) & HAL_FAULT_MASK == 0
            assert hw.write(0, hold) == 0
        t0 = time.monotonic_ns()
        before = stall_the_card(card)
        enables = before["enables"]
        lag[0] = time.monotonic_ns() - t0          # the host's clock skips the stall
        st = hw.read(0, zs)
        assert st == HAL_TIMEOUT and hw.state == HalState.ERROR
        assert "card kill: the servo counter advanced" in hw.error
        assert_gap_is_the_stall(hw.error)
        after = card.state()
        assert after["heartbeat"] != before["heartbeat"]     # the line with outputs was sent
        assert_killed_for_good(after, enables)
    finally:
        hw.close()
    assert hw.stop_confirmed is True
    assert_killed_for_good(card.state(), enables)


@pytest.mark.parametrize("kill", ["#1K#2K#3K#4K", "#3K"])
def test_a_kill_typed_on_another_connection_is_final_and_named(tmp_path, card, kill):
    seen = {}

    def kill_now(n):
        card.command(kill)
        seen["enables"] = card.state()["enables"]

    out = run_with_hook(_cfg(card.port), tmp_path / "r.npz", kill_now)
    _fault_exit(out)
    assert list(out.fault.names) == ["amp_fault"]
    reason = _hal_reason(out)
    assert reason.startswith("card kill")
    killed = [1, 2, 3, 4] if kill.count("K") == 4 else [3]
    for n in killed:
        assert f"motor {n}: amplifier disabled without a fault bit" in reason
    assert ("motor 1: amplifier disabled" in reason) == (1 in killed)
    # the kill lands after the exchange of row AT (the hook runs before write AT); the next
    # exchange, the read of row AT + 1, carries the status words that show it
    assert out.fault.cycle == int(out.record["cycle"][AT]) + 1
    assert len(out.record) == AT + 2
    state = card.state()
    assert not state["killed_by_heartbeat"]
    assert_killed_for_good(state, seen["enables"])
    assert [e for e in events(out.logs, "umac_stopped")]


#: the SIGSTOP run: real time (a signal must find it running) with overruns tolerated (the stop
#: itself skips cycles); a 1 s reply deadline and a 4.4 s heartbeat timeout (the host refuses to
#: send after 4.4 s), so the time the test holds the process stopped decides nothing: the stall
#: is the card time EMU ADVANCE lets pass
CLI_HEARTBEAT_CYCLES = 10000
CLI = ["loop.mode=realtime", "loop.overrun.window_cycles=1000", "loop.overrun.max_in_window=1000",
       "hal.umac.exchange_timeout_fraction=100",
       f"hal.umac.heartbeat.timeout_servo_cycles={CLI_HEARTBEAT_CYCLES}"]


def _cli_args(port: int, rec):
    return ["run", "--hal", "umac", "--duration", "60", "--record", str(rec),
            *sum((["--set", s] for s in [*BASE, *CLI]), []), "--set", f"hal.umac.port={port}"]


def _stopped(pid: int) -> bool:
    """The process is in the stopped state (Linux ``/proc/<pid>/stat``)."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0] in ("T", "t")


def test_sigstop_of_a_cli_run_past_the_heartbeat_timeout_is_final(tmp_path, card):
    """SIGSTOP a real ``rtctl run --hal umac``, let the card's time pass the heartbeat timeout
    (its PLC kills the motors), then SIGCONT: the host's clock saw a short stop, so it sends,
    and the first reply the card made after the stall trips naming the kill; exit 1, the
    record complete and the amplifiers off to the end."""
    from rtctl.runtime.telemetry import load_record
    stall = CLI_HEARTBEAT_CYCLES + int(TICK_CYCLES) + 2
    rec_path = tmp_path / "stop.npz"
    run = SubprocessRun(_cli_args(card.port, rec_path), tmp_path)
    try:
        assert run.wait_event("loop_start", 120.0), run.stderr()[-2000:]
        assert wait_until(lambda: any(card.state()["outputs_pct"]), 60.0)
        assert all(card.state()["amp_enabled"]) and run.proc.poll() is None
        run.signal(signal.SIGSTOP)
        try:
            assert wait_until(lambda: _stopped(run.proc.pid), 60.0)
            card.advance(stall)
            state = card.state()
            # a line sent just before the stop may reach the card after the advance (its
            # heartbeat then postdates the kill): the kill itself is what is asserted here
            assert state["killed_by_heartbeat"], state
            enables = state["enables"]
        finally:
            run.signal(signal.SIGCONT)
        code = run.wait(60.0)
    finally:
        run.kill()
    assert code == 1, run.stderr()[-3000:]
    stop = [e for e in run.log() if e.get("event") == "safe_stop"]
    assert stop and stop[-1]["fault"], run.stderr()[-3000:]
    message, reason = stop[-1]["fault"], stop[-1]["hal_error"]
    assert "hal trip" in message
    assert reason.startswith("card kill: the servo counter advanced"), reason
    assert_gap_is_the_stall(reason, stall)
    assert_killed_for_good(card.state(), enables)
    rec = load_record(rec_path)
    assert rec.complete and len(rec) == rec.meta["loop"]["cycles"]
    assert_record_intact(rec)
    assert rec.meta["fault"]["message"] == message
