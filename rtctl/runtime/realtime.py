"""Best-effort real-time set-up of the process that runs the control loop.

Each step is attempted independently, never raises, and returns a :class:`RtStep`
``(name, ok, message)`` that the runner logs at start and stores in the run record:

=================== ============================================================ ============
step                what                                                         restored
=================== ============================================================ ============
``kernel``          reports whether the kernel is PREEMPT_RT (/sys/kernel/realtime) -
``timer_slack``     ``prctl(PR_SET_TIMERSLACK, ns)`` (default slack is 50 us)     yes
``sched_fifo``      ``os.sched_setscheduler(0, SCHED_FIFO, priority)``           yes
``cpu_affinity``    ``os.sched_setaffinity(0, {cpu})``                           yes
``mlockall``        ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes        munlockall
``switch_interval`` ``sys.setswitchinterval`` (matters only if threads exist)    yes
``gc``              ``gc.collect()``, ``gc.freeze()``, ``gc.disable()`` (default)  yes
=================== ============================================================ ============

SCHED_FIFO needs ``rtprio`` (``ulimit -r``) or CAP_SYS_NICE, mlockall needs ``memlock``
(``ulimit -l``); without them the step reports why and the loop runs anyway. Under SCHED_FIFO
the kernel's RT throttling (``sched_rt_runtime_us``) stalls a spinning thread for ~50 ms per
second, which is why the loop spins only inside a short window before each deadline.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

__all__ = ["RtSettings", "RtStep", "RtApplied", "apply_realtime"]

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
SWITCH_INTERVAL_S = 0.0005


@dataclass(frozen=True)
class RtSettings:
    """What to apply (``loop.realtime.*`` of the config).

    Attributes
    ----------
    fifo_priority : int
        0 = leave the scheduler alone, 1..99 = SCHED_FIFO priority.
    cpu : int
        CPU to pin to, -1 = leave the affinity alone.
    mlockall : bool
        Lock current and future pages in RAM.
    timer_slack_ns : int
        Timer slack [ns], 0 = leave.
    gc : str
        ``disable`` (collect + freeze + disable: no collection until :meth:`RtApplied.restore`),
        ``freeze`` (collect + freeze; the collector stays enabled) or ``none``.
    os_level : bool
        False skips the scheduler/affinity/mlock/slack/switch-interval steps (fast mode: no
        waiting, so nothing to gain, and a SCHED_FIFO busy process would be throttled).
    """

    fifo_priority: int = 0
    cpu: int = -1
    mlockall: bool = False
    timer_slack_ns: int = 1
    gc: str = "disable"
    os_level: bool = True

    @classmethod
    def from_config(cls, rt_section, *, os_level: bool = True) -> "RtSettings":
        """Build from the ``loop.realtime`` config section (mapping or attribute access)."""
        def get(name):
            return rt_section[name]
        return cls(fifo_priority=int(get("fifo_priority")), cpu=int(get("cpu")),
                   mlockall=bool(get("mlockall")), timer_slack_ns=int(get("timer_slack_ns")),
                   gc=str(get("gc")), os_level=os_level)


@dataclass(frozen=True)
class RtStep:
    """Outcome of one set-up step: ``ok`` is False when it was wanted and failed."""

    name: str
    ok: bool
    message: str
    applied: bool = False

    def to_dict(self) -> dict:
        return {"name": self.name, "ok": self.ok, "applied": self.applied, "message": self.message}


@dataclass
class RtApplied:
    """The steps applied, and how to undo them (:meth:`restore`, idempotent, never raises)."""

    steps: list[RtStep] = field(default_factory=list)
    _undo: list[Callable[[], None]] = field(default_factory=list, repr=False)

    def restore(self) -> None:
        while self._undo:
            undo = self._undo.pop()
            try:
                undo()
            except Exception:  # noqa: BLE001 - restoring is best effort by design
                pass

    def to_list(self) -> list[dict]:
        return [s.to_dict() for s in self.steps]


def _libc():
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


def _kernel_step() -> RtStep:
    p = Path("/sys/kernel/realtime")
    try:
        rt = p.read_text().strip() == "1"
    except OSError:
        rt = False
    return RtStep("kernel", True, "PREEMPT_RT kernel" if rt else "not a PREEMPT_RT kernel "
                  "(latency tails will be those of a general-purpose kernel)")


def _fifo_step(prio: int, undo: list) -> RtStep:
    if prio <= 0:
        return RtStep("sched_fifo", True, "off (fifo_priority = 0)")
    if not hasattr(os, "sched_setscheduler"):
        return RtStep("sched_fifo", False, "os.sched_setscheduler not available on this platform")
    try:
        old_policy = os.sched_getscheduler(0)
        old_param = os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except OSError as exc:
        return RtStep("sched_fifo", False, f"SCHED_FIFO {prio} refused ({exc.strerror}); needs "
                      "rtprio in /etc/security/limits.conf or CAP_SYS_NICE")
    undo.append(lambda: os.sched_setscheduler(0, old_policy, old_param))
    return RtStep("sched_fifo", True, f"SCHED_FIFO priority {prio}", applied=True)


def _affinity_step(cpu: int, undo: list) -> RtStep:
    if cpu < 0:
        return RtStep("cpu_affinity", True, "off (cpu = -1)")
    if not hasattr(os, "sched_setaffinity"):
        return RtStep("cpu_affinity", False, "os.sched_setaffinity not available on this platform")
    try:
        old = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {cpu})
    except (OSError, ValueError) as exc:
        return RtStep("cpu_affinity", False, f"pinning to CPU {cpu} failed ({exc})")
    undo.append(lambda: os.sched_setaffinity(0, old))
    return RtStep("cpu_affinity", True, f"pinned to CPU {cpu} (was {sorted(old)})", applied=True)


def _mlock_step(want: bool, undo: list) -> RtStep:
    if not want:
        return RtStep("mlockall", True, "off")
    try:
        libc = _libc()
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            return RtStep("mlockall", False, f"mlockall failed ({os.strerror(err)}); raise "
                          "'ulimit -l' (memlock) or run with CAP_IPC_LOCK")
    except (OSError, AttributeError) as exc:
        return RtStep("mlockall", False, f"mlockall unavailable ({exc})")
    undo.append(lambda: libc.munlockall())
    return RtStep("mlockall", True, "current and future pages locked", applied=True)


def _slack_step(ns: int, undo: list) -> RtStep:
    if ns <= 0:
        return RtStep("timer_slack", True, "left alone (timer_slack_ns = 0)")
    if not sys.platform.startswith("linux"):
        return RtStep("timer_slack", False, "prctl(PR_SET_TIMERSLACK) exists only on Linux")
    try:
        libc = _libc()
        old = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) != 0:
            return RtStep("timer_slack", False, f"prctl failed ({os.strerror(ctypes.get_errno())})")
    except (OSError, AttributeError) as exc:
        return RtStep("timer_slack", False, f"prctl unavailable ({exc})")
    if old > 0:
        undo.append(lambda: libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(old), 0, 0, 0))
    return RtStep("timer_slack", True, f"{ns} ns (was {old} ns)", applied=True)


def _switch_step(undo: list) -> RtStep:
    old = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    undo.append(lambda: sys.setswitchinterval(old))
    return RtStep("switch_interval", True, f"{SWITCH_INTERVAL_S * 1e3:g} ms (was {old * 1e3:g} ms)",
                  applied=True)


def _gc_step(mode: str, undo: list) -> RtStep:
    if mode == "none":
        return RtStep("gc", True, "left alone")
    if mode not in ("freeze", "disable"):
        return RtStep("gc", False, f"gc = {mode!r}: must be freeze, disable or none")
    gc.collect()
    gc.freeze()
    was_enabled = gc.isenabled()
    if mode == "disable":
        gc.disable()

    def _undo():
        gc.unfreeze()
        if was_enabled:
            gc.enable()
    undo.append(_undo)
    what = "collected, frozen" + (" and disabled" if mode == "disable" else "")
    return RtStep("gc", True, what, applied=True)


def apply_realtime(settings: RtSettings) -> RtApplied:
    """Apply every step of ``settings``; returns the steps and the way back (:class:`RtApplied`).

    Call it after every import and allocation (mlockall locks what exists and what comes),
    right before the loop starts; call ``restore()`` when the loop has stopped.
    """
    applied = RtApplied()
    undo = applied._undo
    applied.steps.append(_kernel_step())
    if settings.os_level:
        # slack first: a SCHED_FIFO thread reads back a slack of 0
        applied.steps.append(_slack_step(settings.timer_slack_ns, undo))
        applied.steps.append(_fifo_step(settings.fifo_priority, undo))
        applied.steps.append(_affinity_step(settings.cpu, undo))
        applied.steps.append(_mlock_step(settings.mlockall, undo))
        applied.steps.append(_switch_step(undo))
    else:
        applied.steps.append(RtStep("os_level", True, "skipped: fast mode does not wait"))
    applied.steps.append(_gc_step(settings.gc, undo))
    return applied
