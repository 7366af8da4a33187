"""The UMAC backend says how its stop went, reports clipped forces, checks its force range
against the card's output clip, and declares every delay its reply deadline accepts.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hal.interface import HAL_CLIPPED, HAL_OK, HalState
from hal.umac import protocol as proto
from hal.umac.backend import UmacHardware, force_clip_newtons
from rtctl.config.build import build_core_arrays
from rtctl.config.loader import load_config, load_default
from rtctl.analysis.gaincheck import enforce_gain_check
from sim_hal.emulator import Emulator
from sim_hal.emulator_process import start_emulator_process

UMAC_YAML = Path(__file__).resolve().parents[1] / "config" / "umac.yaml"
SLOW_OK = "hal.umac.exchange_timeout_fraction=5.0"     # the emulator shares this process


def _hw(cfg, period_s=0.004):
    return UmacHardware.from_config(cfg, build_core_arrays(cfg).model, period_s)


# ----------------------------------------------------------------------------- item: delays
@pytest.mark.parametrize("fraction, delays", [(0.5, 1), (0.9, 1), (1.0, 1), (1.2, 2), (2.0, 2),
                                              (2.5, 3)])
def test_max_delay_cycles_is_the_ceiling_of_the_reply_deadline(fraction, delays):
    hw = _hw(load_default([f"hal.umac.exchange_timeout_fraction={fraction}"]))
    assert hw.max_delay_cycles == delays


def test_the_shipped_umac_config_passes_the_gain_check_at_every_accepted_delay():
    cfg = load_config(UMAC_YAML)
    f = cfg.hal.umac.exchange_timeout_fraction
    hw = _hw(cfg, 1.0 / cfg.loop.rate_hz)
    assert hw.max_delay_cycles == math.ceil(f) >= 1
    for delay in range(1, hw.max_delay_cycles + 1):
        enforce_gain_check(cfg, delay)            # raises GainCheckError when unstable


# ----------------------------------------------------------------------------- item: limits
def test_force_max_above_the_card_clip_is_a_config_error_naming_both():
    cfg = load_default()
    from hal.umac.scaling import build_scale
    clip = force_clip_newtons(build_scale(cfg.hal.umac))
    # the force trip sits above both, so that only the card's clip decides (force_max above
    # supervisor.force_trip is a config error of its own)
    trip = "supervisor.force_trip=[" + ", ".join([f"{max(clip) + 100:.0f}"] * 4) + "]"
    _hw(load_default([trip, f"allocation.force_max=[{clip[0] - 1:.1f}, 3000, 3000, 3000]"]))
    bad = load_default([trip, f"allocation.force_max=[3000, 3000, {clip[2] + 1:.1f}, 3000]"])
    with pytest.raises(ValueError) as err:
        _hw(bad)
    text = str(err.value)
    assert f"allocation.force_max[2] = {clip[2] + 1:.1f}".rstrip("0") in text
    assert f"{clip[2]:.1f} N" in text and "motor_max_torque_nm[2] = 7.2" in text
    assert "ixx69[2] = 26214" in text


def test_a_clipped_force_is_reported_not_ok():
    hw = _hw(load_default())
    hw.state = HalState.ACTIVE                       # write only converts and holds
    clip = force_clip_newtons(hw.scale)
    assert hw.write(0, np.array([100.0, -200.0, 0.0, 50.0])) == HAL_OK
    assert hw.write(0, np.array([clip[0] * 1.01, 0.0, 0.0, 0.0])) == HAL_CLIPPED
    assert hw._pct[0] == hw.scale[4]                 # held at the clip (SC_PCT_LIMIT)
    assert hw.write(0, np.array([0.0, 0.0, -clip[2] * 2, 0.0])) == HAL_CLIPPED
    assert hw.state == HalState.ACTIVE and hw.n_saturated == 2   # reported, not a trip


# ----------------------------------------------------------------------------- item: the stop
@pytest.fixture
def emu():
    cfg = load_default()
    with Emulator(cfg, port=0) as e:
        yield e


def _active(emu, **over):
    cfg = load_default([f"hal.umac.port={emu.port}", SLOW_OK,
                        *(f"hal.umac.card.{k}={v}" for k, v in over.items())])
    hw = _hw(cfg)
    hw.configure()
    hw.activate()
    assert all(emu.state()["amp_enabled"])
    return hw


def test_a_clean_stop_is_confirmed(emu):
    hw = _active(emu)
    assert hw.stop_confirmed is None
    hw.deactivate()
    assert hw.stop_confirmed is True and hw.stop_unconfirmed_reason is None
    assert not any(emu.state()["amp_enabled"])
    hw.close()
    assert hw.stop_confirmed is True


def test_a_kill_that_is_not_acknowledged_is_unconfirmed_even_with_the_amplifiers_off(emu):
    hw = _active(emu)
    # the kill executes, then the line answers ERR003: the card did not acknowledge it
    hw._kill_request = proto.getresponse_request("#1K#2K#3K#4K XYZ")
    hw.deactivate()
    assert not any(emu.state()["amp_enabled"])
    assert hw.stop_confirmed is False and "not acknowledged" in hw.stop_unconfirmed_reason
    hw.close()


def test_amplifiers_still_enabled_after_the_kill_is_unconfirmed(emu):
    hw = _active(emu)
    hw._kill_request = proto.getresponse_request("P200=1")     # answers ACK, kills nothing
    hw._emergency = hw._kill_request
    hw.deactivate()
    assert hw.stop_confirmed is False
    assert "still enabled" in hw.stop_unconfirmed_reason and "motors [1, 2, 3, 4]" in \
        hw.stop_unconfirmed_reason
    emu.card.execute("#1K#2K#3K#4K", emu.card._plc_port)
    hw.close()


def test_a_lost_card_makes_the_stop_unconfirmed_with_the_reason():
    cfg = load_default()
    handle = start_emulator_process(cfg, port=0)
    try:
        hw = _hw(load_default([f"hal.umac.port={handle.port}", SLOW_OK,
                               "hal.umac.connect_timeout_s=0.5", "hal.umac.setup_timeout_s=0.5"]))
        hw.configure()
        hw.activate()
    finally:
        handle.kill()
    hw.deactivate()
    assert hw.stop_confirmed is False and hw.stop_unconfirmed_reason
    assert any(w in hw.stop_unconfirmed_reason for w in ("link", "connect", "read back"))
    hw.close()


def test_a_send_margin_that_leaves_no_room_for_a_cycle_is_refused_at_configure(emu):
    cfg = load_default([f"hal.umac.port={emu.port}", SLOW_OK,
                        "hal.umac.heartbeat.send_margin_servo_cycles=200"])   # 26 of 226 left
    hw = _hw(cfg)
    with pytest.raises(Exception, match="send_margin_servo_cycles = 200"):
        hw.configure()
    hw.close()
