"""The UMAC backend against the card emulator in its own process: scaling, settings, the whole
lifecycle, refusals, provoked faults, the heartbeat kill when the host dies, and the round trip.

The emulated plant has no gravity and no disturbance; the test forces lie in the null space of
J^T (an internal preload the redundant actuation allows), so the platform stays where it is.

Nothing here depends on the machine's load: each test starts on a card reset to its power-on
state with its servo clock in lockstep (one period of ``PERIOD_S`` per cycle line, see
``sim_hal.emulator``), the reply deadline is 200 ms (4 periods) and the heartbeat timeout 1000
servo cycles of card time (which passes only with cycle lines or ``EMU ADVANCE``). A stall is
injected until cleared, far beyond the deadline. The round trip's timing budget is in
``benchmarks/`` (``emulator_round_trip``).
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from hal.interface import (HAL_AMP_FAULT, HAL_BAD_VALUE, HAL_DEVICE_ERROR, HAL_FAULT_MASK, HAL_IO_ERROR,
                           HAL_NOT_ACTIVE, HAL_PROTOCOL, HAL_STALE, HAL_TIMEOUT, HalError,
                           HalState)
from hal.umac import scaling as S
from hal.umac.backend import UmacHardware
from hal.umac.settings import UMAC_SECTION
from rtctl.config.build import build_core_arrays
from rtctl.config.loader import config_from_dict, load_config
from rtctl.config.spec import iter_keys
from rtctl.model.kinematics import jacobian_checked
from rtctl.model.layout import ST_FORCE_SATURATED, ST_NONFINITE
from sim_hal.emulator_process import start_emulator_process

ROOT = Path(__file__).resolve().parents[1]
QUIET_PLANT = {"gravity": 0.0, "disturbance": {"amplitude": [0.0, 0.0, 0.0]}}
PERIOD_S = 0.05
DEADLINE_FRACTION = 4.0     # 200 ms: far beyond what a loaded machine delays a reply
HEARTBEAT_CYCLES = 1000     # 0.44 s at 2.2588 kHz: longer than 3 loop periods and 2 deadlines


def _cfg(umac=None):
    umac = dict(umac or {})
    umac.setdefault("heartbeat", {"timeout_servo_cycles": HEARTBEAT_CYCLES})
    umac.setdefault("exchange_timeout_fraction", DEADLINE_FRACTION)
    return config_from_dict({"plant": QUIET_PLANT, "hal": {"umac": umac}})


# ----------------------------------------------------------------------------- scaling
def test_percent_from_force_follows_the_documented_chain():
    u = _cfg().hal.umac
    scale = S.build_scale(u)
    d = u.drive
    rng = np.random.default_rng(1)
    forces = rng.uniform(-3000.0, 3000.0, size=(50, 4))
    for f in forces:
        pct = np.zeros(4)
        st = S.percent_from_force(scale, f, pct)
        torque = f * np.array(d.screw_lead_m) / (2 * math.pi * np.array(d.screw_efficiency))
        volts = torque / (np.array(d.motor_max_torque_nm)
                          * d.amplifier_torque_percent_at_max_volts / 100) \
            * d.amplifier_max_torque_at_volts
        want = volts / (np.array(d.ixx69) / 32767 * 10.0) * 100.0 * np.array(u.motors.sign)
        lim = min(100.0, 100.0 * 8.0 / (26214 / 32767 * 10))
        np.testing.assert_allclose(pct, np.clip(want, -lim, lim), rtol=1e-12)
        assert bool(st & ST_FORCE_SATURATED) == bool(np.any(np.abs(want) > lim))
        back = np.zeros(4)
        S.force_from_percent(scale, pct, back)
        inside = np.abs(want) <= lim
        np.testing.assert_allclose(back[inside], f[inside], rtol=1e-12)
    assert np.allclose(S.volts_from_percent(100.0, 26214), 8.0, atol=1e-3)


def test_sign_and_nan_and_counts():
    u = _cfg({"motors": {"sign": [1, -1, 1, -1], "offset_m": [0.1, 0.2, 0.0, -0.3],
                         "counts_per_metre": [1e6, 2e6, 4e6, 8e6]}}).hal.umac
    scale = S.build_scale(u)
    pct = np.zeros(4)
    assert S.percent_from_force(scale, np.array([10.0, 10.0, np.nan, -10.0]), pct) & ST_NONFINITE
    assert pct[0] > 0 > pct[1] and pct[2] == 0.0 and pct[3] > 0
    counts = np.array([1000.0, -2000.0, 3e5, 0.0])
    zs = S.metres_from_counts_checked(scale, counts)
    np.testing.assert_allclose(zs, [0.101, 0.201, 0.075, -0.3])
    back = np.zeros(4)
    S.counts_from_metres(scale, zs, back)
    np.testing.assert_allclose(back, counts, atol=1e-6)
    with pytest.raises(ValueError, match="ixx69"):
        S.build_scale(u, ixx69=[0, 1, 2, 3])
    with pytest.raises(ValueError, match="forces"):
        S.percent_from_force_checked(scale, [1.0, 2.0, 3.0])


# ----------------------------------------------------------------------------- settings
UNCONFIRMED = {"wvalue_byteorder", "error_reply_ends_with_ack", "max_line_chars",
               "card.kill_command", "card.i4", "card.allowed_cids", "drive.motor_max_torque_nm",
               "drive.amplifier_max_torque_at_volts", "drive.amplifier_torque_percent_at_max_volts",
               "drive.ixx69", "drive.screw_lead_m", "motors.counts_per_metre", "motors.offset_m"}


def test_unconfirmed_items_are_assumption_keys_and_marked_in_umac_yaml():
    keys = dict(iter_keys(UMAC_SECTION))
    assert UNCONFIRMED <= {k for k, key in keys.items() if key.assumption}
    text = (ROOT / "config" / "umac.yaml").read_text()
    raw = yaml.safe_load(text)["hal"]["umac"]
    for path, key in keys.items():
        node = raw
        for part in path.split("."):
            assert part in node, f"config/umac.yaml lacks hal.umac.{path}"
            node = node[part]
    lines = text.splitlines()
    for path, key in keys.items():
        if key.assumption and not path.startswith("emulator"):
            name = path.split(".")[-1]
            i = next(i for i, ln in enumerate(lines) if re.match(rf"\s*{name}:", ln))
            assert "VERIFY" in lines[i] or "VERIFY" in lines[i - 1], f"{path} not marked VERIFY"
    assert load_config(ROOT / "config" / "umac.yaml").hal.umac.drive.ixx69 == (26214,) * 4


def test_from_config_rejects_inconsistent_sections():
    model = build_core_arrays(_cfg()).model
    with pytest.raises(ValueError, match="max_line_chars"):
        UmacHardware.from_config(_cfg({"max_line_chars": 40}), model, PERIOD_S)
    with pytest.raises(ValueError, match="heartbeat.variable"):
        UmacHardware.from_config(_cfg({"heartbeat": {"variable": "X1"}}), model, PERIOD_S)
    with pytest.raises(ValueError, match="period_s"):
        UmacHardware.from_config(_cfg(), model, 0.0)
    hw = UmacHardware.from_config(_cfg(), model, PERIOD_S)
    assert hw.state == HalState.UNCONFIGURED and hw.measurement_delay_cycles == 1
    assert hw.read(0, np.zeros(4)) == HAL_NOT_ACTIVE and hw.write(0, np.zeros(4)) == HAL_NOT_ACTIVE
    hw.close()
    assert hw.state == HalState.FINALIZED


# ----------------------------------------------------------------------------- lifecycle
@pytest.fixture(scope="module")
def emu():
    handle = start_emulator_process(_cfg(), port=0)
    yield handle
    handle.stop()


def _umac(emu, **extra):
    base = {"port": emu.port}
    for k, v in extra.items():
        base[k] = v
    return base


@pytest.fixture
def make_hw(emu):
    emu.reset(lockstep_s=PERIOD_S)          # power-on state: no test depends on the one before
    made = []

    def make(**extra):
        cfg = _cfg(_umac(emu, **extra))
        hw = UmacHardware.from_config(cfg, build_core_arrays(cfg).model, PERIOD_S)
        made.append(hw)
        return hw
    yield make
    for hw in made:
        hw.close()
    emu.clear()
    state = emu.state()
    assert not any(state["amp_enabled"]), "a test left the amplifiers on"


def _null_force(emu, newtons=300.0):
    model = build_core_arrays(_cfg()).model
    J = jacobian_checked(model, emu.state()["pose"])
    n = np.linalg.svd(J.T)[2][-1]
    return newtons * n / np.max(np.abs(n))


def _cycle(hw, forces, zs):
    return hw.read(0, zs), hw.write(0, forces)


def test_whole_lifecycle(emu, make_hw):
    hw = make_hw()
    hw.configure()
    assert hw.state == HalState.INACTIVE and hw.card["firmware"] == "1.947"
    assert hw.card["fk_residual_m"] < 1e-6 and hw.problems == []
    zs = np.zeros(4)
    assert hw.read(0, zs) & HAL_FAULT_MASK == 0
    state = emu.state()
    np.testing.assert_allclose(zs, state["zs_m"], atol=2e-7)
    assert hw.write(0, np.full(4, 50.0)) == HAL_NOT_ACTIVE
    assert not any(emu.state()["amp_enabled"])
    forces = _null_force(emu)           # before the enable: a slow host trips the stall check
    hw.activate()
    state = emu.state()
    assert hw.state == HalState.ACTIVE and all(state["amp_enabled"]) and all(state["open_loop"])
    assert state["outputs_pct"] == [0.0] * 4
    beats = set()
    for _ in range(20):
        r, w = _cycle(hw, forces, zs)
        assert r & HAL_FAULT_MASK == 0 and w == 0
        beats.add(emu.state()["heartbeat"])
    assert len(beats) > 15                                    # a new heartbeat every exchange
    state = emu.state()
    one_dac = 10 / 32767 / 8.0 * 7.2 * 2 * math.pi * 0.9 / 0.01     # N per DAC unit
    np.testing.assert_allclose(state["forces_n"], forces, atol=0.51 * one_dac)
    assert np.max(np.abs(np.array(state["zs_m"]) - zs)) < 1e-5  # the platform held still
    hw.deactivate()
    state = emu.state()
    assert hw.state == HalState.INACTIVE and not any(state["amp_enabled"])
    assert state["outputs_pct"] == [0.0] * 4
    n = emu.state()["commands"]
    hw.deactivate()                                           # idempotent: no traffic
    assert emu.state()["commands"] == n
    assert hw.read(0, zs) & HAL_FAULT_MASK == 0               # still readable
    hw.close()
    assert hw.state == HalState.FINALIZED and not hw.transport.connected
    hw.close()


def test_write_holds_and_the_next_read_sends(emu, make_hw):
    hw = make_hw()
    hw.configure()
    zs = np.zeros(4)
    forces = _null_force(emu, 200.0)    # before the enable: a slow host trips the stall check
    hw.activate()
    assert hw.read(0, zs) & HAL_FAULT_MASK == 0
    assert hw.write(0, forces) == 0
    assert emu.state()["outputs_pct"] == [0.0] * 4           # nothing sent by write
    assert hw.read(0, zs) & HAL_FAULT_MASK == 0
    emu.advance(1)                               # lockstep: a servo cycle applies the output
    assert abs(emu.state()["forces_n"][0] - forces[0]) <= 1.0
    forces *= 0.5                       # the same array, new values: as the loop writes
    assert hw.write(0, forces) == 0
    assert hw.read(0, zs) & HAL_FAULT_MASK == 0
    emu.advance(1)
    assert abs(emu.state()["forces_n"][0] - forces[0]) <= 1.0
    assert hw.write(0, np.array([np.nan, 0.0, 0.0, 0.0])) & HAL_BAD_VALUE
    assert hw.state == HalState.ERROR
    with hw:
        pass
    assert hw.state == HalState.FINALIZED and not any(emu.state()["amp_enabled"])


@pytest.mark.parametrize("kill", ["motor_k", "ctrl_k", "ctrl_response"])
def test_every_kill_form_stops_the_card(emu, make_hw, kill):
    hw = make_hw(card={"kill_command": kill})
    hw.configure()
    hw.activate()
    assert all(emu.state()["amp_enabled"])
    hw.deactivate()
    assert hw._stopped and not any(emu.state()["amp_enabled"])


# ----------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("setup, undo, where, match", [
    ("I111=0", "I111=32000", "activate", "I111"),
    ("I213=0", "I213=100000000", "activate", "soft limit"),
    ("I358=0", "I358=4000", "activate", "I2T"),
    ("DISABLE PLC 10", "ENABLE PLC 10", "activate", "heartbeat PLC"),
    ("EMU INJECT amp_fault:3", "EMU CLEAR", "activate", "amplifier fault"),
    ("EMU INJECT encoder_jump:1:20000", "EMU INJECT encoder_jump:1:-20000", "activate",
     "encoder consistency"),
    ("I269=20480", "I269=26214", "configure", "I269"),
    ("I100=0", "I100=1", "configure", "not activated"),
])
def test_refusals(emu, make_hw, setup, undo, where, match):
    emu.command(setup)
    try:
        hw = make_hw()
        if where == "configure":
            with pytest.raises(HalError, match=match):
                hw.configure()
        else:
            hw.configure()
            with pytest.raises(HalError, match=match):
                hw.activate()
            assert hw.state == HalState.INACTIVE and not any(emu.state()["amp_enabled"])
    finally:
        emu.command(undo)


def test_unprotected_activation_only_when_allowed(emu, make_hw):
    emu.command("I411=0")
    try:
        hw = make_hw(card={"allow_unprotected": True})
        hw.configure()
        assert any("I411" in p for p in hw.problems)
        hw.activate()
        assert hw.state == HalState.ACTIVE
    finally:
        emu.command("I411=32000")


@pytest.mark.parametrize("umac, match", [
    ({"card": {"allowed_cids": [1, 2]}}, "cid"), ({"card": {"firmware_regex": "^9\\."}}, "firmware"),
    ({"card": {"expected_i10": 1234}}, "I10"),
    ({"heartbeat": {"timeout_servo_cycles": 100}}, "timeout_servo_cycles"),
])
def test_identity_refusals(make_hw, umac, match):
    with pytest.raises(HalError, match=match):
        make_hw(**umac).configure()


# ----------------------------------------------------------------------------- faults
@pytest.mark.parametrize("spec, bit", [
    ("amp_fault:2", HAL_AMP_FAULT), ("err:3", HAL_DEVICE_ERROR),
    ("count_mismatch", HAL_PROTOCOL), ("count_mismatch:1", HAL_PROTOCOL),
    ("garbage:4", HAL_PROTOCOL), ("stall", HAL_TIMEOUT), ("drop", HAL_IO_ERROR),
])
def test_fault_latches_stops_and_recovers(emu, make_hw, spec, bit):
    hw = make_hw()
    hw.configure()
    hw.activate()
    zs, forces = np.zeros(4), _null_force(emu, 200.0)
    for _ in range(3):
        assert max(_cycle(hw, forces, zs)) & HAL_FAULT_MASK == 0
    emu.inject(spec)
    status = 0
    for _ in range(5):
        r, w = _cycle(hw, forces, zs)
        status = r | w
        if status & HAL_FAULT_MASK:
            break
    assert status & bit, f"{spec}: status {status:#x}, error {hw.error}"
    assert hw.state == HalState.ERROR and hw.error
    deadline = time.monotonic() + 60
    while (bit not in (HAL_TIMEOUT, HAL_IO_ERROR) and any(emu.state()["amp_enabled"])
           and time.monotonic() < deadline):
        time.sleep(0.005)                                     # the emergency stop lands
    sent = emu.state()["requests"]
    assert hw.write(0, forces) & HAL_NOT_ACTIVE and hw.read(0, zs) == hw.error_status
    assert emu.state()["requests"] == sent + 1                 # nothing sent while latched
    if bit == HAL_TIMEOUT:
        emu.clear()                                           # the stall ends
    hw.deactivate()                                           # resync, zero, kill
    state = emu.state()
    assert hw.state == HalState.INACTIVE and not any(state["amp_enabled"])
    assert state["outputs_pct"] == [0.0] * 4
    emu.clear()
    hw.activate()                                             # recovery
    assert max(_cycle(hw, forces, zs)) & HAL_FAULT_MASK == 0


def test_emergency_stop_is_immediate(emu, make_hw):
    """A latched protocol fault zeroes the card's outputs at once, before any deactivate."""
    hw = make_hw()
    hw.configure()
    hw.activate()
    zs, forces = np.zeros(4), _null_force(emu, 200.0)
    _cycle(hw, forces, zs)
    first = emu.state()
    assert all(first["amp_enabled"]) and not first["killed_by_heartbeat"]
    emu.inject("count_mismatch")
    for _ in range(3):
        if max(_cycle(hw, forces, zs)) & HAL_PROTOCOL:
            break
    deadline = time.monotonic() + 60
    while any(emu.state()["amp_enabled"]) and time.monotonic() < deadline:
        time.sleep(0.005)
    state = emu.state()
    assert hw.state == HalState.ERROR and not any(state["amp_enabled"])
    assert not state["killed_by_heartbeat"]                   # the host's kill, not the PLC's


