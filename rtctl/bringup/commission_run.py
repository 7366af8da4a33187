"""``rtctl commission`` on the card: the settings read back, the pushes, the verdict.

Settings: every card value the backend relies on is read and set next to what the
configuration expects (I10, I5, each motor's Ixx00 / Ixx11 / Ixx13 / Ixx14 / Ixx57 / Ixx58 /
Ixx69, the heartbeat PLC's timeout and scan counter, the M-variable definitions of the servo
counter and the outputs).

At rest, :data:`REST_LINES` read-only cycle lines give the rest readings and each slider's
reading noise (:func:`read_rest`); the mapping check weighs the pushes against that noise
(:mod:`rtctl.bringup.commission_match`).

A push (channel ``c``, direction ``+-1``): the readings give the pose (FK) and the forces that
hold it (:func:`rtctl.control.hold.hold_forces`); the enable is the backend's enable line (``#nO``
with the hold outputs, the PLC's kill latch re-armed, the heartbeat); then, for
``commission.push_s``, the backend's cycle line with the hold plus ``commission.force_share x
allocation.force_max[c]`` on motor ``c`` (written to the output registers, DAC units), one line
per loop period; then the kill (``#nK``), and the amplifiers read back off. Every reply is
checked: an amplifier off or faulted, the heartbeat PLC's kill, a slider farther than
``commission.travel_m`` from its start or faster than ``commission.speed_max_m_s`` stops at
once (kill) and fails the commissioning. The heartbeat PLC runs throughout: if the host stops
talking, it kills the motors.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from hal.interface import HalError
from hal.umac import protocol as proto
from hal.umac.backend import STATUS_AMP_ENABLED, STATUS_FAULT_BITS
from hal.umac.scaling import metres_from_counts_checked, percent_from_force_checked
from rtctl.bringup import commission as C
from rtctl.bringup import commission_match as CM
from rtctl.bringup.bringup_link import (amplifiers_on, cycle_line, cycle_reply, exchange, query,
                                       query_numbers)

__all__ = ["Aborted", "read_settings", "read_positions", "read_rest", "push", "push_lines",
           "push_duration", "commission"]


#: read-only cycle lines at rest before the pushes (their mean and the readings' noise)
REST_LINES = 16


class Aborted(Exception):
    """A push stopped on a guard (the motors were killed)."""


def read_settings(hw, cfg) -> list[tuple[str, str, str, bool]]:
    """Rows ``(setting, card, expected, ok)`` for the summary."""
    u = cfg["hal"]["umac"]
    rows = []
    i10 = hw.card["i10"]
    exp = u["card"]["expected_i10"]
    rows.append(("I10 servo period", f"{i10} ({1e3 * hw.card['servo_period_s']:.4f} ms)",
                 "any" if exp is None else str(exp), exp is None or exp == i10))
    i5 = query_numbers(hw, ["I5"], "I5")[0]
    rows.append(("I5 PLCs enabled", f"{i5:g}", ">= 2", i5 >= 2))
    for i, n in enumerate(hw.numbers):
        vals = query_numbers(hw, [f"I{n}{k:02d}" for k in (0, 11, 13, 14, 57, 58, 69)],
                             f"motor {n}")
        rows.append((f"I{n}00 activation", f"{vals[0]:g}", "1", vals[0] == 1))
        rows.append((f"I{n}69 DAC limit", f"{vals[6]:g}", str(u["drive"]["ixx69"][i]),
                     int(vals[6]) == u["drive"]["ixx69"][i]))
        rows.append((f"I{n}11 / I{n}13 / I{n}14", " / ".join(f"{v:g}" for v in vals[1:4]),
                     "non-zero", all(v != 0 for v in vals[1:4])))
        rows.append((f"I{n}57 / I{n}58 I2T", " / ".join(f"{v:g}" for v in vals[4:6]),
                     "non-zero", all(v != 0 for v in vals[4:6])))
    hb = u["heartbeat"]
    timeout = query_numbers(hw, [hb["timeout_variable"]], "heartbeat timeout")[0]
    rows.append((f"{hb['timeout_variable']} heartbeat timeout", f"{timeout:g}",
                 str(hb["timeout_servo_cycles"]), timeout == hb["timeout_servo_cycles"]))
    counter = u["card"]["servo_counter"].upper()
    for var, want in [(counter, "X:$0,0,24 (servo counter)")] + list(
            zip(u["output"]["variables"], u["output"]["registers"])):
        got = query(hw, f"{var}->", 1, f"{var} definition")[0].strip()
        if var == counter:
            ok = got.replace("$0000", "$").replace("$00", "$").upper().startswith("X:$0,0,24")
        else:
            ok = got.upper().replace(" ", "") == str(want).upper().replace(" ", "")
        rows.append((f"{var}-> definition", got, str(want), ok))
    rows.append(("heartbeat PLC running", "yes" if not any("heartbeat PLC" in p for p in
                                                           hw.problems) else "no", "yes",
                 not any("heartbeat PLC" in p for p in hw.problems)))
    return rows


def _parse(hw, reply) -> tuple[np.ndarray, float, list[int]]:
    counts, tripped, words = cycle_reply(hw, reply, "commission")
    return metres_from_counts_checked(hw.scale, counts), tripped, words


def _cycle(hw, dac=None):
    replies = exchange(hw, proto.getresponse_cycle_request(cycle_line(hw, dac)), hw._setup_s)
    if isinstance(replies, int):
        raise HalError(f"no reply to the cycle line ({hw.transport.latch_reason})")
    return _parse(hw, replies[-1])


def read_positions(hw) -> np.ndarray:
    """Slider positions [m] (4,) from one read-only cycle line."""
    return _cycle(hw)[0]


def _kill(hw) -> None:
    replies = exchange(hw, hw._kill_request, hw._setup_s)
    on = amplifiers_on(hw)
    if isinstance(replies, int) or on:
        raise HalError(f"the kill was not confirmed (amplifiers on: {on})")


def push_lines(cfg) -> int:
    """Cycle lines of one push: ``commission.push_s`` in loop periods (at least 2)."""
    return max(2, int(round(cfg["commission"]["push_s"] * cfg["loop"]["rate_hz"])))


def push_duration(cfg) -> float:
    """How long the push force acts before the last reading [s]: line 1 reads the hold's
    start and writes the push, line ``n`` reads after ``n - 1`` periods of it."""
    return (push_lines(cfg) - 1) / cfg["loop"]["rate_hz"]


def read_rest(hw, cfg, n: int = REST_LINES) -> tuple[np.ndarray, np.ndarray]:
    """The mean (4,) [m] of ``n`` read-only cycle lines at rest and each slider's reading noise
    (4,) [m]: their standard deviation, at least one count's quantisation (1 / sqrt(12))."""
    zs = np.array([read_positions(hw) for _ in range(n)])
    cpm = np.abs(np.asarray(cfg["hal"]["umac"]["motors"]["counts_per_metre"], dtype=float))
    return zs.mean(axis=0), np.maximum(zs.std(axis=0, ddof=1), 1.0 / (cpm * math.sqrt(12.0)))


