"""The fault matrix on the UMAC backend, end to end: ``rtctl.runtime.runner.run(hal="umac")`` (or
the ``rtctl run`` command) against the card emulator in its own process.

Each fault is injected at the n-th in-loop write (row n of the record), through the
emulator (``EMU INJECT``: drop, stall, garbage, ERRnnn, count mismatch, amplifier fault, encoder
jump), through a loopback relay that damages one reply (cut, cut and close, NaN), through the
loop's sleeper (overrun storm), a limit, a signal, or by killing a process. Each test checks:

* the right fault trips within two cycles of the injection;
* the outputs go to zero and the kill reaches the card: the emulator reports zero outputs,
  every amplifier disabled, and (except where the host died) that the host, not the heartbeat
  PLC, did it;
* the record read back from disk holds every cycle up to the fault, the log names the cause,
  and the exit code is 1 (0 for SIGINT / SIGTERM, operator stops).

The machine runs at 100 Hz, holding a fixed pose under gravity with PD + gravity compensation;
gains that pass the gain check at that rate with one cycle of delay.

No outcome depends on the machine's load. The emulated card's servo clock is in lockstep
(``EMU RESET LOCKSTEP``: every cycle line advances it by one host period, nothing else does),
and the host runs in fast mode, or in real time with an injected clock, or (the command-line
runs that a signal or SIGKILL ends) in real time with overruns tolerated, so the card sees the
same cycles whatever the scheduler does. The reply deadline is 20 periods (200 ms) and the
heartbeat timeout 1000 servo cycles (0.44 s of card time, which passes only with cycle lines
or ``EMU ADVANCE``), so a loaded machine trips neither; the faults that must miss the deadline
miss it by far (a 0.6 s stall, a reply held 1 s). Each test starts on a card reset to its
power-on state (``EMU RESET``): none depends on the one before.
"""

from __future__ import annotations

import signal
import threading

import numpy as np
import pytest

from hal.umac.backend import UmacHardware
from rtctl.config.loader import load_default
from sim_hal.emulator_process import start_emulator_process
from tests.faults import (FaultProxy, SubprocessRun, WriteHook, assert_record_intact,
                          assert_safe_stop, assert_signal_stop, events, refused_port, run_captured,
                          skip_unless_selected_slow, wait_until)

RATE_HZ = 100
PERIOD_S = 1.0 / RATE_HZ
HEARTBEAT_CYCLES = 1000     # servo cycles of card time: > 2 reply deadlines (the backend's check)
BASE = [f"loop.rate_hz={RATE_HZ}", "loop.mode=fast", "controller.type=pd_gravity",
        "trajectory.kind=circle", "trajectory.radius=0.0", "trajectory.frequency=0.0",
        "controller.gains.kp=[20000.0, 20000.0, 200.0]",
        "controller.gains.kd=[800.0, 800.0, 8.0]",
        # the platform sags ~1 cm before the first force lands at 100 Hz (see docs/safety.md)
        "supervisor.following_error_max=[0.03, 0.03, 0.2]", "telemetry.csv=false",
        # a 200 ms reply deadline: a loaded test machine delays the emulator's replies by a
        # few ms (up to ~30 ms seen), and a spurious timeout would void the test
        "hal.umac.exchange_timeout_fraction=20",
        f"hal.umac.heartbeat.timeout_servo_cycles={HEARTBEAT_CYCLES}",
        # these gains pass the sampled-data check at 100 Hz (spectral radius 0.976); the check
        # is off so that a change to it cannot void this matrix (it has its own tests)
        "gain_check.enabled=false"]
AT = 30                     # the write (row) before which a fault is injected
DURATION_S = 0.6            # 60 cycles: the fault lands in the middle


def cfg_for(port: int, *extra):
    return load_default([*BASE, f"hal.umac.port={port}", *extra])


def lockstep_card(cfg, period_s: float = PERIOD_S):
    """An emulator process whose servo clock advances ``period_s`` per cycle line."""
    return start_emulator_process(cfg, port=0, lockstep_s=period_s)