# ----------------------------------------------------------------------------- host death
HOST = textwrap.dedent("""
    import sys, time, numpy as np
    from rtctl.config.loader import config_from_dict
    from rtctl.config.build import build_core_arrays
    from hal.umac.backend import UmacHardware
    cfg = config_from_dict({"plant": {"gravity": 0.0}, "hal": {"umac": {
        "port": int(sys.argv[1]), "heartbeat": {"timeout_servo_cycles": int(sys.argv[2])},
        "exchange_timeout_fraction": float(sys.argv[3])}}})
    hw = UmacHardware.from_config(cfg, build_core_arrays(cfg).model, 0.05)
    hw.configure(); hw.activate()
    forces, zs = np.array([float(x) for x in sys.argv[4:8]]), np.zeros(4)
    print("ACTIVE", flush=True)
    while True:
        hw.read(0, zs); hw.write(0, forces); time.sleep(0.005)
""")


def test_killing_the_host_lets_the_heartbeat_plc_kill_the_motors(emu):
    """In lockstep the card's time stands still once the host is gone; ``EMU ADVANCE`` lets it
    pass: the PLC kills after exactly its timeout, at its next scan (one per tick)."""
    emu.reset(lockstep_s=PERIOD_S)
    forces = _null_force(emu, 200.0)
    host = subprocess.Popen([sys.executable, "-c", HOST, str(emu.port), str(HEARTBEAT_CYCLES),
                             str(DEADLINE_FRACTION)] + [repr(float(f)) for f in forces],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert any(line.strip() == "ACTIVE" for line in host.stdout)   # (logs come first)
        deadline = time.monotonic() + 60
        while not any(emu.state()["outputs_pct"]) and time.monotonic() < deadline:
            time.sleep(0.005)
        before = emu.state()
        assert all(before["amp_enabled"]) and any(before["outputs_pct"])
        host.kill()
        host.wait(60)
    finally:
        if host.poll() is None:
            host.kill()
        host.stdout.close()
    silent_state = emu.state()
    assert all(silent_state["amp_enabled"]) and not silent_state["killed_by_heartbeat"]
    cfg = _cfg()
    timeout = cfg.hal.umac.heartbeat.timeout_servo_cycles
    tick_cycles = 1.0 / cfg.hal.umac.emulator.tick_hz / (cfg.hal.umac.emulator.i10 / 8388608e3)
    emu.advance(timeout)                                      # exactly the timeout: alive
    assert all(emu.state()["amp_enabled"])
    emu.advance(int(tick_cycles) + 2)
    after = emu.state()
    assert after["killed_by_heartbeat"] and not any(after["amp_enabled"])
    assert after["outputs_pct"] == [0.0] * 4 and not after["plant_fault"]
    silent = after["plc_kill_cycle"] - after["heartbeat_cycle"]
    assert timeout < silent <= timeout + tick_cycles + 1, silent   # the PLC's timeout


# ----------------------------------------------------------------------------- reply parser
def _plain_reply(rng) -> bytes:
    lines = [bytes(rng.integers(0x20, 0x7f, size=int(rng.integers(0, 30))).astype(np.uint8))
             for _ in range(int(rng.integers(0, 12)))]
    return b"".join(line + b"\r" for line in lines) + b"\x06"


def test_one_step_reply_parsing_equals_the_bytewise_parser():
    """A whole plain reply in one chunk is parsed in one step. Its result is what the byte-wise
    path gives for the same chunk and for the bytes one at a time; anything but a plain reply
    within the bounds gives what the byte-wise path alone gives."""
    from hal.umac import protocol as proto
    rng = np.random.default_rng(4)
    near_misses = [b"1\r2\r", b"\x07ERR003\r", b"1\r\x07ERR012\r", b"\n1\r\x06", b"1\r\x06\x06",
                   b"x" * 1401 + b"\r\x06", b"\x021\r\x06", b"\xff\r\x06", b"\x00",
                   b"\r" * (proto.MAX_LINES + 1) + b"\x06", b"a" * 50 + b"\r\x06"]
    plain = [_plain_reply(rng) for _ in range(200)]

    def parsers():
        out = [proto.ReplyParser(max_line=40) for _ in range(3)]
        out[1]._plain = out[2]._plain = lambda data: None          # byte-wise path only
        for p in out:
            p.expect(proto.VR_PMAC_GETRESPONSE)
            p.expect(proto.VR_PMAC_GETRESPONSE)
        return out
    for data in plain + near_misses:
        one_step, whole, single = parsers()
        got = one_step.feed(memoryview(data))
        assert got == whole.feed(memoryview(data)), data
        if data in plain:
            assert got == [r for i in range(len(data)) for r in single.feed(data[i:i + 1])]
            assert got[0].kind == proto.ReplyKind.OK and one_step.pending == 1
        assert (one_step.pending, one_step.busy) == (whole.pending, whole.busy), data


# ----------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("pace_s", [0.0, pytest.param(0.002, marks=[pytest.mark.realtime,
                                                                      pytest.mark.slow])],
                         ids=["back_to_back", "paced_500hz"])
