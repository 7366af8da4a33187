"""Helpers shared by the fault-matrix and fuzz tests (not collected: no ``test_`` prefix).

* :func:`time_limit`: a SIGALRM watchdog, so that a hanging parser fails instead of blocking.
* :func:`run_captured`: one in-process run with its structured log captured and its record
  read back from disk; :class:`Outcome` holds all three.
* :func:`assert_record_intact`, :func:`assert_safe_stop`: what every fault must leave behind.
* :class:`FaultProxy`: a loopback TCP relay between the UMAC backend and the card emulator that
  damages the card's replies in ways the emulator itself does not (cut replies, NaN values).
* :class:`SubprocessRun`: ``rtctl run`` in a child process with its JSON log on a file.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from hal.interface import HAL_FAULT_MASK
from rtctl.runtime.supervisor import STOPPED

#: Repetitions of the tests that signal or kill a real ``rtctl run`` process at a seeded random
#: point (each repetition is one more process, a few seconds). The default run does one per
#: case; ``RTCTL_TEST_REPEATS=3`` (``.ci/stress`` sets it) widens the campaign.
REPEATS = max(1, int(os.environ.get("RTCTL_TEST_REPEATS", "1")))

__all__ = ["time_limit", "skip_unless_selected_slow", "Outcome", "run_captured",
           "assert_record_intact", "assert_safe_stop", "events", "FaultProxy", "SubprocessRun",
           "refused_port", "wait_until", "WriteHook"]


# ----------------------------------------------------------------------------- watchdog
class TimeLimitExceeded(AssertionError):
    """Raised inside the guarded block when it runs longer than allowed."""


@contextlib.contextmanager
def time_limit(seconds: float):
    """Fail the guarded block (main thread only) if it runs longer than ``seconds``."""
    def on_alarm(signum, frame):  # noqa: ARG001 - signal handler signature
        raise TimeLimitExceeded(f"still running after {seconds} s (hang?)")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def skip_unless_selected_slow(request) -> None:
    """Skip a ``@pytest.mark.slow`` test unless the run selected slow tests (``-m slow``)."""
    import pytest
    expr = request.config.getoption("-m") or ""
    if "slow" not in expr or "not slow" in expr:
        pytest.skip("slow test: run with -m slow")


def wait_until(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.01) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` passed; its last value."""
    end = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(poll_s)


