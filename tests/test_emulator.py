"""The card emulator: command interpreter, output chain, protections, the heartbeat PLC (the very
file the machine runs), the TCP server's request types and faults, the process and the CLI."""

from __future__ import annotations

import json
import math
import re
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from hal.umac import protocol as P
from rtctl.model import layout as L
from hal.umac.scaling import build_scale, force_from_percent
from hal.umac.transport import Transport
from rtctl.config.loader import config_from_dict
from sim_hal import emulator_servo as SV
from sim_hal.emulator import DEFAULT_PLC_FILE, Emulator, parse_fault
from sim_hal.emulator_process import start_emulator_process
from sim_hal.emulator_card import CLOSED, KILLED, OPEN, Card, Port
from sim_hal.emulator_commands import Commands
from sim_hal.emulator_plc import PlcError, PlcProgram, parse_condition, parse_expression
from sim_hal.plant import plant_measure, plant_step

QUIET_PLANT = {"gravity": 0.0, "disturbance": {"amplitude": [0.0, 0.0, 0.0]}}
AMP_ENABLED, OPEN_LOOP = 1 << (24 + 19), 1 << (24 + 18)


def _cfg(umac=None, **sections):
    return config_from_dict({"plant": QUIET_PLANT, "hal": {"umac": umac or {}}, **sections})


class FakeClock:
    def __init__(self):
        self.t = 1_000_000_000

    def __call__(self):
        return self.t


@pytest.fixture(scope="module")
def cfg():
    return _cfg()


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture
def card(cfg, clock):
    c = Card(cfg, clock)
    c.download(DEFAULT_PLC_FILE.read_text())
    return c


def run(card, text, port=None):
    return card.execute(text, port or Port())


def tick(card, clock, cycles):
    clock.t += int(round(cycles * card.servo_period_s * 1e9))
    card.advance()


# ----------------------------------------------------------------------------- interpreter
def test_identity_and_variables(card):
    assert run(card, "ver cid type") == (["1.947", "602413", "TURBO2"], 0)
    assert run(card, "I10 I169") == (["3713707", "26214"], 0)
    assert run(card, "P1..3=2.5*2 P1..3 P4") == (["5", "5", "5", "0"], 0)
    assert run(card, "p7=-0.125 P7 q1=$10 Q1") == (["-0.125", "16"], 0)
    assert run(card, "M5->Y:$78003,8,16,S M5-> M0->") == (["Y:$78003,8,16,S", "X:$0,0,24,U"], 0)


def test_servo_counter_follows_the_clock(card, clock):
    m0 = float(run(card, "M0")[0][0])
    tick(card, clock, 10)
    assert float(run(card, "M0")[0][0]) == m0 + 10


def test_unknown_command_answers_err003_and_stops_the_line(card):
    lines, err = run(card, "P1=1 P1 XYZ P1=2")
    assert (lines, err) == (["1"], 3)
    assert run(card, "P1") == (["1"], 0)
    assert run(card, "#99P")[1] == 3 and run(card, "P1..2000")[1] == 3


def test_motor_addressing_and_modes(card):
    port = Port()
    assert run(card, "#3 #", port) == (["3"], 0)
    run(card, "#1O20 #2O-150 #3J/", port)
    m1, m2, m3 = (card.motors[n] for n in (1, 2, 3))
    assert (m1.mode, m2.mode, m3.mode) == (OPEN, OPEN, CLOSED)
    assert m1.dac == round(0.2 * 26214) and m2.out_pct == -100.0       # O saturates at 100 %
    words = [int(w, 16) for w in run(card, "#1?#3?#4?")[0]]
    assert words[0] & AMP_ENABLED and words[0] & OPEN_LOOP
    assert words[1] & AMP_ENABLED and not words[1] & OPEN_LOOP
    assert not words[2] & AMP_ENABLED
    run(card, "#1K A", port)
    assert m1.mode == KILLED and m2.mode == CLOSED                   # A closes open loops
    run(card, "\x0b")
    assert all(card.motors[n].mode == KILLED for n in range(1, 5))
    assert len(run(card, "\x02")[0][0].split()) == 8                 # Ctrl-B: 8 status words


def test_output_chain_matches_the_scaling_twin(cfg, card):
    """The emulator's DAC -> volts -> torque -> force chain against hal.umac.scaling."""
    scale = build_scale(cfg.hal.umac)
    rng = np.random.default_rng(5)
    for pct in rng.uniform(-100.0, 100.0, size=(20, 4)):
        for i, n in enumerate(card.numbers):
            card.output(card.motors[n], pct[i])
        got = np.array([card._force_from_dac(card.motors[n]) for n in card.numbers])
        want = np.zeros(4)
        force_from_percent(scale, pct, want)
        one_dac = abs(want / np.where(pct == 0, 1, pct)) * 100.0 / 26214   # N per DAC unit
        assert np.all(np.abs(got - want) <= 0.51 * one_dac + 1e-9)