def push(hw, cfg, arrays, channel: int, direction: int, *, clock: Callable[[], int],
         sleep: Callable[[float], None]) -> np.ndarray:
    """One push; the readings (N + 1, 4) [m] from its start. Raises :class:`Aborted` on a
    guard (after the kill), HalError on a link or card failure."""
    from rtctl.control.hold import hold_forces
    cm = cfg["commission"]
    period = 1.0 / cfg["loop"]["rate_hz"]
    z0 = read_positions(hw)
    pose = C.consistency(arrays.model, z0)[2]
    hold, _ = hold_forces(arrays.params, arrays.opts, pose)
    forces = hold.copy()
    forces[channel] += direction * cm["force_share"] * cfg["allocation"]["force_max"][channel]
    hold_pct, _ = percent_from_force_checked(hw.scale, hold)
    pct, _ = percent_from_force_checked(hw.scale, forces)
    dac = pct * np.asarray(hw.card["ixx69"], dtype=float) / 100.0
    n = push_lines(cfg)
    out = np.empty((n + 1, 4))
    out[0] = z0
    query(hw, hw._fmt_enable % ((hw._next_heartbeat(),) + tuple(hold_pct)), 1, "enable")
    t_next = clock()
    try:
        for k in range(1, n + 1):
            t_next += int(period * 1e9)
            sleep((t_next - clock()) * 1e-9)
            zs, tripped, words = _cycle(hw, dac)
            out[k] = zs
            why = _guard(hw, cm, zs, out[k - 1], z0, period, tripped, words)
            if why:
                raise Aborted(f"push on motor {hw.numbers[channel]} ({'+' if direction > 0 else '-'}"
                              f"): {why}; the motors were killed")
    finally:
        _kill(hw)
    return out


def _guard(hw, cm, zs, prev, z0, period, tripped, words) -> str:
    if tripped != 0:
        return "the heartbeat PLC killed the motors"
    for n, w in zip(hw.numbers, words):
        faults = [name for bit, name in STATUS_FAULT_BITS.items() if w & bit]
        if faults or not w & STATUS_AMP_ENABLED:
            return f"motor {n}: " + (", ".join(faults) or "amplifier off")
    far = np.abs(zs - z0)
    if far.max() > cm["travel_m"]:
        k = int(far.argmax())
        return (f"slider {k + 1} moved {far[k] * 1e3:.2f} mm, farther than commission.travel_m "
                f"= {cm['travel_m'] * 1e3:g} mm (lower commission.force_share or push_s)")
    speed = np.abs(zs - prev) / period
    if speed.max() > cm["speed_max_m_s"]:
        k = int(speed.argmax())
        return (f"slider {k + 1} moved at {speed[k]:.3f} m/s, faster than "
                f"commission.speed_max_m_s = {cm['speed_max_m_s']:g} m/s")
    return ""