@pytest.fixture(scope="module")
def emu():
    handle = lockstep_card(load_default(BASE))
    yield handle
    handle.stop()


@pytest.fixture
def card(emu):
    """The shared emulator, reset to its power-on state (lockstep) before each test."""
    emu.reset(lockstep_s=PERIOD_S)
    return emu


def umac_run(tmp_path, port, *extra, inject=None, at=AT, duration=DURATION_S, **kw):
    """One run with ``inject(n)`` called before write ``at``; returns (outcome, hook)."""
    cfg = cfg_for(port, *extra)
    with WriteHook(UmacHardware, at, inject or (lambda n: None)) as hook:
        out = run_captured(cfg, tmp_path / "r.npz", hal="umac", duration=duration, **kw)
    if inject is not None:          # the run got as far as the injection
        assert out.error is None and len(out.record) > at, (out.error, out.fault)
    return out, hook


def assert_card_stopped(emu, *, by_heartbeat: bool = False) -> dict:
    state = emu.state()
    assert state["outputs_pct"] == [0.0] * 4, state["outputs_pct"]
    assert not any(state["amp_enabled"]), state["amp_enabled"]
    assert state["killed_by_heartbeat"] == by_heartbeat
    return state


def assert_ran_with_force(out, rows: int) -> None:
    """The machine was really driven before the fault (gravity compensation)."""
    f = out.record.cols("F", "_cmd_n")[:rows]
    assert np.all(np.max(np.abs(f[5:]), axis=1) > 50.0)


def assert_cause_logged(out, *words) -> None:
    text = repr(out.logs)
    for w in words:
        assert w in text, f"{w!r} not named in the log"


def assert_fault_exit(out) -> None:
    assert out.error is None, repr(out.error)
    assert out.result.exit_code == 1 and out.record.complete


# ----------------------------------------------------------------------------- link faults
@pytest.mark.parametrize("spec, names, cause", [
    ("drop", ["io_error"], "closed"),
    ("stall:0.6", ["timeout"], "deadline"),       # 3 deadlines
    ("garbage:5", ["protocol"], "garbage"),
    ("err:3", ["device_error"], "ERR003"),
    ("count_mismatch:-1", ["protocol"], "reply lines"),
    ("count_mismatch:1", ["protocol"], "reply lines"),
    ("amp_fault:2", ["amp_fault"], "amplifier"),
], ids=lambda v: v if isinstance(v, str) else None)
def test_link_fault_injected_by_the_card_trips_and_stops(tmp_path, card, spec, names, cause):
    out, hook = umac_run(tmp_path, card.port, inject=lambda n: card.inject(spec))
    assert hook.fired_n == AT
    assert_safe_stop(out, source="hal", names=names, detected_at=int(out.record["cycle"][AT]))
    assert_fault_exit(out)
    assert_ran_with_force(out, AT)
    state = assert_card_stopped(card)
    if spec.startswith("amp_fault"):
        assert state["amp_fault"] == [False, True, False, False]
    assert_cause_logged(out, cause)


def test_a_card_a_reply_behind_trips_on_the_heartbeat_echo_and_says_the_stop_is_unconfirmed(
        tmp_path, card):
    """``lag``: from the injection on, every reply is the one due to the line before, each of
    the right shape. The first cycle reply after it reads back the previous heartbeat: a stale
    reply, tripped in that cycle. The card still executes every line, so it gets the zero and
    the kill; but it still answers a reply behind, so the stop's read-back of the amplifiers
    gets the kill's (empty) reply: the stop is unconfirmed, exit code 3, and says why."""
    out, hook = umac_run(tmp_path, card.port, inject=lambda n: card.inject("lag"))
    assert hook.fired_n == AT
    assert_safe_stop(out, source="hal", names=["protocol"],
                     detected_at=int(out.record["cycle"][AT]))
    assert out.error is None and out.record.complete
    assert out.result.exit_code == 3 and not out.result.stop_confirmed
    assert "amplifiers not read back" in out.result.stop_unconfirmed_reason, out.result
    assert_ran_with_force(out, AT)
    assert_card_stopped(card)
    assert_cause_logged(out, "stale reply")


