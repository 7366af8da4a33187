"""A Turbo PMAC2 (UMAC) card on loopback TCP, with the simulated plant behind it.

The server speaks the PMAC Ethernet protocol through :mod:`hal.umac.protocol` (the codec the
backend uses): GETRESPONSE, GETBUFFER (replies longer than 1400 bytes continue there),
READREADY, FLUSH, CTRL_RESPONSE and SENDLINE, from any split or coalescing of TCP segments.
Commands are interpreted by :class:`sim_hal.emulator_card.Card` (see its docstring for the
model); the PLC file ``hal/umac/heartbeat.plc`` is downloaded into the card at start, so the
heartbeat watchdog the machine runs is the one the tests exercise.

Threads: one accepts connections, one serves each client, one ticks. A request only catches
the servo loop up (in compiled code, without the GIL: :mod:`sim_hal.emulator_servo`) and runs
its command line. The PLCs (the heartbeat watchdog) scan at ``hal.umac.emulator.tick_hz``:
right after a reply when a scan is due, in the gap before the next request, and on the tick
thread when no client has scanned for a tick (the host is silent); in lockstep, after every
request instead (below). Sockets use ``TCP_NODELAY``.

Use it as a separate process (``rtctl emulate``, or
:func:`sim_hal.emulator_process.start_emulator_process`), or in the same process
(:class:`Emulator`, for codec tests).

Faults (``hal.umac.emulator.inject``, ``rtctl emulate --inject``, ``EMU INJECT <spec>``) and
the ``EMU`` control commands: :mod:`sim_hal.emulator_control`.

``EMU RESET`` returns the card to its power-on state: a new card built from the configuration
(plant at ``plant.initial_pose``, variables, motors killed, servo counter 0, the PLC file
downloaded again), no pending or timed faults, no stall, the jitter RNG reseeded, the
statistics restarted. Connections stay open.

Servo clock. By default it follows the wall clock (as the card does). ``EMU RESET LOCKSTEP p``
(or ``lockstep_s`` at start) makes it a virtual clock that stands still except that every
cycle line (a line that begins by assigning ``hal.umac.heartbeat.variable``, as the backend's
per-cycle line does) first advances it by exactly ``p`` microseconds, and ``EMU ADVANCE n``
advances it by ``n`` servo cycles (a silent host), with a PLC scan every ``tick_hz`` period
of virtual time. Besides, the PLCs scan once after every request (its reply sent, before the
next request of that connection is read), and never on the wall clock's tick: one scan
stands for the many the card's background PLCs make between two host commands, so the host's
alive check of the PLC (a changed scan counter) passes at its second poll, and the watchdog
sees every cycle line. The card's response to a run (scan counter and number of host polls
included) then depends only on the lines it receives, not on how the host, the link or the
machine's scheduler timed them (a wall-clock tick in lockstep made it depend on the load).
``EMU RESET`` alone returns to the wall clock.
"""

from __future__ import annotations

import ipaddress
import math
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import structlog

import hal.umac
from hal.umac import card_side
from hal.umac import protocol as proto
from sim_hal.emulator_card import Card, Port
from sim_hal.emulator_control import FAULT_KINDS, Fault, control_reply, parse_fault
from sim_hal.emulator_wiring import WIRING_KINDS, apply_wiring

__all__ = ["Emulator", "Fault", "parse_fault", "DEFAULT_PLC_FILE", "FAULT_KINDS"]

log = structlog.get_logger("sim_hal.emulator")

SERVICE_RING = 4096     # service times kept for EMU STATE (receive to reply ready, per receive)

DEFAULT_PLC_FILE = Path(hal.umac.__file__).resolve().parent / "heartbeat.plc"
class _Client:
    def __init__(self, sock: socket.socket, name: str, byteorder: str) -> None:
        self.sock, self.port = sock, Port(name)
        self.parser = card_side.RequestParser(byteorder=byteorder)
        self.pending = bytearray()           # reply text beyond the first chunk
        self.last = b""                      # the last command line's reply (the lag fault)