def test_round_trip_per_cycle(emu, make_hw, record_property, pace_s):
    """One cycle's exchange, 1000 times: back to back, and (``-m slow``) paced at 500 Hz as the
    loop paces it (sleep, then spin the last 0.3 ms, as ``loop.spin_window_us``). Every
    exchange is answered in full and fresh (lockstep: the servo counter moves every line).
    The figures are printed with ``-s``; their budget is the benchmark's."""
    hw = make_hw()
    hw.configure()
    hw.activate()
    zs, forces = np.zeros(4), _null_force(emu, 100.0)
    samples = np.zeros(1000, dtype=np.int64)
    emu.clear()                                   # restarts the emulator's service statistics
    next_s = time.perf_counter()
    for k in range(-20, len(samples)):
        if pace_s:
            next_s += pace_s
            if next_s - time.perf_counter() > 3e-4:
                time.sleep(next_s - time.perf_counter() - 3e-4)
            while time.perf_counter() < next_s:
                pass
        w = hw.write(0, forces)
        t0 = time.perf_counter_ns()
        r = hw.read(0, zs)                        # one exchange: outputs, heartbeat, reads
        if k >= 0:
            samples[k] = time.perf_counter_ns() - t0
        assert (r | w) == 0
    served = emu.state()
    assert served["served"] >= len(samples)
    us = samples / 1e3
    median, p90, p99 = (float(np.percentile(us, q)) for q in (50, 90, 99))
    name = "umac_rtt" + ("_paced" if pace_s else "")
    for key, value in (("median", median), ("p90", p90), ("p99", p99), ("max", us.max())):
        record_property(f"{name}_{key}_us", float(value))
    sys.stderr.write(f"\nUMAC cycle round trip on loopback, "
                     f"{'paced at %.0f Hz' % (1 / pace_s) if pace_s else 'back to back'}: "
                     f"median {median:.0f} us, p90 {p90:.0f} us, p99 {p99:.0f} us, "
                     f"max {us.max():.0f} us ({len(us)} cycles); the emulator's service time "
                     f"(receive to reply ready): median {served['service_median_us']:.0f} us, "
                     f"p99 {served['service_p99_us']:.0f} us\n")