#: 50 Hz through the relay (its threads share the controller's process), no gravity (no sag
#: at the lower rate); the reply deadline is 20 periods (0.4 s), a slow reply is held 1.5 s
RELAYED_HZ = 50
RELAYED = [f"loop.rate_hz={RELAYED_HZ}", "plant.gravity=0.0", "machine.gravity=0.0",
           "controller.gains.kp=[8000.0, 8000.0, 80.0]", "controller.gains.kd=[400.0, 400.0, 4.0]",
           "hal.umac.heartbeat.timeout_servo_cycles=2000"]        # > 2 deadlines at 50 Hz
RELAYED_AT = 15


@pytest.fixture(scope="module")
def quiet_card():
    handle = lockstep_card(load_default([*BASE, *RELAYED]), 1.0 / RELAYED_HZ)
    yield handle
    handle.stop()


@pytest.mark.parametrize("kind, names, cause", [
    ("cut", ["timeout"], "deadline"),
    ("cut_close", ["io_error"], "closed"),
    ("nan", ["bad_value"], "non-finite"),
    ("slow", ["timeout"], "deadline"),
])
def test_damaged_reply_trips_and_stops(tmp_path, quiet_card, kind, names, cause):
    quiet_card.reset(lockstep_s=1.0 / RELAYED_HZ)
    with FaultProxy(("127.0.0.1", quiet_card.port)) as relay:
        # the set-up deadline outlasts the held reply (1.5 s), so the stop's resync gets
        # through and the kill is confirmed
        out, hook = umac_run(tmp_path, relay.port, *RELAYED, "hal.umac.setup_timeout_s=4.0",
                             at=RELAYED_AT, duration=1.0,
                             inject=lambda n: relay.arm(kind, delay_s=1.5))
        assert relay.replies_damaged == 1, (out.error, out.fault)
    assert_safe_stop(out, source="hal", names=names,
                     detected_at=int(out.record["cycle"][RELAYED_AT]))
    assert_fault_exit(out)
    assert_cause_logged(out, cause)
    assert_card_stopped(quiet_card)


def test_replies_split_into_single_bytes_are_not_a_fault(tmp_path, quiet_card):
    quiet_card.reset(lockstep_s=1.0 / RELAYED_HZ)
    with FaultProxy(("127.0.0.1", quiet_card.port)) as relay:
        out, _ = umac_run(tmp_path, relay.port, *RELAYED, at=5, duration=1.0,
                          inject=lambda n: relay.arm("split"))
    assert out.error is None and out.fault is None and out.result.exit_code == 0
    assert len(out.record) == 50
    assert_record_intact(out.record)
    assert_card_stopped(quiet_card)


SLOW_CARD = ["loop.rate_hz=50", "hal.umac.emulator.latency_us=9000", "plant.gravity=0.0",
             "machine.gravity=0.0", "hal.umac.heartbeat.timeout_servo_cycles=2000"]


@pytest.fixture(scope="module")
def slow_card():
    """A card that answers every request 9 ms late (far inside the 0.4 s reply deadline at
    50 Hz): the stop's zero + kill must wait for its replies rather than give up."""
    handle = lockstep_card(load_default([*BASE, *SLOW_CARD]), 1.0 / 50)
    yield handle
    handle.stop()