class Emulator:
    """The card server in this process (threads: accept, servo clock, one per client).

    Parameters
    ----------
    cfg : Config
        The whole configuration (``hal.umac`` with its ``emulator`` section, ``plant``).
    host : str, optional
        Bind address (default ``hal.umac.emulator.bind``); non-loopback only with
        ``allow_non_loopback``.
    port : int, optional
        TCP port (default ``hal.umac.port``; 0 = any free port).
    inject : sequence of str
        Fault specs added to ``hal.umac.emulator.inject``.

    Raises
    ------
    ValueError
        For a non-loopback bind that is not allowed, or a bad fault spec.
    """

    def __init__(self, cfg, *, host: str | None = None, port: int | None = None,
                 inject=(), clock=time.monotonic_ns, lockstep_s: float | None = None) -> None:
        u = cfg["hal"]["umac"]
        emu = u["emulator"]
        self.host = emu["bind"] if host is None else host
        try:
            loopback = ipaddress.ip_address(socket.gethostbyname(self.host)).is_loopback
        except (OSError, ValueError):
            loopback = False
        if not loopback and not emu["allow_non_loopback"]:
            raise ValueError(f"emulator bind = {self.host!r}: only loopback addresses are allowed "
                             "(set hal.umac.emulator.allow_non_loopback: true to override)")
        self.requested_port = int(u["port"] if port is None else port)
        self.cfg, self.clock = cfg, clock
        self._cycle_prefix = str(u["heartbeat"]["variable"]).upper() + "="
        self.lockstep_ns, self._virtual_ns = 0, 0
        specs = [parse_fault(s) for s in list(emu["inject"]) + list(inject)]
        self._wiring = [(f.kind, f.args) for f in specs if f.kind in WIRING_KINDS]
        self._set_lockstep_jitter(0.0, 0)
        self.card = self._power_on(lockstep_s)
        self.byteorder = emu["wvalue_byteorder"]
        self.error_ack = bool(emu["error_reply_ends_with_ack"])
        self.latency_s, self.jitter_s = emu["latency_us"] * 1e-6, emu["jitter_us"] * 1e-6
        self.tick_ns = int(round(1e9 / float(emu["tick_hz"])))
        self._rng = np.random.default_rng(int(emu["seed"]))
        self._timed = [f for f in specs if f.kind not in WIRING_KINDS]
        self._lock = threading.Lock()
        self._next = {"err": 0, "garbage": 0, "count_mismatch": 0}
        self._lag = False                    # the lag fault: every reply one line behind
        self._stall_until = 0.0
        self._clients: set[_Client] = set()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._server: socket.socket | None = None
        self.port = 0
        self.t_start = 0.0
        self.requests = self.protocol_errors = self.connections = 0
        self.service_ns = np.zeros(SERVICE_RING, dtype=np.int64)   # receive -> reply ready
        self.n_served = 0

    # ------------------------------------------------------------------ the servo clock
    def _now(self) -> int:
        """The card's clock [ns]: the wall clock, or the virtual one in lockstep."""
        return self._virtual_ns if self.lockstep_ns else self.clock()

    def _power_on(self, lockstep_s: float | None) -> Card:
        """A card in its power-on state on the wall clock or (``lockstep_s``) a virtual one."""
        if lockstep_s is not None and not 0 < lockstep_s <= 10.0:
            raise ValueError(f"lockstep period = {lockstep_s!r} s: must be in (0, 10]")
        self.lockstep_ns = 0 if lockstep_s is None else int(round(lockstep_s * 1e9))
        self._virtual_ns = 0
        emu = self.cfg["hal"]["umac"]["emulator"]
        card = Card(self.cfg, self._now)
        card.scan_on_advance = False          # scans: after replies and on the tick (below)
        if emu["run_plc"]:
            plc = Path(emu["plc_file"]) if emu["plc_file"] else DEFAULT_PLC_FILE
            card.download(plc.read_text(encoding="ascii"))
        apply_wiring(card, self._wiring)
        return card

    def _set_lockstep_jitter(self, jitter_s: float, seed: int) -> None:
        """Lockstep with reply jitter: cycle line n reaches the card at ``n p + u_n``, ``u_n``
        uniform in [0, ``jitter_s``) from a generator seeded with ``seed`` (``u_0 = 0``)."""
        self.lockstep_jitter_ns = int(round(jitter_s * 1e9))
        self._jitter_rng = np.random.default_rng(int(seed))
        self._jitter_last = 0

    def _lockstep_step(self) -> int:
        """The card time [ns] one cycle line adds in lockstep: ``p + u_n - u_(n-1)``."""
        if not self.lockstep_jitter_ns:
            return self.lockstep_ns
        u = int(self._jitter_rng.integers(0, self.lockstep_jitter_ns))
        step = self.lockstep_ns + u - self._jitter_last
        self._jitter_last = u
        return step

    def reset(self, lockstep_s: float | None = None, jitter_s: float = 0.0,
              jitter_seed: int = 0) -> None:
        """``EMU RESET``: the card in its power-on state (see the module docstring);
        ``jitter_s`` (< ``lockstep_s``) jitters the lockstep (:meth:`_set_lockstep_jitter`)."""
        if jitter_s and (lockstep_s is None or not 0.0 <= jitter_s < lockstep_s):
            raise ValueError(f"lockstep jitter = {jitter_s!r} s: must be in [0, lockstep "
                             f"period = {lockstep_s!r} s)")
        self._set_lockstep_jitter(jitter_s, jitter_seed)
        self._drop_faults()
        old = self.card
        with old.lock:
            self.card = self._power_on(lockstep_s)
        self._rng = np.random.default_rng(int(self.cfg["hal"]["umac"]["emulator"]["seed"]))
        self.n_served = 0
        log.info("emulator_reset", lockstep_us=self.lockstep_ns * 1e-3 or None)

    def advance(self, servo_cycles: int) -> None:
        """``EMU ADVANCE n`` (lockstep only): ``n`` servo cycles pass without a command line,
        the PLCs scanning every tick of virtual time."""
        if not self.lockstep_ns:
            raise ValueError("EMU ADVANCE: the servo clock is not in lockstep")
        if not 0 < servo_cycles <= 100_000_000:
            raise ValueError(f"EMU ADVANCE {servo_cycles}: must be in 1..100000000")
        card = self.card
        with card.lock:
            card.scan_plcs()           # the scan that sees the last cycle line, at its time
            # the first instant of servo cycle (now + n): the counter moves by exactly n
            end = int(math.ceil((card.servo_cycle + servo_cycles) * card.servo_period_s * 1e9)) + 1
            end += card.t0
            while self._virtual_ns < end:
                self._virtual_ns = min(end, self._virtual_ns + self.tick_ns)
                card.scan_plcs()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> int:
        """Bind, listen and start the threads; returns the bound port."""
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        srv.bind((self.host, self.requested_port))
        srv.listen(8)
        srv.settimeout(0.2)
        self._server, self.port = srv, srv.getsockname()[1]
        self.t_start = time.monotonic()
        self._timed = [Fault(f.kind, f.args, 0.0 if f.at_s is None else f.at_s)
                       for f in self._timed]
        for target in (self._accept_loop, self._tick_loop):
            t = threading.Thread(target=target, daemon=True, name=f"emulator-{target.__name__}")
            t.start()
            self._threads.append(t)
        log.info("emulator_listening", host=self.host, port=self.port,
                 tick_hz=round(1e9 / self.tick_ns, 3))
        return self.port

    def serve_forever(self) -> None:
        """Block until :meth:`stop` (or ``EMU SHUTDOWN``)."""
        while not self._stop.wait(0.2):
            pass
        self._close_all()

    def stop(self) -> None:
        """Stop serving and close every socket (idempotent)."""
        self._stop.set()
        self._close_all()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)

    def __enter__(self) -> "Emulator":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _close_all(self) -> None:
        if self._server is not None:
            try:
                self._server.close()
            except OSError:
                pass
        self.drop_clients()

    def drop_clients(self, keep: _Client | None = None) -> None:
        """Close every client connection but ``keep`` (the ``drop`` fault)."""
        with self._lock:
            clients = [c for c in self._clients if c is not keep]
            self._clients = {keep} if keep in self._clients else set()
        for c in clients:
            try:
                c.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.sock.close()

    # ------------------------------------------------------------------ threads
    def _tick_loop(self) -> None:
        while not self._stop.wait(self.tick_ns * 1e-9):
            self._tick()

    def _tick(self) -> None:
        """One tick of the background thread: timed faults, and on the wall clock a PLC scan
        unless a client scanned within the tick. In lockstep the PLCs scan after every request
        instead (:meth:`_client_loop`), never on the wall clock's tick."""
        if self._timed:
            self._apply_due()
        card = self.card
        if not self.lockstep_ns and self._now() - card.last_scan_ns >= self.tick_ns:
            card.scan_plcs()

    def _apply_due(self) -> None:
        now = time.monotonic() - self.t_start
        with self._lock:
            due = [f for f in self._timed if f.at_s <= now]
            if due:
                self._timed = [f for f in self._timed if f.at_s > now]
        for f in sorted(due, key=lambda f: f.at_s):           # in their time order
            self.apply_fault(Fault(f.kind, f.args, None))

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                sock, addr = self._server.accept()
            except (socket.timeout, BlockingIOError):
                continue
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock, f"{addr[0]}:{addr[1]}", self.byteorder)
            with self._lock:
                self._clients.add(client)
                self.connections += 1
            t = threading.Thread(target=self._client_loop, args=(client,), daemon=True,
                                 name="emulator-client")
            t.start()

    def _client_loop(self, c: _Client) -> None:
        # blocking socket without a timeout (one system call per receive): stop() and the
        # drop fault shut the socket down, which ends the receive
        c.sock.settimeout(None)
        recv, send, feed, handle = c.sock.recv, c.sock.sendall, c.parser.feed, self._handle
        clock, ring = time.perf_counter_ns, self.service_ns
        try:
            while not self._stop.is_set():
                data = recv(65536)
                if not data:
                    break
                t0, busy = clock(), 0
                for req in feed(data):
                    reply = handle(req, c)
                    busy += clock() - t0
                    if reply:
                        if self.latency_s or self.jitter_s:
                            self._delay()
                        send(reply)
                    if self.lockstep_ns:
                        self.card.scan_plcs()   # one scan per request (module docstring)
                    t0 = clock()
                ring[self.n_served % SERVICE_RING] = busy
                self.n_served += 1
                # the PLC scan that is due runs now, in the gap after a reply, rather than on
                # the tick thread, where it could hold up the next request
                card = self.card
                if not self.lockstep_ns and self._now() - card.last_scan_ns >= self.tick_ns:
                    card.scan_plcs()
        except OSError:
            pass
        finally:
            with self._lock:
                self._clients.discard(c)
            try:
                c.sock.close()
            except OSError:
                pass

    def _delay(self) -> None:
        extra = self.latency_s + (self._rng.uniform(0.0, self.jitter_s) if self.jitter_s else 0.0)
        if extra > 0:
            time.sleep(extra)

    def _wait_stall(self) -> None:
        while time.monotonic() < self._stall_until and not self._stop.is_set():
            time.sleep(0.001)

    # ------------------------------------------------------------------ requests
    def _handle(self, req: card_side.Request, c: _Client) -> bytes | None:
        self.requests += 1
        if self._timed:
            self._apply_due()
        if req.error:
            self.protocol_errors += 1
            return None
        code = req.request
        if code == proto.VR_PMAC_GETRESPONSE:
            line = req.payload.decode("ascii", "replace")
            if line.upper().startswith("EMU"):
                return self._chunk(self._control(line, c), c)
            self._wait_stall()
            return self._chunk(self._command(line, c), c)
        self._wait_stall()
        if code == proto.VR_PMAC_FLUSH:
            c.pending.clear()
            return bytes((proto.FLUSH_ACK,))
        if code == proto.VR_PMAC_GETBUFFER:
            if not c.pending:
                return b"\x00"
            size = min(max(req.wlength, 1), proto.MAX_CHUNK)
            out = bytes(c.pending[:size])
            del c.pending[:size]
            return out
        if code == proto.VR_PMAC_READREADY:
            return bytes((1 if c.pending else 0, 0))
        if code == proto.VR_CTRL_RESPONSE:
            if not 1 <= req.wvalue <= 0x1F:
                return self.card.format_reply([], 3) + (b"\x06" if self.error_ack else b"")
            return self._chunk(self._command(chr(req.wvalue), c, oneshots=False), c)
        if code == proto.VR_PMAC_SENDLINE:
            c.pending[:] = self._command(req.payload.decode("ascii", "replace"), c)
            return bytes((proto.FLUSH_ACK,))
        self.protocol_errors += 1
        return None

    def _take(self, kind: str) -> int:
        if not self._next[kind]:
            return 0
        with self._lock:
            value, self._next[kind] = self._next[kind], 0
        return value

    def _command(self, line: str, c: _Client, oneshots: bool = True) -> bytes:
        live = oneshots and bool(line.strip())
        err = self._take("err") if live else 0
        if err:
            lines = []
        else:
            card = self.card
            if self.lockstep_ns and line.lstrip().upper().startswith(self._cycle_prefix):
                with card.lock:                  # no PLC scan between the step and the line
                    self._virtual_ns += self._lockstep_step()  # one host period per cycle line
                    lines, err = card.execute(line, c.port)
            else:
                lines, err = card.execute(line, c.port)
        delta = self._take("count_mismatch") if live else 0
        if delta < 0:
            lines = lines[:delta]
        elif delta > 0:
            lines = lines + ["0"] * delta
        reply = self.card.format_reply(lines, err)
        if err and self.error_ack:
            reply += b"\x06"
        garbage = self._take("garbage") if live else 0
        reply = b"\xff" * garbage + reply
        if live:       # the lag fault: the card a reply behind sends the one due before
            reply, c.last = (c.last, reply) if self._lag else (reply, reply)
        return reply

    @staticmethod
    def _chunk(reply: bytes, c: _Client) -> bytes:
        c.pending[:] = reply[proto.MAX_CHUNK:]
        return reply[:proto.MAX_CHUNK]

    def _control(self, line: str, c: _Client) -> bytes:
        return control_reply(self, line, c)

    # ------------------------------------------------------------------ faults and state
    def apply_fault(self, fault: Fault, keep: _Client | None = None) -> None:
        """Apply a fault now (or schedule it ``fault.at_s`` seconds from now); ``drop`` spares
        the connection ``keep`` (the one that asked for it)."""
        if fault.at_s:
            with self._lock:
                at = time.monotonic() - self.t_start + fault.at_s
                self._timed = self._timed + [Fault(fault.kind, fault.args, at)]
            return
        k, a = fault.kind, fault.args
        log.info("emulator_fault", kind=k, args=a)
        if k == "drop":
            self.drop_clients(keep)
        elif k == "stall":
            self._stall_until = time.monotonic() + a[0]
        elif k in self._next:
            with self._lock:
                self._next[k] = int(a[0])
        elif k == "lag":
            self._lag = True
        elif k == "amp_fault":
            self.card.set_amp_fault(int(a[0]))
        elif k == "encoder_jump":
            self.card.add_encoder_jump(int(a[0]), float(a[1]))

    def clear_faults(self) -> None:
        """Clear pending and latched faults and any stall, and restart the service-time
        statistics."""
        self._drop_faults()
        self.n_served = 0
        self.card.clear_faults()

    def _drop_faults(self) -> None:
        """No pending, timed or lasting fault (one-shots, timed specs, lag, stall)."""
        with self._lock:
            self._next = dict.fromkeys(self._next, 0)
            self._timed = []
        self._lag = False
        self._stall_until = 0.0

    def state(self) -> dict:
        """The card's state plus the server's counters."""
        out = self.card.snapshot()
        out.update(port=self.port, requests=self.requests, protocol_errors=self.protocol_errors,
                   connections=self.connections, clients=len(self._clients),
                   stalled=time.monotonic() < self._stall_until, pid=os.getpid(),
                   lockstep_us=self.lockstep_ns * 1e-3 if self.lockstep_ns else None)
        out.update(self.service_stats())
        return out

    def service_stats(self) -> dict:
        """Time from a receive to its replies ready to send [us] (median, p99, max) over the
        last SERVICE_RING receives: the emulator's own share of a round trip (without the
        configured latency and the send)."""
        n = min(self.n_served, SERVICE_RING)
        if not n:
            return {"served": 0}
        us = self.service_ns[:n] * 1e-3
        return {"served": self.n_served, "service_median_us": float(np.median(us)),
                "service_p99_us": float(np.percentile(us, 99)),
                "service_max_us": float(us.max())}
