"""The UMAC backend's start-up queries: the card's identity, settings, PLC, amplifiers, encoders.

:class:`StartupChecks` is the part of :class:`hal.umac.backend.UmacHardware` that ``configure``
runs before the loop: checked one-line exchanges (:meth:`StartupChecks._query` and the number
and status-word readers built on it), then the checks of the firmware, card ID and servo
period (I10, which also dates every reading), each motor's settings (Ixx00, the protections,
Ixx69, from which the output scaling is rebuilt), the heartbeat PLC, the amplifiers' fault
bits and the encoders' consistency with the model (forward kinematics). Each check raises
:class:`hal.interface.HalError` naming the setting, the value read and what was expected.
"""

from __future__ import annotations

import re
import time

import numpy as np

from hal.interface import HalError, HalState
from hal.umac import protocol as proto
from hal.umac.cycle import STATUS_FAULT_BITS
from hal.umac.scaling import build_scale, metres_from_counts, percent_from_force

__all__ = ["StartupChecks"]


class StartupChecks:
    """The start-up queries of the UMAC backend (mixed into ``UmacHardware``).

    Expects from the backend: ``transport``, ``parser``, ``byteorder``, ``u`` (the
    ``hal.umac`` section), ``numbers``, ``clock``, ``_setup_s``, ``_setup_line``,
    ``period_s``, ``_deadline_ns``, ``model``, ``encoder_residual_max`` and the per-cycle
    pieces of :class:`hal.umac.cycle.CyclePath`.
    """

    def _query(self, line: str, n_lines: int | None, what: str) -> list[str]:
        """One start-up exchange; raises HalError unless it answers OK with ``n_lines``."""
        replies = self.transport.exchange(proto.getresponse_request(line, byteorder=self.byteorder),
                                          self.parser, self.clock() + int(self._setup_s * 1e9))
        if isinstance(replies, int):
            raise HalError(f"{what}: no valid reply from the card at {self.u['host']}:"
                           f"{self.u['port']} ({self.transport.latch_reason})")
        reply = replies[-1]
        if reply.kind == proto.ReplyKind.ERROR:
            raise HalError(f"{what}: the card answered ERR{reply.error_code:03d} to {line!r}")
        if reply.kind != proto.ReplyKind.OK or (n_lines is not None and len(reply.lines) != n_lines):
            raise HalError(f"{what}: expected {n_lines} line(s) and ACK for {line!r}, got "
                           f"{reply.kind.name} {list(reply.lines)!r}")
        return list(reply.lines)

    def _query_numbers(self, names: list[str], what: str) -> list[float]:
        lines = self._query(" ".join(names), len(names), what)
        try:
            return [float(x) for x in lines]
        except ValueError:
            raise HalError(f"{what}: unreadable values {lines!r} for {names}") from None

    def _read_statuses(self, what: str) -> list[int]:
        lines = self._query("".join(f"#{n}?" for n in self.numbers), 4, what)
        try:
            return [int(x, 16) for x in lines]
        except ValueError:
            raise HalError(f"{what}: unreadable status words {lines!r}") from None

    def _check_identity(self) -> None:
        card = self.u["card"]
        self._query(self._setup_line, 0, "start-up settings")
        version = self._query("ver", 1, "firmware version")[0].strip()
        if not re.search(card["firmware_regex"], version):
            raise HalError(f"the card's firmware 'ver' = {version!r} does not match "
                           f"hal.umac.card.firmware_regex = {card['firmware_regex']!r}")
        cid_text = self._query("cid", 1, "card ID")[0].strip()
        try:
            cid = int(cid_text)
        except ValueError:
            raise HalError(f"the card's 'cid' = {cid_text!r} is not a number") from None
        if card["allowed_cids"] and cid not in card["allowed_cids"]:
            raise HalError(f"the card's cid = {cid} is not in hal.umac.card.allowed_cids = "
                           f"{list(card['allowed_cids'])}")
        i10 = int(self._query_numbers(["I10"], "servo period")[0])
        if card["expected_i10"] is not None and i10 != card["expected_i10"]:
            raise HalError(f"the card's I10 = {i10}: hal.umac.card.expected_i10 = "
                           f"{card['expected_i10']}")
        servo_s = i10 / 8388608.0 * 1e-3
        self.card = {"firmware": version, "cid": cid, "i10": i10, "servo_period_s": servo_s}
        self._servo_s = servo_s
        hb = self.u["heartbeat"]
        hb_s = hb["timeout_servo_cycles"] * servo_s
        self._stall_ns = int((hb["timeout_servo_cycles"] - hb["send_margin_servo_cycles"])
                             * servo_s * 1e9)
        need_s = max(2.0 * self.period_s, self.period_s + 1e-9 * self._deadline_ns)
        if self._stall_ns * 1e-9 <= need_s:
            raise HalError(f"hal.umac.heartbeat.timeout_servo_cycles = {hb['timeout_servo_cycles']}"
                           f" less send_margin_servo_cycles = {hb['send_margin_servo_cycles']} "
                           f"gives {self._stall_ns * 1e-6:.1f} ms on this card: must exceed 2 loop "
                           f"periods and one period plus the exchange deadline "
                           f"({need_s * 1e3:.1f} ms), or every cycle would count as a stall")
        if hb_s < max(3.0 * self.period_s, 2e-9 * self._deadline_ns):
            raise HalError(f"hal.umac.heartbeat.timeout_servo_cycles gives {hb_s * 1e3:.1f} ms on "
                           f"this card: must exceed 3 loop periods and 2 exchange deadlines "
                           f"({max(3.0 * self.period_s, 2e-9 * self._deadline_ns) * 1e3:.1f} ms)")

    def _check_motors(self) -> list[str]:
        """Read each motor's settings; raise on hard mismatches, return protection problems."""
        problems, i69 = [], []
        expected = list(self.u["drive"]["ixx69"])
        for i, n in enumerate(self.numbers):
            names = [f"I{n}{k:02d}" for k in (0, 11, 13, 14, 57, 58, 69)]
            ixx00, ixx11, ixx13, ixx14, ixx57, ixx58, ixx69 = self._query_numbers(
                names, f"motor {n} settings")
            if ixx00 != 1:
                raise HalError(f"motor {n}: I{n}00 = {ixx00:g}, the motor is not activated")
            if int(ixx69) != expected[i]:
                raise HalError(f"motor {n}: I{n}69 = {ixx69:g} on the card, but "
                               f"hal.umac.drive.ixx69[{i}] = {expected[i]}: fix one of them")
            i69.append(int(ixx69))
            if ixx11 == 0:
                problems.append(f"motor {n}: fatal following error limit I{n}11 = 0 (off)")
            if ixx13 == 0 or ixx14 == 0:
                problems.append(f"motor {n}: soft limit off (I{n}13 = {ixx13:g}, "
                                f"I{n}14 = {ixx14:g})")
            if ixx57 == 0 or ixx58 == 0:
                problems.append(f"motor {n}: I2T protection off (I{n}57 = {ixx57:g}, "
                                f"I{n}58 = {ixx58:g})")
        self.scale = build_scale(self.u, ixx69=i69)
        self._dac_per_pct = tuple(x / 100.0 for x in i69)
        self._set_codec_scale()
        self.card["ixx69"] = i69
        self._warm_up()
        return problems + self._check_heartbeat_plc()

    def _warm_up(self) -> None:
        """Compile the per-cycle kernels now (writable and read-only force arrays)."""
        frozen = np.zeros(4)
        frozen.flags.writeable = False
        for forces in (np.zeros(4), frozen):
            percent_from_force(self.scale, forces, self._pct)
        metres_from_counts(self.scale, self._counts, self._zs)

    def _check_heartbeat_plc(self) -> list[str]:
        hb = self.u["heartbeat"]
        self._query(f"{hb['timeout_variable']}={hb['timeout_servo_cycles']}", 0, "heartbeat timeout")
        scan = hb["scan_variable"]
        first = self._query_numbers([scan], "heartbeat PLC")[0]
        deadline = time.monotonic() + self._setup_s
        while time.monotonic() < deadline:
            if self._query_numbers([scan], "heartbeat PLC")[0] != first:
                return []
            time.sleep(0.01)
        return [f"heartbeat PLC not running ({scan} did not change in {self._setup_s} s)"]

    def _check_amplifiers(self, what: str) -> list[int]:
        words = self._read_statuses(what)
        bad = [f"motor {n}: {name}" for n, w in zip(self.numbers, words)
               for bit, name in STATUS_FAULT_BITS.items() if w & bit]
        if bad:
            raise HalError(f"{what}: " + "; ".join(bad) + " (clear the fault on the card)")
        return words

    def _encoder_problems(self) -> list[str]:
        residual = self._fk_residual()
        if residual > self.encoder_residual_max:
            return [f"encoder consistency residual {residual:.3g} m > "
                    f"supervisor.encoder_residual_max = {self.encoder_residual_max:g}"]
        return []

    def _fk_residual(self) -> float:
        from rtctl.model.kinematics import forward_kinematics_checked
        self._exchange_read()
        if self.state == HalState.ERROR:
            raise HalError(f"reading the encoders failed: {self.error}")
        try:
            pose, residual, _ = forward_kinematics_checked(self.model, self._zs, max_iter=50)
        except ValueError as exc:
            raise HalError(f"the encoder readings zs = {self._zs.tolist()} m give no pose: "
                           f"{exc}") from None
        self.card["pose"] = pose.tolist()
        self.card["fk_residual_m"] = residual
        return residual