@pytest.mark.parametrize("spec", ["garbage:3", "err:3"])
def test_slow_card_the_host_confirms_its_own_stop(tmp_path, slow_card, spec):
    """The safe stop after a link fault must get zero + kill through to a slow card and confirm
    it, without relying on the heartbeat PLC (which only acts 100 ms later)."""
    slow_card.reset(lockstep_s=1.0 / 50)
    out, _ = umac_run(tmp_path, slow_card.port, *SLOW_CARD, at=15, duration=1.0,
                      inject=lambda n: slow_card.inject(spec))
    assert out.fault is not None and out.fault.source == "hal"
    unconfirmed = events(out.logs, "umac_stop_unconfirmed")
    state = slow_card.state()
    assert not unconfirmed, [e["reason"] for e in unconfirmed]
    assert not any(state["amp_enabled"]) and not state["killed_by_heartbeat"], state


@pytest.mark.parametrize("latency_us", [0.0, 9000.0])
def test_the_last_motor_command_of_a_stop_is_a_kill(tmp_path, monkeypatch, latency_us):
    """``#nO0`` re-enables a killed amplifier (it is how ``activate()`` enables them), so no
    output command may reach the card after the stop's kill: the card would be left with its
    amplifiers on. Traced on an in-process emulator (same card model, same protocol)."""
    import re

    from sim_hal import emulator_card
    from sim_hal.emulator import Emulator, parse_fault
    trace: list[str] = []
    orig = emulator_card.Card.execute

    def execute(card, text, port):
        if port.name != "plc" and re.search(r"#\d+(O|K)", text.upper()):
            trace.append(text.upper())
        return orig(card, text, port)

    monkeypatch.setattr(emulator_card.Card, "execute", execute)
    extra = [*SLOW_CARD[:1], f"hal.umac.emulator.latency_us={latency_us}", *SLOW_CARD[2:]]
    emu = Emulator(load_default([*BASE, *extra]), port=0, lockstep_s=1.0 / 50)
    port = emu.start()
    try:
        out, _ = umac_run(tmp_path, port, *extra, at=15, duration=1.0,
                          inject=lambda n: emu.apply_fault(parse_fault("garbage:3")))
        state = emu.state()
    finally:
        emu.stop()
    assert out.fault is not None and out.fault.source == "hal"
    kills = [i for i, t in enumerate(trace) if re.search(r"#\d+K", t)]
    assert kills, "no kill reached the card"
    after = [t for t in trace[kills[-1] + 1:] if re.search(r"#\d+O", t)]
    assert not after, f"output commands after the last kill: {after}"
    assert not any(state["amp_enabled"]), state["amp_enabled"]


# ----------------------------------------------------------------------------- host-side faults
def test_encoder_jump_on_the_card_trips_the_consistency_check(tmp_path, card):
    out, _ = umac_run(tmp_path, card.port, inject=lambda n: card.inject("encoder_jump:1:100000"))
    assert_safe_stop(out, source="core", names=["encoder_fault"],
                     detected_at=int(out.record["cycle"][AT]))
    assert_fault_exit(out)
    assert_card_stopped(card)


def test_force_limit_trip_zeroes_and_kills_on_the_card(tmp_path, card):
    # the enable holds the start pose (no sag, so no transient to trip on): the trip level is
    # put below the largest force that holds the start pose, so the first computed force,
    # which carries gravity, crosses it
    from rtctl.config.build import build_core_arrays
    from rtctl.control.core import Core, LeadIn
    from rtctl.control.hold import hold_forces
    cfg0 = cfg_for(card.port, "allocation.kind=min_norm")
    core = Core(build_core_arrays(cfg0), LeadIn.from_config(cfg0))
    hold, _ = hold_forces(core.params, core.opts, cfg0["plant"]["initial_pose"])
    trip = round(0.8 * float(np.max(np.abs(hold))), 1)
    out, _ = umac_run(tmp_path, card.port,
                      f"supervisor.force_trip=[{trip}, {trip}, {trip}, {trip}]",
                      "allocation.kind=min_norm")
    rec = out.record
    beyond = np.nonzero(np.max(np.abs(rec.cols("F", "_ctrl_n")), axis=1) > trip)[0]
    assert beyond.size, "the forces never exceed the trip level"
    assert_safe_stop(out, source="core", names=["force_limit"],
                     detected_at=int(rec["cycle"][beyond[0]]), within=0)
    assert_fault_exit(out)
    assert_card_stopped(card)


