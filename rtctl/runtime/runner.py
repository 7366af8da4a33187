"""One run of the controller, from a configuration to a finalised record: :func:`run`.

Order of events (each step is logged before the loop starts; nothing is logged in it)::

    signal handlers -> overrides -> arrays -> backend object -> gain check [gain_check]
    -> configure() [configure] -> core warm-up (compile) [compile] -> telemetry + loop
    warm-up -> real-time set-up [warm_up] -> read the start pose (FK) -> core.activate(p0)
    (plans the lead-in) -> hold forces at p0 (:func:`rtctl.control.hold.hold_forces`: J^T F = G)
    [activation] -> backend activate(hold forces) -> loop -> safe stop (final zero,
    deactivate) -> close -> restore -> finalise the record

The stop-signal handlers (SIGINT, SIGTERM, SIGHUP, SIGQUIT, SIGTSTP: :class:`rtctl.runtime.loop.
SignalStop`) are installed first. At each ``[stage]`` boundary a pending stop raises
:class:`rtctl.runtime.loop.StopRequested`: the run ends there, before any amplifier is enabled
(128 + signal number, stop reason ``signal NAME during start-up (stopped after STAGE, ...)``);
a signal during or after ``activate()`` reaches the loop, which stops through the safe stop at
its first cycle boundary.

Nothing is logged between the start-pose reading and the end of the loop, so that the pose
the lead-in starts from is as fresh as possible when the first cycle runs.

The safe stop, the close, the restore and the finalisation sit in ``finally``: they run at the
normal end, after a trip, on an exception and on every stop signal (whose handlers only ask
the loop to stop).

Process model
-------------
The loop runs in the calling process, on its main thread, and no other Python thread is
started in it (a busy thread would delay the loop by up to the interpreter's switch interval),
except the live stream's sender (``stream=``, :mod:`rtctl.runtime.stream`): it is started before the
real-time set-up (so it keeps the default scheduling and CPU set), sleeps between sends, and
only reads telemetry rows the loop has finished; the loop does nothing for it.
The live status line is therefore printed *between cycles* by the loop itself, at most every
``loop.status_interval_s``, only in real-time mode and only when stderr is a TTY or
``status=True`` (``rtctl run --status``). Another process can follow a run without touching
it by reading the partial record (:func:`rtctl.runtime.telemetry.load_record` on
``<record>.partial``).
"""

from __future__ import annotations

import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable

import numpy as np

from hal import registry as backend_registry
from hal.interface import HAL_FAULT_MASK, HalError, hal_status_names
from rtctl.model import layout as L
from rtctl.config.schema import CORRUPT_STATE_NAMES
from rtctl.control.hold import hold_forces
from rtctl.logs import get_logger
from rtctl.runtime.loop import Loop, LoopStats, SignalStop, StopRequested
from rtctl.runtime.realtime import RtApplied, RtSettings, apply_realtime
from rtctl.runtime.supervisor import Fault, Supervisor
from rtctl.runtime.startup import activated_sim, gain_check_delays, run_gain_check, start_pose
from rtctl.runtime.summary import TRANSIENT_S, format_summary, status_printer, summarize
from rtctl.runtime.telemetry import (Record, Telemetry, new_run_path, point_latest, recover_crashed,
                                     versions)

__all__ = ["run", "RunResult", "summarize", "format_summary", "start_pose", "TRANSIENT_S",
           "EXIT_STOP_UNCONFIRMED", "gain_check_delays", "activated_sim"]

#: exit code of a run whose safe stop the backend did not confirm (rtctl.cli.EXIT_STOP_UNCONFIRMED)
EXIT_STOP_UNCONFIRMED = 3


