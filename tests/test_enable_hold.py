"""No sag at enable: the UMAC enable carries the forces that hold the measured pose.

Measured at the card: the emulated card's plant pose from the enable to the moment the first
computed force reaches it (two loop periods: the first cycle's exchange still carries the
enable's output, its computed force goes out with the second). The hold forces are the model's
gravity terms at the start pose (forward kinematics of the encoder readings), allocated to the
sliders within the allocation bounds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.interface import HAL_FAULT_MASK
from hal.umac.backend import UmacHardware
from rtctl.config.build import build_core_arrays
from rtctl.config.loader import load_default
from rtctl.control.hold import hold_forces
from rtctl.model.kinematics import forward_kinematics_checked
from sim_hal.emulator import Emulator
from tests.faults import wait_until


def _hold(cfg, model, zs) -> np.ndarray:
    """Slider forces [N] that hold the pose the readings ``zs`` give: J^T F = G(q)."""
    pose, _, _ = forward_kinematics_checked(model, zs, max_iter=50)
    arrays = build_core_arrays(cfg)
    return hold_forces(arrays.params, arrays.opts, pose)[0]


def sag_at_enable(rate_hz: float, hold: bool) -> tuple[float, np.ndarray]:
    """Max |change| of the card's y, z [mm] over the first two loop periods after the enable,
    and the hold forces used."""
    # a reply deadline of 0.4 s (a heartbeat timeout of 2500 servo cycles, 1.1 s, leaves the
    # backend's stall check room for it): the emulator shares this process and runs on the wall
    # clock, and a loaded machine delays its replies by tens of ms; the deadline is not what is
    # measured (the sag is read at the card, in card time)
    fraction = min(100.0, 0.4 * rate_hz)
    extra = [f"loop.rate_hz={rate_hz}", f"hal.umac.exchange_timeout_fraction={fraction}",
             "hal.umac.heartbeat.timeout_servo_cycles=2500"]
    cfg = load_default(extra)
    model = build_core_arrays(cfg).model
    period = 1.0 / rate_hz
    with Emulator(cfg, port=0) as emu:
        cfg = load_default([*extra, f"hal.umac.port={emu.port}"])
        hw = UmacHardware.from_config(cfg, model, period)
        zs = np.zeros(4)
        try:
            hw.configure()
            assert hw.read(0, zs) & HAL_FAULT_MASK == 0
            forces = _hold(cfg, model, zs) if hold else np.zeros(4)
            before = emu.state()
            hw.activate(forces if hold else None)
            enabled = emu.state()
            assert all(enabled["amp_enabled"])
            servo = emu.card.servo_period_s
            first = enabled["servo_cycle"] + math.ceil(period / servo)
            assert wait_until(lambda: emu.state()["servo_cycle"] >= first, 10.0)
            assert hw.read(0, zs) & HAL_FAULT_MASK == 0          # the first cycle's exchange
            landed = enabled["servo_cycle"] + math.ceil(2 * period / servo)
            assert wait_until(lambda: emu.state()["servo_cycle"] >= landed, 10.0)
            after = emu.state()
        finally:
            hw.close()
    moved = np.abs(np.array(after["pose"][:2]) - np.array(before["pose"][:2])) * 1e3
    return float(moved.max()), forces


@pytest.mark.parametrize("rate_hz, bound_mm", [(250.0, 0.05), (40.0, 0.2)])
def test_the_enable_holds_the_platform(rate_hz, bound_mm):
    moved, forces = sag_at_enable(rate_hz, hold=True)
    print(f"\nsag at enable with the hold, {rate_hz:g} Hz: {moved:.3e} mm")
    assert np.max(np.abs(forces)) > 50.0             # gravity really needs holding
    assert moved <= bound_mm, f"{moved:.4f} mm at {rate_hz:g} Hz"


@pytest.mark.parametrize("rate_hz, bound_mm", [(250.0, 0.05), (40.0, 0.2)])
def test_without_the_hold_the_platform_sags_beyond_the_bound(rate_hz, bound_mm):
    """The measurement sees the sag the hold removes (zero force at the enable)."""
    moved, _ = sag_at_enable(rate_hz, hold=False)
    print(f"\nsag at enable without the hold, {rate_hz:g} Hz: {moved:.3e} mm")
    assert moved > 3 * bound_mm, f"{moved:.4f} mm at {rate_hz:g} Hz"


def test_hold_forces_go_out_with_the_enable_clipped_to_the_output_range():
    cfg = load_default()
    model = build_core_arrays(cfg).model
    with Emulator(cfg, port=0) as emu:
        cfg = load_default([f"hal.umac.port={emu.port}", "hal.umac.exchange_timeout_fraction=100",
                            "hal.umac.heartbeat.timeout_servo_cycles=2500"])   # 0.4 s deadline
        hw = UmacHardware.from_config(cfg, model, 0.004)
        try:
            hw.configure()
            hw.activate(np.array([1e6, -1e6, 100.0, 0.0]))
            limit = hw.scale[4]                           # SC_PCT_LIMIT of slider 1
            np.testing.assert_allclose(hw.hold_percent[:2], [limit, -limit])
            state = emu.state()
            np.testing.assert_allclose(state["outputs_pct"][:2], [limit, -limit], atol=0.01)
            assert abs(state["forces_n"][2] - 100.0) < 0.2 and state["forces_n"][3] == 0.0
        finally:
            hw.close()
    with pytest.raises(Exception, match="hold_forces"):
        UmacHardware.from_config(cfg, model, 0.004).activate(np.array([np.nan, 0, 0, 0]))