class _LateClock:
    """The loop's clock [ns]: 1 us per read, a sleep adds its time, and once ``late`` is set
    every sleep wakes two periods late (the OS delaying the loop)."""

    def __init__(self) -> None:
        self.t, self.late = 10**12, threading.Event()

    def clock(self) -> int:
        self.t += 1000
        return self.t

    def sleep(self, s: float) -> None:
        self.t += int(s * 1e9) + (int(2 * PERIOD_S * 1e9) if self.late.is_set() else 0)


def test_overrun_storm_on_the_link_trips_and_stops(tmp_path, card):
    clk = _LateClock()
    out, _ = umac_run(tmp_path, card.port, "loop.mode=realtime", "loop.overrun.max_in_window=5",
                      "loop.overrun.window_cycles=100", inject=lambda n: clk.late.set(),
                      clock=clk.clock, sleeper=clk.sleep)
    rec = out.record
    assert rec["overruns_total"][AT - 1] == 0
    shows = int(np.nonzero(rec["overruns_total"] >= 5)[0][0])
    assert_safe_stop(out, source="overrun", names=["overrun"],
                     detected_at=int(rec["cycle"][shows]), within=0)
    assert_fault_exit(out)
    assert_card_stopped(card)


# ---------------------------------------------------------------------- start-up and processes
def test_connection_refused_at_start_fails_before_any_cycle(tmp_path):
    with refused_port() as port:
        out = run_captured(cfg_for(port), tmp_path / "r.npz", hal="umac", duration=DURATION_S)
    from hal.interface import HalError
    assert isinstance(out.error, HalError) and "cannot connect" in str(out.error)
    assert len(out.record) == 0 and out.record.complete
    assert out.fault.source == "exception" and "cannot connect" in out.fault.message
    assert "cannot connect" in events(out.logs, "safe_stop")[-1]["fault"]


def test_connection_refused_cli_exits_1_naming_the_address(tmp_path):
    with refused_port() as port:
        run = SubprocessRun(["run", "--hal", "umac", "--duration", "0.5", "--record",
                             str(tmp_path / "r.npz"), *sum((["--set", s] for s in BASE), []),
                             "--set", f"hal.umac.port={port}"], tmp_path)
        code = run.wait(120.0)
    assert code == 1
    assert "cannot connect" in run.stderr() and f"127.0.0.1:{port}" in run.stderr()


def test_emulator_killed_mid_run_trips_io_error_and_reports_the_unconfirmed_stop(tmp_path):
    handle = lockstep_card(load_default(BASE))
    try:
        out, _ = umac_run(tmp_path, handle.port, inject=lambda n: handle.kill())
    finally:
        handle.stop()
    assert_safe_stop(out, source="hal", names=["io_error"],
                     detected_at=int(out.record["cycle"][AT]))
    # the card is gone: the kill cannot be confirmed, which has its own exit code (3)
    assert out.error is None and out.result.exit_code == 3 and out.record.complete
    assert out.result.stop_confirmed is False and out.record.meta["stop"]["confirmed"] is False
    assert events(out.logs, "umac_stop_unconfirmed"), "the stop could not be confirmed: say so"


#: the command-line runs that a signal or SIGKILL ends run in real time (they must last until
#: then); a loaded machine may make their cycles late, which must not end them first
CLI_REALTIME = ["loop.mode=realtime", "loop.overrun.window_cycles=1000",
                "loop.overrun.max_in_window=1000"]


def _cli_args(port: int, rec, *extra):
    return ["run", "--hal", "umac", "--duration", "60", "--record", str(rec),
            *sum((["--set", s] for s in [*BASE, *CLI_REALTIME]), []),
            "--set", f"hal.umac.port={port}", *extra]