@dataclass
class RunResult:
    """The outcome of :func:`run`.

    Attributes
    ----------
    exit_code : int
        0 = ended normally; 128 + signal number = an operator stop by a signal; 1 = a fault
        tripped or the stop had problems; 3 (:data:`EXIT_STOP_UNCONFIRMED`) = the safe stop's
        kill was not confirmed by the backend (whatever else happened: it wins over 1 and
        128 + n, since the amplifiers may still be enabled).
    fault : Fault or None
    stop_reason : str
    record_path : Path or None
        The final ``.npz`` (None when telemetry.path is null).
    stats : LoopStats
    summary : dict
        Tracking, timing and fault figures (:func:`summarize`).
    record : Record
        The rows of the run (in memory).
    realtime : list of dict
        Real-time set-up steps ``{name, ok, applied, message}``.
    lead_time_s : float
    stop_problems : list of str
    stop_confirmed : bool
        True when the backend confirmed the kill (acknowledged, amplifiers read back off).
    stop_unconfirmed_reason : str or None
    """

    exit_code: int
    fault: Fault | None
    stop_reason: str
    record_path: Path | None
    stats: LoopStats
    summary: dict
    record: Record
    realtime: list = field(default_factory=list)
    lead_time_s: float = 0.0
    stop_problems: list = field(default_factory=list)
    stop_confirmed: bool = False
    stop_unconfirmed_reason: str | None = None

    def table(self) -> str:
        """The end-of-run summary table (tracking, timing, faults) as text."""
        return format_summary(self.summary)


# ----------------------------------------------------------------------------- internals
def _apply_overrides(cfg, overrides: list[str]):
    if not overrides:
        return cfg
    from rtctl.config.loader import config_from_dict
    data = cfg.to_dict() if hasattr(cfg, "to_dict") else dict(cfg)
    return config_from_dict(data, getattr(cfg, "source", "<dict>"), overrides)


# ----------------------------------------------------------------------------- run
def run(cfg, hal: str = "sim", duration: float | None = None, controller: str | None = None,
        trajectory: str | None = None, record_path: str | Path | None = None,
        mode: str | None = None, *, faults=None, clock: Callable[[], int] | None = None,
        sleeper: Callable[[float], None] | None = None, status: bool | None = None,
        status_stream: IO[str] | None = None, signals: bool = True,
        csv: bool | None = None, stage_hook: Callable[[str], None] | None = None,
        stream: str | None = None, stream_hz: float = 50.0) -> RunResult:
    """Run the controller once and return its result (the record is always finalised).

    Parameters
    ----------
    cfg : rtctl.config.Config
        A loaded configuration.
    hal : str
        ``sim`` (the simulated plant) or ``umac`` (the card, ``hal.umac.*``).
    duration : float, optional
        Run length [s] including the lead-in (default ``loop.duration_s``).
    controller, trajectory, mode : str, optional
        Override ``controller.type``, ``trajectory.kind``, ``loop.mode`` (validated).
    record_path : path, optional
        Final ``.npz`` (default ``telemetry.path``; null there = in memory only).
    faults : sim_hal.backend.SimFaults, optional
        Fault injection (sim only; tests).
    clock, sleeper : callable, optional
        Injected loop clock (ns) and sleeper (s), for tests.
    status : bool, optional
        Live status line on stderr in real-time mode (default: when stderr is a TTY).
    signals : bool
        Install the stop-signal handlers (SIGINT, SIGTERM, SIGHUP, SIGQUIT, SIGTSTP; main
        thread only) first, before anything slow: a signal during start-up ends the run at the
        next stage boundary, before any amplifier is enabled (exit code 128 + signal number).
    csv : bool, optional
        Also write a CSV (default ``telemetry.csv``).
    stream : str, optional
        ``udp://HOST:PORT``: send a live stream of the run at ``stream_hz`` [Hz] of run time
        (:mod:`rtctl.runtime.stream`); its counts go into the summary and the record (``stream``).
    stage_hook : callable (stage name) -> None, optional
        Called at each start-up stage boundary (``gain_check``, ``configure``, ``compile``,
        ``warm_up``, ``activation``: the stage that just ended, or for ``activation`` the one
        about to begin), right before the pending-stop check (tests inject signals with it).

    Raises
    ------
    rtctl.config.ConfigErrors
        Bad overrides (exit code 2 in the CLI).
    rtctl.analysis.gaincheck.GainCheckError
        The gains do not suit the rate and delay (exit code 2 in the CLI).
    hal.interface.HalError
        The backend could not be configured or activated, or the start pose not found.
    ValueError
        A bad argument.
    """
    backend_registry.get(hal)         # ValueError naming the registered backends
    stop = SignalStop()
    restore_signals = stop.install() if signals else (lambda: None)
    try:
        return _run(cfg, hal, duration, controller, trajectory, record_path, mode, faults,
                    clock, sleeper, status, status_stream, csv, stop, stage_hook,
                    stream, stream_hz)
    except StopRequested as exc:      # before the backend was configured: nothing to stop
        return _stopped_before_start(exc)
    finally:
        restore_signals()