def test_soft_limit_and_amp_fault_kill_the_motor(card, clock):
    run(card, "#1O0#2O0#3O0#4O0")
    pos = card.motors[2].counts
    run(card, f"I213={pos - 100:.0f}")
    tick(card, clock, 3)
    m2 = card.motors[2]
    assert m2.mode == KILLED and m2.pos_limit
    assert int(run(card, "#2?")[0][0], 16) & (1 << (24 + 21))
    card.set_amp_fault(3)
    assert card.motors[3].mode == KILLED and int(run(card, "#3?")[0][0], 16) & (1 << 3)
    run(card, "#3O10")
    assert card.motors[3].mode == KILLED                             # a faulted amp stays off
    card.clear_faults()
    run(card, "#3O10")
    assert card.motors[3].mode == OPEN


def test_reply_framing_follows_i3_and_i6(card):
    assert card.format_reply(["1"], 0) == b"\n1\r"                 # power-on I3=1: LF framing
    run(card, "I3=2 I6=1")
    assert card.format_reply(["1", "2"], 0) == b"1\r2\r\x06"
    assert card.format_reply([], 3) == b"\x07ERR003\r"
    run(card, "I6=0")
    assert card.format_reply([], 3) == b"\x07"


# ----------------------------------------------------------------------------- servo batches
def _servo_args(card):
    return (card.sp, card.model, card.plant, card.sliders, card.ivar, card.pstate, card.rng,
            card.mst, card.flags)


def _twin_cycle(sp, model, plant, sliders, ivar, pstate, rng, mst, flags, cycle0, ws, zs, f):
    """One servo cycle in plain Python (the plant and encoder kernels are tested elsewhere)."""
    period = sp[SV.SP_PERIOD]
    for i, m in enumerate(sliders):
        sign, cpm, lead, eta, t_amp = (sp[k + i] for k in (SV.SP_SIGN, SV.SP_CPM, SV.SP_LEAD,
                                                            SV.SP_ETA, SV.SP_T_AMP))
        if mst[SV.MS_MODE, m] == CLOSED:
            err = (mst[SV.MS_TARGET, m] - mst[SV.MS_COUNTS, m]) / cpm * sign
            force = sp[SV.SP_KP] * err - sp[SV.SP_KD] * mst[SV.MS_VEL, m] / period / cpm * sign
            volts = sign * force * lead / (2 * math.pi * eta) / t_amp * sp[SV.SP_V_AMP]
            lim = ivar[SV.IV_DAC_MAX, m]
            mst[SV.MS_DAC, m] = round(min(max(volts / 10 * 32767, -lim), lim))
            mst[SV.MS_OUT_PCT, m] = 100.0 * mst[SV.MS_DAC, m] / lim
        torque = min(max(mst[SV.MS_DAC, m] / 32767 * 10 / sp[SV.SP_V_AMP], -1.0), 1.0) * t_amp
        f[i] = 0.0 if mst[SV.MS_MODE, m] == KILLED else sign * torque * 2 * math.pi * eta / lead
    on = all(mst[SV.MS_MODE, m] != KILLED for m in sliders)
    if on and not flags[0]:
        assert plant_step(model, plant, pstate, f, (cycle0 + 1) * period, ws) == 0
    pstate[L.PS_T] = (cycle0 + 1) * period
    if not on:
        pstate[L.PS_QD:L.PS_QD + 3] = 0.0
        # the amplifiers follow their commands (0 when killed) with the lag, brakes or not
        fsat = plant[L.PL_FSAT:L.PL_FSAT + 4]
        fc = np.clip(f, -fsat, fsat)
        bw = plant[L.PL_AMP_BW:L.PL_AMP_BW + 4]
        famp = pstate[L.PS_FAMP:L.PS_FAMP + 4]
        pstate[L.PS_FAMP:L.PS_FAMP + 4] = fc + (famp - fc) * np.exp(-2 * np.pi * bw * period)
    prev = mst[SV.MS_COUNTS, sliders].copy()
    plant_measure(model, plant, pstate, rng, ws, zs)
    for i, m in enumerate(sliders):
        mst[SV.MS_COUNTS, m] = (sp[SV.SP_SIGN + i] * (zs[i] - sp[SV.SP_OFFSET + i])
                                * sp[SV.SP_CPM + i] + mst[SV.MS_JUMP, m])
        mst[SV.MS_VEL, m] = mst[SV.MS_COUNTS, m] - prev[i]
        if mst[SV.MS_MODE, m] == KILLED:
            continue
        counts, hi, lo = mst[SV.MS_COUNTS, m], ivar[SV.IV_HI, m], ivar[SV.IV_LO, m]
        mst[SV.MS_POS_LIMIT, m] = float(hi != 0 and counts > hi)
        mst[SV.MS_NEG_LIMIT, m] = float(lo != 0 and counts < lo)
        fe = ivar[SV.IV_FE, m]
        if mst[SV.MS_MODE, m] == CLOSED and fe > 0 and abs(mst[SV.MS_TARGET, m] - counts) * 16 > fe:
            mst[SV.MS_FE_FAULT, m] = 1.0
        cont = ivar[SV.IV_I2T_CONT, m] / 32767
        mst[SV.MS_I2T, m] = max(0.0, mst[SV.MS_I2T, m] + (mst[SV.MS_DAC, m] / 32767) ** 2
                                - cont * cont)
        if ivar[SV.IV_I2T_INT, m] > 0 and mst[SV.MS_I2T, m] > ivar[SV.IV_I2T_INT, m]:
            mst[SV.MS_I2T_FAULT, m] = 1.0
        if any(mst[k, m] for k in (SV.MS_POS_LIMIT, SV.MS_NEG_LIMIT, SV.MS_FE_FAULT,
                                   SV.MS_I2T_FAULT, SV.MS_AMP_FAULT)):
            mst[SV.MS_MODE, m], mst[SV.MS_OUT_PCT, m], mst[SV.MS_DAC, m] = KILLED, 0.0, 0.0