def commission(hw, cfg, arrays, *, clock, sleep, progress=lambda text: None):
    """Run the checks (module docstring of :mod:`rtctl.bringup.commission`); ``(findings, overlay or
    None)``. The caller closes ``hw`` (zero, kill, amplifiers off) on every exit."""
    u = cfg["hal"]["umac"]
    motors, model = u["motors"], arrays.model
    offset = np.asarray(motors["offset_m"], dtype=float)
    rmax = cfg["supervisor"]["encoder_residual_max"]
    findings: list[C.Finding] = []
    z_rest, sigma = read_rest(hw, cfg)
    residual, wiring = C.rest_wiring(model, z_rest, offset, rmax)
    if wiring is not None:
        key, value = C.fix_of(wiring, motors)
        seen = (f"FK residual {residual * 1e3:.2f} mm at rest" if math.isfinite(residual)
                else "the readings give no pose")
        return findings + [C.Finding("rest", False, f"{seen}; they are consistent with "
                                     f"{wiring.name}",
                                     key, value)], None
    if not math.isfinite(residual):
        return findings + [C.Finding("rest", False, f"the readings {z_rest.tolist()} m give no "
                                     "pose: check hal.umac.motors (numbers, sign, "
                                     "counts_per_metre, offset_m) by hand")], None
    findings.append(C.Finding("rest", True, f"FK residual {residual * 1e6:.1f} um at rest" + (
        "" if residual <= rmax else " (above the limit, no sign or swap explains it: judged "
        "after the pushes)")))
    cm = cfg["commission"]
    pred = CM.push_response(arrays.params, C.consistency(model, z_rest)[2],
                            cm["force_share"] * np.asarray(cfg["allocation"]["force_max"],
                                                           dtype=float), push_duration(cfg))
    observed = np.zeros((4, 4))
    rho_d, ndz = [], []
    for c in range(4):
        ends = []
        for direction in (1, -1):
            progress(f"push on motor {hw.numbers[c]} ({'+' if direction > 0 else '-'})")
            zs = push(hw, cfg, arrays, c, direction, clock=clock, sleep=sleep)
            ends.append(zs[-1] - zs[0])
            r0, rho0, pose = C.consistency(model, zs[0])
            nvec = C.null_vector(model, pose)
            for z in zs[1:]:
                rho_d.append(C.consistency(model, z, guess=pose)[1] - rho0)
                ndz.append(nvec * (z - zs[0]))
        observed[:, c] = 0.5 * (ends[0] - ends[1])
    verdict = CM.judge_mapping(CM.fit_wirings(pred, observed, sigma, cm["model_tolerance"]),
                               motors, cm["match_margin"], cm["gain_tolerance"])
    findings.append(verdict)
    if not verdict.ok:
        return findings, None
    k, err_k, errs = C.fit_scale(np.asarray(rho_d), np.asarray(ndz))
    cpm = np.asarray(motors["counts_per_metre"], dtype=float)
    tol = cfg["commission"]["scale_tolerance"]
    if abs(err_k) > tol:
        return findings + [C.Finding("scale", False, f"slider {k + 1}'s encoder reads "
                                     f"{err_k * 100:+.2f} % of its travel too much against "
                                     f"the others (tolerance {tol * 100:g} %)",
                                     f"hal.umac.motors.counts_per_metre[{k}]",
                                     round(float(cpm[k] * (1 + err_k)), 1))], None
    findings.append(C.Finding("scale", True, "one slider's error at most "
                              f"{abs(err_k) * 100:.3f} % (slider {k + 1}); a common error of "
                              "all four and slider 3 are not observable (verify by hand)"))
    offs, measured = C.check_offsets(model, z_rest, offset, rmax, cfg["commission"]["rest_pose"],
                                     cfg["commission"]["rest_tolerance_m"])
    findings += offs
    if not all(f.ok for f in findings):
        return findings, None
    overlay = {"hal": {"umac": {"motors": {
        "numbers": [int(n) for n in motors["numbers"]],
        "sign": [int(s) for s in motors["sign"]],
        "counts_per_metre": [float(c) for c in cpm],
        "offset_m": [round(float(x), 7) for x in measured]}}}}
    return findings, overlay