@contextlib.contextmanager
def refused_port():
    """A loopback TCP port nobody listens on (connecting to it is refused), held for the
    ``with`` block: the socket stays bound and never listens, so no other process (another
    test worker's emulator binding port 0) can take the port while the test connects to it."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        yield s.getsockname()[1]


# ----------------------------------------------------------------------------- in-process runs
@dataclass
class Outcome:
    """What one run left: its result (or the exception it raised), the record read back from
    disk, and the captured log events (dicts with ``event`` and ``log_level``)."""

    result: object | None
    error: BaseException | None
    record: object
    logs: list = field(default_factory=list)
    path: Path | None = None

    @property
    def fault(self):
        if self.result is not None:
            return self.result.fault
        f = self.record.meta.get("fault")
        return None if f is None else _FaultView(**f)


@dataclass
class _FaultView:
    source: str
    status: int
    names: list
    cycle: int
    t_s: float
    message: str


def run_captured(cfg, record_path: Path, *, hal: str = "sim", **kwargs) -> Outcome:
    """``rtctl.runtime.runner.run`` with logs captured; exceptions are returned, not raised."""
    from structlog.testing import capture_logs

    from rtctl.runtime.runner import run
    from rtctl.runtime.telemetry import load_record
    kwargs.setdefault("signals", False)
    result = error = None
    with capture_logs() as logs:
        try:
            result = run(cfg, hal=hal, record_path=record_path, **kwargs)
        except Exception as exc:  # noqa: BLE001 - the test inspects it
            error = exc
    return Outcome(result, error, load_record(record_path), list(logs), Path(record_path))


def events(logs: list, name: str) -> list[dict]:
    """The captured log events called ``name``."""
    return [e for e in logs if e.get("event") == name]


# ----------------------------------------------------------------------------- record checks
def assert_record_intact(rec) -> None:
    """Every executed cycle has exactly one valid row: the grid index increases, and every
    jump of it is a cycle the loop itself counted as missed (``missed_total``)."""
    assert len(rec) > 0, "the record is empty"
    assert np.all(rec["valid"] == 1.0), "a row of the record is not valid"
    cyc = rec["cycle"]
    assert np.all(np.diff(cyc) >= 1), f"grid index not increasing: {cyc[:20]}"
    gaps = np.diff(cyc) - 1
    missed = np.diff(rec["missed_total"])
    bad = np.nonzero(gaps != missed)[0]
    assert bad.size == 0, (f"rows missing after grid {cyc[bad[0]]:.0f} "
                           f"(jump {gaps[bad[0]] + 1:.0f}, missed {missed[bad[0]]:.0f})")
    assert np.all(np.isfinite(rec["t_s"])) and np.all(np.diff(rec["t_s"]) > 0)


def assert_safe_stop(out: Outcome, *, source: str, names=(), detected_at: int | None = None,
                     within: int = 2, zero_row_offset: int = 0, ramp: bool = False) -> None:
    """The run ended in a latched fault of ``source`` with every name in ``names``, at most
    ``within`` cycles after grid cycle ``detected_at``; the record holds every cycle up to the
    fault and its last row writes zero in the stopped state.

    ``zero_row_offset`` is 1 for faults met by a write (zero from the next cycle on; a HAL
    fault whose row shows it only in ``hal_write_status`` gets that offset by itself);
    ``ramp`` accepts a ramp to zero (``supervisor.stop.mode: ramp``) instead of a step.
    """
    fault = out.fault
    assert fault is not None, f"no fault latched ({out.error!r})"
    assert fault.source == source, fault.message
    for n in names:
        assert n in fault.names, f"{n!r} not in {fault.names} ({fault.message})"
    rec = out.record
    assert_record_intact(rec)
    cyc = rec["cycle"]
    if detected_at is not None:
        assert detected_at <= fault.cycle <= detected_at + within, (
            f"tripped in cycle {fault.cycle}, {fault.cycle - detected_at} cycles after "
            f"cycle {detected_at} ({fault.message})")
    if fault.cycle >= 0:
        assert cyc[-1] >= fault.cycle, f"last row {cyc[-1]} before the fault cycle {fault.cycle}"
        rows = np.nonzero(cyc >= fault.cycle)[0]
        row = rows[0]
        on_write = (fault.source == "hal"
                    and not int(rec["hal_read_status"][row]) & HAL_FAULT_MASK
                    and int(rec["hal_write_status"][row]) & HAL_FAULT_MASK)
        first_zero = row + max(zero_row_offset, 1 if on_write else 0)
        assert first_zero < len(rec), "no row after the fault to show the zero output"
        f_cmd = rec.cols("F", "_cmd_n")
        zero = f_cmd[-1:] if ramp else f_cmd[first_zero:]
        assert np.all(zero == 0.0), f"non-zero output after the fault: {f_cmd[-3:]}"
        assert rec["stop_state"][-1] == STOPPED
    assert rec.meta.get("fault", {}).get("message") == fault.message
    log = [e for e in out.logs if e.get("event") == "safe_stop"]
    assert log, "no safe_stop event in the log"
    assert log[-1].get("fault") == fault.message


# ----------------------------------------------------------------------------- write hook
class WriteHook:
    """Call ``action(n)`` before the n-th in-loop ``write`` of the backend class ``cls``
    (``n`` counts from 0; row n of the record is that cycle). Use as a context manager."""

    def __init__(self, cls, at: int, action: Callable[[int], None]) -> None:
        self.cls, self.at, self.action = cls, at, action
        self.n = 0
        self.fired_n = -1
        self._orig = None

    def __enter__(self) -> "WriteHook":
        orig = self._orig = self.cls.write
        hook = self

        def write(backend, t_ns, forces):
            n = hook.n
            hook.n += 1
            if n == hook.at:
                hook.fired_n = n
                hook.action(n)
            return orig(backend, t_ns, forces)
        self.cls.write = write
        return self

    def __exit__(self, *exc) -> None:
        self.cls.write = self._orig


# ----------------------------------------------------------------------------- TCP proxy
class FaultProxy:
    """Relay 127.0.0.1:<port> <-> the card; :meth:`arm` damages the next reply from the card.

    Kinds (one reply, then back to plain relaying):

    ``cut``        forward the first half of the reply, drop the rest (the link stays open)
    ``cut_close``  forward the first half, then close both connections
    ``nan``        replace the reply's second line (the first position) by ``nan``
    ``slow``       hold the reply ``delay_s`` before forwarding it

    ``split`` (persistent until :meth:`disarm`) forwards every reply one byte at a time; it is
    not a fault and must not trip anything.
    """

    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self.srv = socket.socket()
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(4)
        self.port = self.srv.getsockname()[1]
        self._kind = ""
        self._delay = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._socks: list[socket.socket] = []
        self.replies_damaged = 0
        threading.Thread(target=self._accept, daemon=True, name="fault-proxy").start()

    def arm(self, kind: str, delay_s: float = 0.0) -> None:
        if kind not in ("cut", "cut_close", "nan", "slow", "split"):
            raise ValueError(f"kind = {kind!r}: must be one of cut, cut_close, nan, slow, split")
        with self._lock:
            self._kind, self._delay = kind, float(delay_s)

    def disarm(self) -> None:
        with self._lock:
            self._kind = ""

    def close(self) -> None:
        self._stop.set()
        for s in [self.srv, *self._socks]:
            with contextlib.suppress(OSError):
                s.close()

    def __enter__(self) -> "FaultProxy":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- relaying ---------------------------------------------------------------------
    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self.srv.accept()
            except OSError:
                return
            try:
                server = socket.create_connection(self.upstream, timeout=2.0)
            except OSError:
                client.close()
                continue
            for s in (client, server):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                s.settimeout(None)
            self._socks += [client, server]
            threading.Thread(target=self._pump_up, args=(client, server), daemon=True).start()
            threading.Thread(target=self._pump_down, args=(server, client), daemon=True).start()

    @staticmethod
    def _pump_up(src: socket.socket, dst: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while True:
                data = src.recv(65536)
                if not data:
                    break
                dst.sendall(data)
        with contextlib.suppress(OSError):
            dst.shutdown(socket.SHUT_WR)

    def _pump_down(self, src: socket.socket, dst: socket.socket) -> None:
        buf = bytearray()
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    break
                with self._lock:
                    kind = self._kind
                if not kind:
                    dst.sendall(data)
                    continue
                buf += data
                if proto_ack_end(buf):
                    reply, buf = bytes(buf), bytearray()
                    if self._damage(kind, reply, src, dst):
                        return
        except OSError:
            pass
        with contextlib.suppress(OSError):
            dst.close()

    def _damage(self, kind: str, reply: bytes, src, dst) -> bool:
        """Forward ``reply`` damaged as ``kind``; True when the connections were closed."""
        if kind == "split":
            for i in range(len(reply)):
                dst.sendall(reply[i:i + 1])
            return False
        with self._lock:
            self._kind = ""
            self.replies_damaged += 1
        if kind == "slow":
            time.sleep(self._delay)
            dst.sendall(reply)
        elif kind == "nan":
            lines = reply.split(b"\r")
            if len(lines) > 2:
                lines[1] = b"nan"
            dst.sendall(b"\r".join(lines))
        else:
            dst.sendall(reply[: max(1, len(reply) // 2)])
            if kind == "cut_close":
                for s in (src, dst):
                    with contextlib.suppress(OSError):
                        s.shutdown(socket.SHUT_RDWR)
                    s.close()
                return True
        return False


def proto_ack_end(buf: bytearray) -> bool:
    """True when ``buf`` ends a text reply (ACK, or a BELL-ERR line) or is a 1-byte answer."""
    if buf.endswith(b"\x06"):
        return True
    if len(buf) == 1 and buf[0] == 0x40:
        return True
    i = buf.rfind(b"\x07")
    return i >= 0 and buf.endswith(b"\r") and b"ERR" in buf[i:]


def assert_signal_stop(run: "SubprocessRun", code: int, sig: int) -> list[dict]:
    """A CLI run stopped by ``sig``: exit 128 + sig, a logged ``safe_stop`` naming the signal
    and no fault; returns the run's log events."""
    import signal as _signal
    name = _signal.Signals(sig).name
    assert code == 128 + sig, run.stderr()[-3000:]
    log = run.log()
    stop = [e for e in log if e.get("event") == "safe_stop"]
    assert stop and stop[-1]["reason"] == f"signal {name}" and stop[-1]["fault"] is None
    return log