def _driven_card(cfg, clock):
    """A card with slider 1 in closed loop, 2..4 in open loop, and protections that trip
    within 40 servo cycles: motor 3's soft limit, motor 4's I2T."""
    card = Card(cfg, clock)
    run(card, "#1J/ #2O20 #3O-35 #4O90 I458=2")
    run(card, f"I313={card.motors[3].counts + 400:.0f} I314={card.motors[3].counts - 400:.0f}")
    card.motors[1].target += 1000.0        # a step for the closed loop (FE limit: 2000 counts)
    return card


def test_a_servo_batch_is_the_python_twin_cycle_by_cycle(cfg, clock):
    kernel, twin = _driven_card(cfg, clock), _driven_card(cfg, clock)
    zs, f, zs2, f2 = np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4)
    ws2 = np.zeros_like(twin.ws)
    for k in range(40):
        assert SV.servo_cycles(*_servo_args(kernel), k, 1, kernel.ws, zs, f) == 0
        _twin_cycle(*_servo_args(twin), k, ws2, zs2, f2)
        np.testing.assert_allclose(kernel.mst, twin.mst, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(kernel.pstate, twin.pstate, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(f, f2, rtol=1e-12)
        assert np.array_equal(kernel.rng, twin.rng) and np.array_equal(zs, zs2)
    m = [kernel.motors[n] for n in kernel.numbers]
    assert m[0].mode == CLOSED and m[0].dac != 0 and m[1].mode == OPEN      # held, driven
    assert m[2].mode == KILLED and (m[2].pos_limit or m[2].neg_limit)       # soft limit
    assert m[3].mode == KILLED and m[3].i2t_fault                            # I2T
    assert not np.any(kernel.pstate[L.PS_QD:L.PS_QD + 3])                  # brakes hold


def test_one_batch_of_n_cycles_equals_n_single_cycles(cfg, clock):
    batch, single = _driven_card(cfg, clock), _driven_card(cfg, clock)
    for card in (batch, single):                        # no kill: the plant keeps moving
        run(card, "I111=0 I313=0 I314=0 I458=0")
    zs, f = np.zeros(4), np.zeros(4)
    assert SV.servo_cycles(*_servo_args(batch), 0, 25, batch.ws, zs, f) == 0
    for k in range(25):
        SV.servo_cycles(*_servo_args(single), k, 1, single.ws, np.zeros(4), np.zeros(4))
    assert np.array_equal(batch.mst, single.mst) and np.array_equal(batch.pstate, single.pstate)
    assert batch.motors[1].mode == CLOSED and np.any(batch.pstate[L.PS_QD:L.PS_QD + 3])
    assert batch.pstate[L.PS_T] == pytest.approx(25 * batch.servo_period_s)
    assert SV.servo_cycles(*_servo_args(batch), 25, -1, batch.ws, zs, f) == L.ST_BAD_INPUT


def test_a_killed_card_skips_to_the_last_cycle(cfg, clock):
    """With every slider killed nothing evolves but the encoder noise: a day of servo cycles
    takes one step (the servo counter's wrap test relies on it). One step draws the encoder
    noise once, so the noise generator of a card caught up over 10^4 cycles is that of a card
    that ran one cycle (without the skip it would have drawn 10^4 times)."""
    card, many, one = Card(cfg, clock), Card(cfg, clock), Card(cfg, clock)
    assert np.array_equal(many.rng, one.rng)
    clock.t += int(round(10_000.5 * many.servo_period_s * 1e9))
    many.advance()
    assert many.servo_cycle - one.servo_cycle == 10_000
    one.servo_cycle = many.servo_cycle - 1           # one cycle to go: one step, one draw
    one.advance()
    assert np.array_equal(many.rng, one.rng) and np.array_equal(many.zs, one.zs)
    clock.t += int(86400e9)
    card.advance()
    assert card.servo_cycle == int((clock.t - card.t0) * 1e-9 / card.servo_period_s)
    assert card.pstate[L.PS_T] == pytest.approx(card.servo_cycle * card.servo_period_s)


def test_an_enable_after_a_kill_starts_from_no_torque(cfg, clock):
    """The amplifier's lag state follows the zero command of a killed motor while the brakes
    hold (also over the killed card's skip to the last cycle), so the next enable starts from
    no torque, as a real amplifier does, not from the force it had at the kill."""
    card = Card(cfg, clock)
    run(card, "#1O20 #2O20 #3O20 #4O20")
    tick(card, clock, 20)
    famp = card.pstate[L.PS_FAMP:L.PS_FAMP + 4].copy()
    assert np.all(np.abs(famp) > 1.0)                  # the amplifiers deliver the command
    run(card, "#1K #2K #3K #4K")
    tick(card, clock, 1)                               # one servo cycle of the kill
    bw = card.plant[L.PL_AMP_BW:L.PL_AMP_BW + 4]
    np.testing.assert_allclose(card.pstate[L.PS_FAMP:L.PS_FAMP + 4],
                               famp * np.exp(-2 * np.pi * bw * card.servo_period_s), rtol=1e-9)
    tick(card, clock, 1000)                            # skipped to the last cycle
    assert np.all(np.abs(card.pstate[L.PS_FAMP:L.PS_FAMP + 4]) < 1e-9 * np.abs(famp))


# ----------------------------------------------------------------------------- program cache
_PIECES = ["P100={i}", "#{m}O{x}", "#{m}P", "#{m}?", "M0", "#{m}J/", "#{m}K", "A", "VER", "I10",
           "P{m}..{m2}={x}", "Q{m}=P1+{x}", "P7=-{x}", "P8={x}*2", "P9={x} -1", "M5->X:$0,0,24,U",
           "M5", "M6->Y{i}={x}", "M6->", "&{m}", "#", "&", "O{x}", "#{m}O{x}#{m2}O{x}", "XYZ",
           "I{m}13={big}", "I{m}14=-{big}", "#{m}V", "#{m}F", "??", "\x02", "\x10", "#{m}O",
           "P{i}", "#99P", "O+{x}", "DISABLE PLC 10", "ENABLE PLC 10", "P1=={x}", "#{m}O{x}.5"]


def _random_line(shape, values):
    """Pieces, motor numbers and separators from ``shape``; the other numbers from ``values``."""
    parts = []
    for _ in range(int(shape.integers(1, 6))):
        piece = _PIECES[int(shape.integers(len(_PIECES)))]
        parts.append(piece.format(i=int(values.integers(0, 999)), m=int(shape.integers(1, 5)),
                                  m2=int(shape.integers(5, 9)),
                                  x=f"{values.uniform(-120, 120):.{int(values.integers(0, 5))}f}",
                                  big=int(values.integers(10**6, 10**9))))
    return ("" if shape.random() < 0.5 else " ").join(parts).encode().decode("unicode_escape")


def test_cached_programs_replay_exactly_what_a_fresh_compile_does(cfg, clock):
    """Lines that share a shape replay one compiled program with new values; every reply and
    every bit of card state equals that of compiling each line afresh."""
    cached, fresh = Card(cfg, clock), Card(cfg, clock)
    fresh.interpreter = Commands(fresh, cache=False)
    rng = np.random.default_rng(11)
    lines = [_random_line(np.random.default_rng(int(rng.integers(60))), rng) for _ in range(300)]
    ports = (Port(), Port())
    for line in lines:
        clock.t += int(rng.integers(0, 5) * cached.servo_period_s * 1e9)
        assert cached.execute(line, ports[0]) == fresh.execute(line, ports[1]), line
        assert np.array_equal(cached.mst, fresh.mst) and cached.vars == fresh.vars, line
        assert cached.mdefs == fresh.mdefs and cached.plcs_enabled == fresh.plcs_enabled
        assert (ports[0].motor, ports[0].cs) == (ports[1].motor, ports[1].cs)
    programs = cached.interpreter._programs
    assert 0 < len(programs) < 0.8 * len(set(lines))                # shapes were shared
    shape = "P100=\ue000 #1O\ue000#2O\ue000 M0 #1P#2?"
    for n in range(3):
        cached.execute(f"P100={n} #1O{n}.5#2O-{n} M0 #1P#2?", Port())
    assert shape in programs and cached.motors[2].out_pct == -2.0


def test_timed_plc_scans_not_one_per_request(cfg):
    """The heartbeat PLC scans at tick_hz whatever the request rate: after a reply when due, or
    on the tick thread. On an injected clock that moves 1 ms per request, 200 requests span
    40 ticks at 200 Hz: a scan is due every 5 ms and runs at the first reply or tick after it
    (at most 1 ms of this clock later), so 200 / 6 to 200 / 5 + 1 scans, not 200."""
    clock = FakeClock()
    with Emulator(cfg, port=0, clock=clock) as emu:
        tr = Transport("127.0.0.1", emu.port, sync_command="I3=2 I6=1")
        tr.connect()
        link = (tr, P.ReplyParser())
        try:
            assert tr.reset(link[1], timeout_s=30.0) == 0
            assert emu.tick_ns == 5_000_000

            def scans():
                return float(ask(link, "P102")[0].lines[0])
            first = scans()
            for _ in range(200):
                clock.t += 1_000_000
                ask(link, "M0")
            done = scans() - first
            state = emu.state()
        finally:
            tr.close()
    assert 200 // 6 <= done <= 200 // 5 + 1, done
    assert state["served"] >= 200 and state["service_median_us"] > 0


# ----------------------------------------------------------------------------- PLC
def test_expressions_against_python():
    rng = np.random.default_rng(9)
    fn, end = parse_expression("P1*(P2+3.5)/P3-P4--2 #1P")
    assert end == len("P1*(P2+3.5)/P3-P4--2")

    class Vars(dict):
        def get_var(self, letter, n):
            return self[f"{letter}{n}"]
    for _ in range(50):
        v = Vars({f"P{i}": float(x) for i, x in enumerate(rng.uniform(-9, 9, 5))})
        assert math.isclose(fn(v), v["P1"] * (v["P2"] + 3.5) / v["P3"] - v["P4"] + 2)
        c = parse_condition("(P1>P2 AND P3!=P4) OR (P1<0)")
        assert c(v) == ((v["P1"] > v["P2"] and v["P3"] != v["P4"]) or v["P1"] < 0)


def test_plc_parse_errors_name_the_line():
    with pytest.raises(PlcError, match="line 2"):
        PlcProgram("OPEN PLC 1 CLEAR\nWHILE (P1=0)\nCLOSE")
    with pytest.raises(PlcError, match="not closed"):
        PlcProgram("OPEN PLC 1\nP1=1")


def _enable_all(card):
    """The host's enable: the kill latch re-armed and the amplifiers on, in one line."""
    run(card, f"{card.tripped_var}=0 #1O0#2O0#3O0#4O0")


def test_heartbeat_plc_kills_after_the_timeout_and_rearms(cfg, card, clock):
    hb = cfg.hal.umac.heartbeat
    timeout = hb.timeout_servo_cycles
    run(card, f"{hb.timeout_variable}={timeout}")
    _enable_all(card)
    for k in range(1, 6):
        run(card, f"{hb.variable}={k}")
        tick(card, clock, timeout // 2)
    assert all(card.motors[n].mode == OPEN for n in card.numbers)
    scans = float(run(card, hb.scan_variable)[0][0])
    tick(card, clock, 1)
    assert float(run(card, hb.scan_variable)[0][0]) > scans          # the PLC runs
    run(card, f"{hb.variable}=6")
    last_change = card.heartbeat_cycle
    while all(card.motors[n].mode == OPEN for n in card.numbers):
        tick(card, clock, 1)
    assert card.killed_by_plc and card.plc_kill_cycle - last_change in (timeout + 1, timeout + 2)
    assert run(card, hb.tripped_variable)[0] == ["1"]
    run(card, f"{hb.variable}=99")
    tick(card, clock, 1)
    assert run(card, hb.tripped_variable)[0] == ["1"]                # a heartbeat does not re-arm
    run(card, f"{hb.tripped_variable}=0")
    tick(card, clock, 1)
    assert run(card, hb.tripped_variable)[0] == ["0"]                # only the host's enable does


def test_heartbeat_plc_survives_the_servo_counter_wrap(cfg, card, clock):
    hb = cfg.hal.umac.heartbeat
    period = card.servo_period_s
    card.t0 = clock.t - int(((1 << 24) - 60) * period * 1e9)        # 60 cycles before the wrap
    card.advance()
    run(card, f"{hb.timeout_variable}=200")
    _enable_all(card)
    run(card, f"{hb.variable}=7")
    tick(card, clock, 1)                                             # the PLC sees the change
    tick(card, clock, 150)                                           # across the wrap
    assert float(run(card, "M0")[0][0]) < 200
    assert all(card.motors[n].mode == OPEN for n in card.numbers)
    tick(card, clock, 60)
    assert all(card.motors[n].mode == KILLED for n in card.numbers)


def test_heartbeat_file_defaults_are_in_step_with_the_settings(cfg):
    """The PLC file's start-up timeout and variable roles equal the settings' defaults."""
    program = PlcProgram(DEFAULT_PLC_FILE.read_text())
    hb = cfg.hal.umac.heartbeat
    assert f"{hb.timeout_variable}={hb.timeout_servo_cycles}" in program.online
    used = set(re.findall(r"P\d+", DEFAULT_PLC_FILE.read_text().split("OPEN PLC")[1]))
    assert {hb.variable, hb.tripped_variable, hb.scan_variable, hb.timeout_variable} <= used
    assert any(line.upper().startswith("ENABLE PLC") for line in program.online)


# ----------------------------------------------------------------------------- fault specs
def test_fault_specs():
    assert parse_fault("amp_fault:2@1.5") == parse_fault("amp_fault:2.0@1.5")
    f = parse_fault("encoder_jump:3")
    assert f.kind == "encoder_jump" and f.args == (3.0, 1000.0) and f.at_s is None
    for bad in ("explode", "amp_fault", "stall:x", "amp_fault:40", "drop@-1", "err:1:2"):
        with pytest.raises(ValueError, match="fault"):
            parse_fault(bad)


# ----------------------------------------------------------------------------- TCP
@pytest.fixture(scope="module")
def server(cfg):
    emu = Emulator(cfg, port=0)
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def link(server):
    tr = Transport("127.0.0.1", server.port, sync_command="I3=2 I6=1")
    tr.connect()
    parser = P.ReplyParser()
    assert tr.reset(parser, timeout_s=30.0) == 0
    yield tr, parser
    server.clear_faults()
    tr.close()


def ask(link, text, timeout=30.0):
    tr, parser = link
    return tr.exchange(P.getresponse_request(text) if isinstance(text, str) else text, parser,
                       time.monotonic_ns() + int(timeout * 1e9))


def test_non_loopback_bind_is_refused(cfg):
    with pytest.raises(ValueError, match="loopback"):
        Emulator(cfg, host="0.0.0.0", port=0)


def _link_to(emu):
    tr = Transport("127.0.0.1", emu.port, sync_command="I3=2 I6=1")
    tr.connect()
    link = (tr, P.ReplyParser())
    assert tr.reset(link[1], timeout_s=30.0) == 0
    return link


def test_servo_counter_follows_the_clock(cfg):
    """M0 = floor(time since power-on / servo period) on the card's clock (injected here)."""
    clock = FakeClock()
    with Emulator(cfg, port=0, clock=clock) as emu:
        link = _link_to(emu)
        try:
            period_ns = emu.card.servo_period_s * 1e9
            c0 = float(ask(link, "M0")[0].lines[0])
            for dt_ns in (1, int(period_ns), 10_000_000, 1_000_000_000):
                clock.t += dt_ns
                c1 = float(ask(link, "M0")[0].lines[0])
                assert c1 == math.floor((clock.t - emu.card.t0) / period_ns), dt_ns
            assert c1 - c0 == math.floor((clock.t - emu.card.t0) / period_ns)
        finally:
            link[0].close()


def test_lockstep_clock_moves_only_with_cycle_lines_and_advance(cfg):
    """In lockstep the servo clock advances by exactly one host period per cycle line (a line
    that begins by assigning the heartbeat variable), not with other lines or the wall clock;
    ``EMU ADVANCE n`` moves the counter by n."""
    with Emulator(cfg, port=0, lockstep_s=0.01) as emu:
        link = _link_to(emu)
        try:
            period = emu.card.servo_period_s
            m0 = lambda: int(ask(link, "M0")[0].lines[0])          # noqa: E731
            assert m0() == 0 and emu.state()["lockstep_us"] == 10_000.0
            for _ in range(20):
                ask(link, "ver cid #1P")                          # not cycle lines
            assert m0() == 0
            for k in range(1, 8):
                assert ask(link, f"P100={k} M0")[0].lines == (str(int(k * 0.01 / period)),)
            assert m0() == int(7 * 0.01 / period)
            before = m0()
            assert ask(link, "EMU ADVANCE 1000")[0].kind == P.ReplyKind.OK
            assert m0() == before + 1000
            assert ask(link, "EMU ADVANCE 0")[0].kind == P.ReplyKind.ERROR
            assert ask(link, "EMU RESET LOCKSTEP -5")[0].kind == P.ReplyKind.ERROR
            assert ask(link, "EMU RESET")[0].kind == P.ReplyKind.OK       # back to the wall
            assert emu.state()["lockstep_us"] is None
            assert ask(link, "EMU ADVANCE 10")[0].kind == P.ReplyKind.ERROR
        finally:
            link[0].close()


def test_lockstep_heartbeat_kill_is_exact(cfg):
    """The heartbeat PLC in lockstep: while cycle lines come it never kills; when they stop,
    the kill lands at the first scan (one per tick of card time) after the timeout."""
    with Emulator(cfg, port=0, lockstep_s=0.004) as emu:
        link = _link_to(emu)
        try:
            timeout = 226
            tick_cycles = emu.tick_ns * 1e-9 / emu.card.servo_period_s
            ask(link, f"P103={timeout} #1O0#2O0#3O0#4O0")
            for k in range(1, 200):                                # 0.8 s of card time
                ask(link, f"P100={k} M0")
            state = emu.state()
            assert all(state["amp_enabled"]) and not state["killed_by_heartbeat"]
            ask(link, f"EMU ADVANCE {timeout}")                    # exactly the timeout: alive
            assert all(emu.state()["amp_enabled"])
            ask(link, f"EMU ADVANCE {int(tick_cycles) + 2}")
            state = emu.state()
        finally:
            link[0].close()
    assert state["killed_by_heartbeat"] and not any(state["amp_enabled"])
    silent = state["plc_kill_cycle"] - state["heartbeat_cycle"]
    assert timeout < silent <= timeout + tick_cycles + 1, (silent, tick_cycles)


def test_reset_returns_the_card_to_its_power_on_state(cfg):
    """``EMU RESET``: plant pose, motors, variables, servo clock, PLC and faults as at power-on,
    on the open connection; ``EMU CLEAR`` alone leaves the pose where the run put it."""
    clock = FakeClock()
    with Emulator(cfg, port=0, clock=clock) as emu:
        link = _link_to(emu)
        try:
            power_on = emu.state()
            ask(link, "P100=1 P7=3 #1O40#2O40#3O-40#4O-40")
            for _ in range(50):
                clock.t += 2_000_000
                ask(link, "M0")
            emu.apply_fault(parse_fault("err:5"))
            emu.apply_fault(parse_fault("amp_fault:2"))
            emu.apply_fault(parse_fault("encoder_jump:1:500"))
            emu.apply_fault(parse_fault("drop@100"))
            moved = emu.state()
            assert moved["pose"] != pytest.approx(power_on["pose"], abs=1e-4)
            emu.clear_faults()
            assert emu.state()["pose"] == moved["pose"]                 # CLEAR keeps the pose
            emu.apply_fault(parse_fault("err:5"))
            assert ask(link, "EMU RESET")[0].kind == P.ReplyKind.OK
            after = emu.state()
            assert link[0].reset(link[1], timeout_s=30.0) == 0          # power-on I3 / I6: set them again
            assert ask(link, "P7 P100")[0].lines == ("0", "0")     # no err:5 pending
            assert emu._timed == [] and not any(emu._next.values())
        finally:
            link[0].close()
    for key in ("servo_cycle", "pose", "counts", "zs_m", "outputs_pct", "dac", "amp_enabled",
                "amp_fault", "heartbeat", "heartbeat_cycle", "killed_by_heartbeat",
                "plant_fault", "plcs_enabled"):
        assert after[key] == power_on[key], key


def test_long_reply_readready_and_getbuffer(server):
    sock = socket.create_connection(("127.0.0.1", server.port))
    try:
        parser = P.ReplyParser()

        def send(req):
            parser.expect(req[1])
            sock.sendall(req)
            out = []
            while not out:
                out = parser.feed(sock.recv(65536))
            return out[0]
        send(P.getresponse_request("I3=2 I6=1 P1000..1254=123456789"))
        first = send(P.getresponse_request("P1000..1254"))
        assert first.kind == P.ReplyKind.MORE
        ready = send(P.readready_request())
        assert ready.kind == P.ReplyKind.BYTES and ready.data[0] != 0
        rest = send(P.getbuffer_request())
        while rest.kind == P.ReplyKind.MORE:
            rest = send(P.getbuffer_request())
        assert rest.kind == P.ReplyKind.OK and rest.lines == ("123456789",) * 255
        assert send(P.readready_request()).data[0] == 0
        assert send(P.flush_request()).data == b"@"
    finally:
        sock.close()


def test_coalesced_and_split_requests(server):
    sock = socket.create_connection(("127.0.0.1", server.port))
    try:
        parser = P.ReplyParser()
        data = P.getresponse_request("I3=2 I6=1 ver") + P.flush_request() + \
            P.getresponse_request("cid") + P.ctrl_response_request(0x02)
        for r in (P.VR_PMAC_GETRESPONSE, P.VR_PMAC_FLUSH, P.VR_PMAC_GETRESPONSE,
                  P.VR_CTRL_RESPONSE):
            parser.expect(r)
        sock.sendall(data[:3])
        for i in range(3, len(data), 5):
            sock.sendall(data[i:i + 5])
        out = []
        while len(out) < 4:
            out += parser.feed(sock.recv(65536))
        assert out[0].lines == ("1.947",) and out[1].data == b"@" and out[2].lines == ("602413",)
        assert len(out[3].lines[0].split()) == 8
    finally:
        sock.close()


def test_ctrl_response_byte_order_matters(link):
    assert ask(link, P.ctrl_response_request(0x02, byteorder="big"))[0].kind == P.ReplyKind.OK
    reply = ask(link, P.ctrl_response_request(0x02, byteorder="little"))[0]
    assert reply.kind == P.ReplyKind.ERROR and reply.error_code == 3


def test_runtime_faults(server, link):
    assert ask(link, "EMU INJECT err:12")[0].kind == P.ReplyKind.OK
    assert ask(link, "")[0].kind == P.ReplyKind.OK                  # sync probes are spared
    reply = ask(link, "P1=5 P1")[0]
    assert reply.kind == P.ReplyKind.ERROR and reply.error_code == 12
    assert ask(link, "P1")[0].lines != ("5",)                        # it was not executed
    server.apply_fault(parse_fault("count_mismatch"))
    assert ask(link, "ver cid")[0].lines == ("1.947",)
    server.apply_fault(parse_fault("garbage:2"))
    assert ask(link, "ver") == 8                                      # HAL_PROTOCOL
    tr, parser = link
    assert tr.reset(parser, timeout_s=30.0) == 0
    assert ask(link, "EMU INJECT nonsense")[0].kind == P.ReplyKind.ERROR


def test_stall_and_drop(server, link):
    server.apply_fault(parse_fault("stall"))                          # until EMU CLEAR
    assert ask(link, "ver", timeout=0.1) == 4                        # HAL_TIMEOUT
    server.clear_faults()
    tr, parser = link
    assert tr.reset(parser, timeout_s=10.0) == 0
    server.apply_fault(parse_fault("stall:0.3"))                      # a timed stall ends
    t0 = time.monotonic()
    assert tr.reset(parser, timeout_s=30.0) == 0 and time.monotonic() - t0 >= 0.3
    server.apply_fault(parse_fault("drop"))
    assert ask(link, "ver") == 2                                     # HAL_IO_ERROR
    assert tr.reset(parser, timeout_s=30.0) == 0 and ask(link, "ver")[0].lines == ("1.947",)


def test_timed_faults_land_at_their_time(cfg, monkeypatch):
    """Each timed fault lands, and not before its time (the landing times are recorded by the
    emulator's own apply; waiting longer on a loaded machine changes nothing)."""
    landed = {}
    orig = Emulator.apply_fault

    def apply(self, fault, keep=None):
        t = time.monotonic()
        orig(self, fault, keep)
        if fault.at_s is None:
            # Recorded after the fault is applied (the timer thread calls this): the wait below
            # ends on this record, so recording it first let the state be read before the
            # second fault was set.
            landed[fault.args[0]] = t
    monkeypatch.setattr(Emulator, "apply_fault", apply)
    with Emulator(cfg, port=0, inject=["amp_fault:2@0.3"]) as emu:
        t_apply = time.monotonic()
        emu.apply_fault(parse_fault("amp_fault:3@0.1"))
        deadline = time.monotonic() + 60
        while len(landed) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        state = emu.state()
    assert state["amp_fault"] == [False, True, True, False]
    assert landed[2.0] - emu.t_start >= 0.3 and landed[3.0] - t_apply >= 0.1


def test_state_command(link):
    state = json.loads(ask(link, "EMU STATE")[0].lines[0])
    for key in ("servo_cycle", "outputs_pct", "amp_enabled", "killed_by_heartbeat", "zs_m"):
        assert key in state
    assert len(state["amp_enabled"]) == 4


# ----------------------------------------------------------------------------- process, CLI
def test_emulator_process_lifecycle(cfg):
    with start_emulator_process(cfg, port=0, inject=["amp_fault:4@0.0"]) as emu:
        s1 = emu.state()
        assert emu.alive and s1["pid"] == emu.pid != 0
        deadline = time.monotonic() + 60
        while not emu.state()["amp_fault"][3] and time.monotonic() < deadline:
            time.sleep(0.01)
        s2 = emu.state()
        assert s2["amp_fault"] == [False, False, False, True]
        assert s2["servo_cycle"] > s1["servo_cycle"]
        assert emu.stop() == 0 and not emu.alive
    emu2 = start_emulator_process(cfg, port=0)
    emu2.kill()
    assert not emu2.alive and emu2.process.exitcode == -signal.SIGKILL


def test_cli_emulate_serves_until_sigterm():
    proc = subprocess.Popen([sys.executable, "-m", "rtctl.cli.main", "emulate", "--port", "0",
                             "--set", "plant.gravity=0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        port = None
        for line in proc.stdout:
            m = re.search(r"emulator_listening.*port=(\d+)", line)
            if m:
                port = int(m.group(1))
                break
        assert port
        tr = Transport("127.0.0.1", port, sync_command="I3=2 I6=1")
        tr.connect()
        assert tr.reset(P.ReplyParser(), timeout_s=30.0) == 0
        tr.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