# SIGTERM (what systemd and kill send) in the default run; the signal handling is the runner's,
# tested for all five signals over sim in test_fault_matrix_sim.py: SIGINT here is `-m slow`
@pytest.mark.parametrize("sig", [signal.SIGTERM,
                                 pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_signal_to_a_umac_cli_run_zeroes_and_kills_on_the_card(tmp_path, card, sig):
    from rtctl.runtime.telemetry import load_record
    rng = np.random.default_rng(200 + int(sig))
    rec_path = tmp_path / "sig.npz"
    run = SubprocessRun(_cli_args(card.port, rec_path), tmp_path)
    try:
        assert run.wait_event("loop_start", 120.0), run.stderr()[-2000:]
        assert wait_until(lambda: any(card.state()["outputs_pct"]), 60.0)
        threading.Event().wait(float(rng.uniform(0.1, 0.4)))
        assert all(card.state()["amp_enabled"]), "the run stopped before the signal"
        run.signal(sig)
        code = run.wait(60.0)
    finally:
        run.kill()
    log = assert_signal_stop(run, code, sig)
    assert any(e.get("event") == "umac_stopped" for e in log)
    rec = load_record(rec_path)
    assert rec.complete and len(rec) == rec.meta["loop"]["cycles"]
    assert_record_intact(rec)
    assert_card_stopped(card)


def test_controller_killed_the_heartbeat_plc_kills_and_the_record_survives(tmp_path, card):
    from rtctl.runtime.telemetry import load_record
    rec_path = tmp_path / "kill.npz"
    run = SubprocessRun(_cli_args(card.port, rec_path, "--set", "telemetry.block_cycles=16"),
                        tmp_path)
    try:
        assert run.wait_event("loop_start", 120.0), run.stderr()[-2000:]
        assert wait_until(lambda: any(card.state()["outputs_pct"]), 60.0)
        threading.Event().wait(0.3)
        before = card.state()
        assert run.proc.poll() is None, run.stderr()[-3000:]
        assert all(before["amp_enabled"]) and not before["killed_by_heartbeat"], before
        run.kill()                                           # SIGKILL: no safe stop runs
        run.proc.wait(60.0)
    finally:
        run.kill()
    # in lockstep the card's time stands still with the host gone: let the timeout pass
    silent_state = card.state()
    assert all(silent_state["amp_enabled"]) and not silent_state["killed_by_heartbeat"]
    servo_s = float(load_default(BASE).hal.umac.emulator.i10) / 8388608.0 * 1e-3
    tick_cycles = 1.0 / float(load_default(BASE).hal.umac.emulator.tick_hz) / servo_s
    card.advance(HEARTBEAT_CYCLES)                           # exactly the timeout: alive
    assert all(card.state()["amp_enabled"])
    card.advance(int(tick_cycles) + 2)
    state = assert_card_stopped(card, by_heartbeat=True)
    silent = state["plc_kill_cycle"] - state["heartbeat_cycle"]
    # after the timeout, at the PLC's next scan (one per tick of card time), never before
    assert HEARTBEAT_CYCLES < silent <= HEARTBEAT_CYCLES + tick_cycles + 1, (silent, state)
    rec = load_record(rec_path)                              # the partial run directory
    assert not rec.complete and len(rec) >= 10
    assert_record_intact(rec)
    assert np.all(rec["stop_state"] == 0)


# ----------------------------------------------------------------------------- the soak command
#: 50 Hz, gains that pass the gain check, no gravity (no sag before the first force lands);
#: the soak is a real-time run on a wall-clock card, so its smoke gets a 0.4 s reply deadline,
#: a 0.89 s heartbeat and tolerates overruns: a loaded machine cannot fail it
SOAK_50HZ = ["--set", "loop.rate_hz=50", "--set", "controller.gains.kp=[8000.0, 8000.0, 80.0]",
             "--set", "controller.gains.kd=[400.0, 400.0, 4.0]", "--set", "plant.gravity=0.0",
             "--set", "machine.gravity=0.0", "--set", "hal.umac.exchange_timeout_fraction=20",
             "--set", "hal.umac.heartbeat.timeout_servo_cycles=2000",
             "--set", "loop.overrun.window_cycles=1000", "--set", "loop.overrun.max_in_window=1000",
             # the 20-period deadline makes the link accept 20 cycles of delay, which these
             # gains do not pass; the smoke tests the soak's timing report, not the gains
             "--set", "gain_check.enabled=false"]


def _soak_cli(tmp_path, *args, name="soak"):
    return SubprocessRun(["soak", "--record", str(tmp_path / f"{name}.npz"),
                          "--json", str(tmp_path / f"{name}.json"), *args], tmp_path, name)


@pytest.mark.parametrize("args, message", [
    (["--minutes", "0"], "--minutes = 0.0"),
    (["--minutes", "nan"], "--minutes = nan"),
    (["--jitter-us", "-1"], "--jitter-us = -1.0"),
    (["--max-missed", "-3"], "--max-missed = -3"),
    (["--set", "loop.rate_hz=fast"], "loop.rate_hz = 'fast'"),
])
def test_soak_cli_rejects_bad_arguments_naming_them(args, message, capsys):
    from rtctl.cli.main import main
    assert main(["soak", *args]) == 2
    assert message in capsys.readouterr().err


def test_soak_smoke_reports_timing_and_passes(tmp_path):
    import json

    from rtctl.runtime.telemetry import load_record
    run = _soak_cli(tmp_path, "--minutes", "0.05", "--jitter-us", "300", *SOAK_50HZ)
    assert run.wait(180.0) == 0, run.stderr()[-3000:]
    report = json.loads((tmp_path / "soak.json").read_text())
    assert report["fault"] is None and report["cycles"] == 150 and report["jitter_us"] == 300.0
    rec = load_record(tmp_path / "soak.npz")
    assert len(rec) == 150 and rec.meta["hal"] == "umac"
    assert report["missed"] == int(rec["missed_total"][-1])
    assert report["lateness_us"]["max"] == pytest.approx(rec["lateness_ns"].max() * 1e-3)
    assert report["rtt_us"]["p50"] > 0 and report["rtt_us"]["max"] >= report["rtt_us"]["p99"]
    assert "PASS" in run.stdout() and "deadline misses" in run.stdout()


def test_soak_with_replies_later_than_the_deadline_fails_naming_the_deadline(tmp_path):
    """9 ms replies at 100 Hz (8 ms deadline): the backend refuses the link at start-up."""
    run = _soak_cli(tmp_path, "--minutes", "0.05", "--jitter-us", "0", "--latency-us", "9000")
    assert run.wait(180.0) == 1, run.stderr()[-3000:]
    assert "missed its deadline" in run.stderr()


@pytest.mark.slow
def test_soak_twenty_seconds_with_jitter(tmp_path, request):
    """The 20-second smoke of ``rtctl soak``: it runs, and its report agrees with its record.
    Whether it passes depends on the machine's load (a reply later than 8 ms is a fault)."""
    import json
    skip_unless_selected_slow(request)

    from rtctl.runtime.telemetry import load_record
    run = _soak_cli(tmp_path, "--minutes", str(20 / 60), "--jitter-us", "1000")
    code = run.wait(300.0)
    report = json.loads((tmp_path / "soak.json").read_text())
    rec = load_record(tmp_path / "soak.npz")
    assert code == report["exit_code"] == (0 if report["fault"] is None else 1)
    assert report["cycles"] == len(rec) and (report["fault"] is not None or len(rec) == 2000)
    assert report["missed"] == int(rec["missed_total"][-1])
    assert report["overruns"] == int(rec["overruns_total"][-1])
    assert report["lateness_us"]["p99"] == pytest.approx(
        np.percentile(rec["lateness_ns"] * 1e-3, 99))
    assert_record_intact(rec)
    if report["fault"] is not None:
        assert report["fault"]["source"] == "hal", report["fault"]["message"]
