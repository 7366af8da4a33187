"""The card emulator in its own process: :func:`start_emulator_process` and its handle.

The emulator (:class:`sim_hal.emulator.Emulator`) runs in a child process started with the
``spawn`` method, so the controller under test and the emulated card share nothing but the TCP
link, as with the real card. The handle reads the card's state and injects faults through the
emulator's control commands (``EMU STATE``, ``EMU INJECT``), each on a fresh connection.
"""

from __future__ import annotations

import gc
import json
import multiprocessing
import signal
import time

from hal.umac import protocol as proto

__all__ = ["EmulatorHandle", "control_command", "start_emulator_process"]


def control_command(host: str, port: int, text: str, timeout_s: float = 5.0) -> list[str]:
    """Send one command line on a fresh connection; returns the data lines.

    Raises
    ------
    RuntimeError
        If the card does not answer, or answers an error.
    """
    from hal.umac.transport import Transport
    link = Transport(host, port, connect_timeout_s=timeout_s)
    link.connect()
    try:
        parser = proto.ReplyParser()
        replies = link.exchange(proto.getresponse_request(text), parser,
                                time.monotonic_ns() + int(timeout_s * 1e9))
    finally:
        link.close()
    if isinstance(replies, int) or replies[-1].kind != proto.ReplyKind.OK:
        raise RuntimeError(f"{text!r} to {host}:{port}: {link.latch_reason or replies!r}")
    return list(replies[-1].lines)


def _child_main(cfg_dict, source, host, port, inject, conn, lockstep_s=None) -> None:
    try:
        from rtctl.config.loader import config_from_dict
        from sim_hal.emulator import Emulator
        emu = Emulator(config_from_dict(cfg_dict, source), host=host, port=port, inject=inject,
                       lockstep_s=lockstep_s)
        bound = emu.start()
    except Exception as exc:  # reported to the parent, which raises
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    signal.signal(signal.SIGTERM, lambda *a: emu.stop())
    gc.collect()
    gc.freeze()          # start-up objects (numba, numpy) are never scanned again
    conn.send(("ready", bound))
    conn.close()
    emu.serve_forever()


class EmulatorHandle:
    """A running emulator process: ``host``, ``port``, ``pid``; state, faults, stop and kill."""

    def __init__(self, process, host: str, port: int) -> None:
        self.process, self.host, self.port = process, host, port

    @property
    def pid(self) -> int:
        return self.process.pid

    @property
    def alive(self) -> bool:
        return self.process.is_alive()

    def command(self, text: str) -> list[str]:
        """One command line (PMAC or ``EMU ...``) on a fresh connection; the data lines.

        A PMAC line is sent after ``I3=2 I6=1`` (in the same line), the reply framing the
        codec reads, so it works on a card just reset to its power-on I3 / I6."""
        if not text.lstrip().upper().startswith("EMU"):
            text = "I3=2 I6=1 " + text
        return control_command(self.host, self.port, text)

    def state(self) -> dict:
        """The emulated card's state: outputs_pct, amp_enabled, killed_by_heartbeat,
        servo_cycle, ... (see :meth:`sim_hal.emulator_card.Card.snapshot`)."""
        return json.loads(self.command("EMU STATE")[0])

    def inject(self, spec: str) -> None:
        """Apply a fault spec now (``kind[:args][@t_s]``, see :mod:`sim_hal.emulator`)."""
        from sim_hal.emulator_control import parse_fault
        parse_fault(spec)
        self.command(f"EMU INJECT {spec}")

    def clear(self) -> None:
        """``EMU CLEAR``: faults, stalls and the heartbeat-kill record (the plant stays)."""
        self.command("EMU CLEAR")

    def reset(self, lockstep_s: float | None = None, jitter_s: float = 0.0,
              jitter_seed: int = 0) -> None:
        """``EMU RESET``: the card in its power-on state, plant pose included; with
        ``lockstep_s`` its servo clock advances by exactly that per cycle line; with
        ``jitter_s`` too, line n reaches the card at ``n lockstep_s + u_n`` (``u_n`` uniform in
        [0, jitter_s), seeded by ``jitter_seed``)."""
        if lockstep_s is None:
            self.command("EMU RESET")
        elif jitter_s:
            self.command(f"EMU RESET LOCKSTEP {lockstep_s * 1e6:.3f} JITTER "
                         f"{jitter_s * 1e6:.3f} SEED {int(jitter_seed)}")
        else:
            self.command(f"EMU RESET LOCKSTEP {lockstep_s * 1e6:.3f}")

    def advance(self, servo_cycles: int) -> None:
        """``EMU ADVANCE n`` (lockstep): n servo cycles pass with the host silent."""
        self.command(f"EMU ADVANCE {int(servo_cycles)}")

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """Shut down cleanly (terminate, then kill, if it does not); the exit code."""
        if self.process.is_alive():
            try:
                self.command("EMU SHUTDOWN")
            except (RuntimeError, OSError):
                pass
            self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout_s)
        if self.process.is_alive():
            self.kill()
        return self.process.exitcode

    def kill(self) -> None:
        """SIGKILL the emulator process."""
        self.process.kill()
        self.process.join(5.0)

    def __enter__(self) -> "EmulatorHandle":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_emulator_process(cfg, port: int = 0, *, host: str | None = None, inject=(),
                           ready_timeout_s: float = 120.0,
                           lockstep_s: float | None = None) -> EmulatorHandle:
    """Start the emulator in its own process and wait until it listens.

    Parameters
    ----------
    cfg : Config
        The whole configuration (passed to the child as plain data).
    port : int
        TCP port; 0 = any free port (read it from the handle).
    host : str, optional
        Bind address (default ``hal.umac.emulator.bind``).
    inject : sequence of str
        Fault specs (see :mod:`sim_hal.emulator`).
    ready_timeout_s : float
        Bound on start-up (the child imports numba and loads the plant kernels).
    lockstep_s : float, optional
        Start with the servo clock in lockstep, ``lockstep_s`` per cycle line (see
        :mod:`sim_hal.emulator`); default the wall clock.

    Returns
    -------
    EmulatorHandle
    """
    from sim_hal.emulator_control import parse_fault
    for spec in inject:
        parse_fault(spec)
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child_main, name="umac-emulator", daemon=True,
                       args=(cfg.to_dict(), cfg.source, host, port, list(inject), child, lockstep_s))
    proc.start()
    child.close()
    if not parent.poll(ready_timeout_s):
        proc.kill()
        raise RuntimeError(f"the emulator did not start within {ready_timeout_s} s")
    try:
        msg = parent.recv()
    except EOFError:
        proc.join(5.0)
        raise RuntimeError(f"the emulator process exited (code {proc.exitcode})") from None
    if msg[0] != "ready":
        proc.join(5.0)
        raise RuntimeError(f"the emulator failed to start: {msg[1]}")
    bind = host or cfg["hal"]["umac"]["emulator"]["bind"]
    return EmulatorHandle(proc, bind, int(msg[1]))