def _stopped_before_start(exc: StopRequested) -> RunResult:
    from rtctl.runtime.telemetry import COLUMNS, NCOL
    reason = _start_stop_reason(exc)
    get_logger("rtctl.run").info("safe_stop", reason=reason, cycles=0, fault=None,
                                 stop_confirmed=True, record=None)
    summary = {"cycles": 0, "fault": None, "stop_reason": reason, "stop_problems": [],
               "stop": {"confirmed": True, "unconfirmed_reason": None, "stopped_cleanly": True},
               "record_path": None}
    return RunResult(128 + exc.signum, None, reason, None, LoopStats(stop_reason=reason),
                     summary, Record(np.zeros((0, NCOL)), COLUMNS, {}), [], 0.0, [], True, None)


def _start_stop_reason(exc: StopRequested) -> str:
    return (f"signal {signal.Signals(exc.signum).name} during start-up (stopped after "
            f"{exc.stage}, before any amplifier was enabled)")


def _run(cfg, hal, duration, controller, trajectory, record_path, mode, faults, clock, sleeper,
         status, status_stream, csv, stop: SignalStop, stage_hook, stream=None,
         stream_hz=50.0) -> RunResult:
    def stage(name: str) -> None:
        if stage_hook is not None:
            stage_hook(name)
        stop.check(name)

    overrides = []
    if controller is not None:
        overrides.append(f"controller.type={controller}")
    if trajectory is not None:
        overrides.append(f"trajectory.kind={trajectory}")
    if mode is not None:
        overrides.append(f"loop.mode={mode}")
    if duration is not None:
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration = {duration!r}: must be > 0 and finite (unit s)")
        overrides.append(f"loop.duration_s={float(duration)!r}")
    cfg = _apply_overrides(cfg, overrides)
    from rtctl.config.build import build_core_arrays
    from rtctl.control.core import Core, LeadIn

    lc, tc, sc = cfg["loop"], cfg["telemetry"], cfg["supervisor"]
    mode = str(lc["mode"])
    duration = float(lc["duration_s"])
    if not math.isfinite(duration):
        raise ValueError(f"loop.duration_s = {duration}: must be finite for a recorded run")
    latest = None
    if record_path is None and tc["path"] is not None:
        record_path = tc["path"]
        if tc["per_run"]:
            latest = Path(record_path)
            record_path = new_run_path(latest.parent)
    csv = bool(tc["csv"]) if csv is None else bool(csv)
    log = get_logger("rtctl.run", backend=hal, mode=mode)

    arrays = build_core_arrays(cfg)
    period_s = arrays.dt
    n_cycles = max(1, int(math.ceil(duration * arrays.rate_hz - 1e-9)))
    ramp_cycles = int(math.ceil(float(sc["stop"]["ramp_time_s"]) / period_s)) + 2
    unsafe = sorted(set(sc["ignore"]) & set(CORRUPT_STATE_NAMES)) if sc["unsafe_ignore"] else []
    if unsafe:
        log.warning("unsafe_ignore", ignored=unsafe,
                    message="trips that guard against corrupt state are switched off "
                            "(--unsafe-ignore)")
    backend = backend_registry.create(hal, cfg, arrays.model, arrays.dt, faults=faults)
    delay = int(getattr(backend, "measurement_delay_cycles", 0))
    delays = gain_check_delays(backend)
    gain_check = run_gain_check(cfg, delays, log)
    stage("gain_check")

    core = Core(arrays, LeadIn.from_config(cfg))
    sup = Supervisor.from_config(cfg, arrays.trip_mask, period_s)
    meta: dict[str, Any] = {
        "config": cfg.to_dict() if hasattr(cfg, "to_dict") else dict(cfg),
        "config_source": getattr(cfg, "source", "<dict>"), "versions": versions(),
        "hal": hal, "mode": mode, "rate_hz": arrays.rate_hz, "dt_s": period_s,
        "duration_s": duration, "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "gain_check": gain_check, "measurement_delay_cycles": delay,
        "gain_check_delays": delays,
        "unsafe_ignore": unsafe,
    }
    if stream is not None:            # a bad URL or rate fails before any file is created
        from rtctl.runtime.stream import check_stream_hz, parse_stream_url
        parse_stream_url(stream, "stream")
        check_stream_hz(stream_hz, arrays.rate_hz, "stream_hz")
    if record_path is not None:
        # the records of runs that crashed in this folder: recovered, never deleted
        for p in recover_crashed(Path(record_path).parent):
            log.warning("record_recovered", record=str(p),
                        message="a run that did not finalise; its rows are kept")
    tel = Telemetry(record_path, n_cycles + ramp_cycles, block_cycles=int(tc["block_cycles"]),
                    meta=meta)
    for p in tel.recovered:
        log.warning("record_recovered", record=str(p),
                    message="a run that did not finalise; its rows are kept")
    if latest is not None:
        point_latest(latest, record_path)
        meta["latest"] = str(latest)
    streamer = None
    if stream is not None:
        from rtctl.runtime.stream import TelemetryStream
        streamer = TelemetryStream(tel, stream, rate_hz=arrays.rate_hz, stream_hz=stream_hz)
    show_status = (sys.stderr.isatty() if status is None else bool(status)) and mode == "realtime"
    stream = status_stream if status_stream is not None else sys.stderr
    loop = Loop(core, backend, sup, tel, rate_hz=arrays.rate_hz, mode=mode, clock=clock,
                sleeper=sleeper, spin_window_ns=int(float(lc["spin_window_us"]) * 1000),
                overrun_max=int(lc["overrun"]["max_in_window"]),
                overrun_window=int(lc["overrun"]["window_cycles"]),
                status_fn=status_printer(tel, stream, period_s) if show_status else None,
                status_interval_s=float(lc["status_interval_s"]))
    stop.bind(loop)
    rt = RtApplied()
    lead = 0.0
    problems: list[str] = []
    start_info: dict[str, Any] = {}
    failure: BaseException | None = None
    try:
        backend.configure()
        info = _safe_info(backend)
        log.info("configured", backend_class=info.get("backend"), pacing=info.get("pacing"),
                 delay_cycles=delay, period_s=period_s)
        stage("configure")
        core.warm_up()
        try:      # load the hold-force kernels now, not between the start pose and the enable
            hold_forces(core.params, core.opts, np.zeros(3))
        except ValueError:
            pass
        stage("compile")
        loop.warm_up()
        log.info("compiled", core_warm_up_s=round(core.warm_up_s or 0.0, 3))
        log.info("loop_start", cycles=n_cycles, rate_hz=arrays.rate_hz, duration_s=duration)
        if streamer is not None:      # before the real-time set-up: the thread stays SCHED_OTHER
            streamer.start()
        # real-time set-up before the start pose, so that little time passes between the
        # reading the lead-in starts from and the first cycle
        rt = apply_realtime(RtSettings.from_config(lc["realtime"], os_level=(mode == "realtime")))
        for step in rt.steps:
            (log.info if step.ok else log.warning)("realtime", step=step.name, ok=step.ok,
                                                    message=step.message)
        stage("warm_up")
        zs = np.zeros(4)
        st = backend.read(0, zs)
        if st & HAL_FAULT_MASK:
            raise HalError(f"reading the start pose failed: {', '.join(hal_status_names(st))}")
        p0, res = start_pose(core.model, zs, int(core.opts[L.OPT_FK_EXCLUDE]),
                             float(core.params[L.OFF_LIMITS + L.LIM_FK_TOL]))
        # the reading of cycle t is measurement_delay_cycles old: start the reference that much
        # later, so the error compares pose and reference at the same (measurement) time
        lead = core.activate(p0, backend.measurement_delay_cycles * core.dt)
        # the enable carries the forces that hold the measured pose (J^T F = G at p0)
        hold, hold_res = hold_forces(core.params, core.opts, p0)
        start_info = {"pose": [float(v) for v in p0], "zs_m": [float(v) for v in zs],
                      "fk_residual_m": res, "lead_in_s": lead,
                      "hold_forces_n": [float(v) for v in hold], "hold_residual": hold_res}
        stage("activation")
        backend.activate(hold)
        loop.prime(zs, hold)
        loop.run(n_cycles)
        log.info("loop_end", cycles=loop.stats.cycles, overruns=loop.stats.overruns,
                 missed=loop.stats.missed)
    except StopRequested as exc:  # a signal during start-up: no amplifier was enabled
        sup.request_stop(_start_stop_reason(exc), float("nan"))
    except BaseException as exc:  # noqa: BLE001 - recorded, then re-raised after the stop
        failure = exc
        g = loop.stats.last_grid
        sup.trip_exception(exc, g, g * period_s if g >= 0 else float("nan"))
    finally:
        problems = sup.safe_stop(backend, loop.last_t_ns + loop.period_ns)
        try:
            backend.close()
        except Exception as exc:  # noqa: BLE001 - close must not mask the stop
            problems.append(f"close raised {type(exc).__name__}: {exc}")
        rt.restore()
        stream_stats = None
        if streamer is not None:
            try:                      # the live view must not cost the record
                stream_stats = streamer.stop()
            except Exception as exc:  # noqa: BLE001
                stream_stats = {"error": f"{type(exc).__name__}: {exc}"}
                log.error("stream_stop_failed", error=stream_stats["error"])
        if show_status:
            stream.write("\n")
        stats = loop.stats
        if failure is not None or not stats.stop_reason:
            stats.stop_reason = sup.stop_reason or "exception"
        summary = summarize(tel.record(), lead, period_s)
        summary.update(fault=None if sup.fault is None else sup.fault.to_dict(),
                       stop_reason=stats.stop_reason, stop_problems=problems,
                       unsafe_ignore=unsafe,
                       stop={"confirmed": bool(sup.stop_confirmed),
                             "unconfirmed_reason": sup.stop_unconfirmed_reason,
                             "stopped_cleanly": sup.stopped_cleanly})
        if stream_stats is not None:
            summary["stream"] = stream_stats
        if start_info:
            log.info("start_pose", pose=[round(v, 6) for v in start_info["pose"]],
                     fk_residual_m=start_info["fk_residual_m"],
                     hold_forces_n=[round(v, 3) for v in start_info["hold_forces_n"]],
                     lead_in_s=round(start_info["lead_in_s"], 4))
        final_meta = {"loop": stats.to_dict(), "start": start_info, "supervisor": sup.summary(),
                      "realtime": rt.to_list(), "hal_info": _safe_info(backend),
                      "lead_in_s": lead, "summary": summary, "stop_problems": problems,
                      "stop": summary["stop"], "fault": summary["fault"], "stream": stream_stats}
        path = tel.finalize(final_meta, csv=csv)
        summary["record_path"] = None if path is None else str(path)
        (log.info if sup.stop_confirmed else log.error)(
            "safe_stop", reason=stats.stop_reason, cycles=stats.cycles,
            fault=None if sup.fault is None else sup.fault.message,
            hal_error=backend.error, problems=problems or None,
            stop_confirmed=bool(sup.stop_confirmed),
            stop_unconfirmed_reason=sup.stop_unconfirmed_reason, record=summary["record_path"])
    if failure is not None:
        # the CLI reads this to exit EXIT_STOP_UNCONFIRMED rather than 1
        try:
            failure.rtctl_stop_confirmed = bool(sup.stop_confirmed)
        except AttributeError:
            pass
        raise failure
    rec = tel.record()
    rec.meta.update(final_meta)
    # a fault or an unclean stop: 1; an operator stop by SIGINT / SIGTERM: 128 + signal number
    # (the shell convention, 130 / 143), so a script can tell a complete run from an interrupted one
    if not sup.stop_confirmed:
        code = EXIT_STOP_UNCONFIRMED
    elif sup.fault is not None or problems:
        code = 1
    elif loop.stop_signal and stats.stop_reason.startswith("signal"):
        code = 128 + loop.stop_signal
    else:
        code = 0
    return RunResult(code, sup.fault, stats.stop_reason, path, stats, summary, rec,
                     rt.to_list(), lead, problems, bool(sup.stop_confirmed),
                     sup.stop_unconfirmed_reason)


def _safe_info(backend) -> dict:
    try:
        return backend.info()
    except Exception as exc:  # noqa: BLE001
        return {"error": f"info() raised {type(exc).__name__}: {exc}"}