# ----------------------------------------------------------------------------- subprocess runs
class SubprocessRun:
    """``python -m rtctl.cli.main --log-json <args>`` with stdout/stderr on files in ``tmp``."""

    def __init__(self, args: list[str], tmp: Path, name: str = "run") -> None:
        self.out_path, self.err_path = tmp / f"{name}.out", tmp / f"{name}.err"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "rtctl.cli.main", "--log-json", *args],
                stdout=out, stderr=err, env=env, cwd=str(tmp))

    def log(self) -> list[dict]:
        """The JSON log lines written so far (other lines are skipped)."""
        out = []
        for line in self.err_path.read_text(errors="replace").splitlines():
            with contextlib.suppress(ValueError):
                doc = json.loads(line)
                if isinstance(doc, dict):
                    out.append(doc)
        return out

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def stdout(self) -> str:
        return self.out_path.read_text(errors="replace")

    def wait_event(self, name: str, timeout_s: float) -> bool:
        return wait_until(lambda: any(e.get("event") == name for e in self.log())
                          or self.proc.poll() is not None, timeout_s, 0.005) and \
            any(e.get("event") == name for e in self.log())

    def signal(self, signum: int) -> None:
        self.proc.send_signal(signum)

    def wait(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5.0)
            raise AssertionError(f"rtctl run did not exit within {timeout_s} s:\n"
                                 f"{self.stderr()[-2000:]}") from None

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5.0)
