"""``SimHardware``: the HAL lifecycle on the simulated plant, on the plant's own clock.

The plant (:mod:`sim_hal.plant`) integrates the manipulator's closed-chain dynamics in fixed
substeps; this backend wraps it in the :class:`hal.interface.Hardware` contract:

* ``configure()`` copies the initial plant state, seeds the encoder-noise generator, compiles
  the plant kernels (on scratch copies, so the run itself starts from the seeded state) and
  fills the measurement pipeline with the first reading. Reads work, writes are refused.
* ``activate(hold_forces)`` enables the (simulated) amplifiers with the hold forces applied
  (zero when None); ``enable_latency_cycles`` periods pass on them before the first write.
* ``read(t_ns, out_zs)`` returns the encoder reading as of the plant's time, delayed by
  ``delay_cycles`` cycles (a ring of past readings; 0 = the current one).
* ``write(t_ns, forces)`` holds ``forces`` (saturated to ``plant.force_saturation``; a
  clipped force returns ``HAL_CLIPPED``, not a fault) and
  integrates the plant from its time to the next cycle's time, then takes the next reading.
  With ``pacing="lockstep"`` (fast mode) every write advances exactly one period; with
  ``pacing="realtime"`` the plant advances to ``(t_ns - t_first) + period`` after the first
  write of the activation, so cycles the loop skipped are integrated with the forces held, as
  the real machine would; a ``read`` after skipped cycles first catches the plant up to its own
  grid time, so the reading is as old as the loop's ``dt`` says. The plant's clock advances on every write call, ACTIVE or not (time
  passes for the machine); outside ACTIVE, or after a fault, the forces applied are zero.
* ``deactivate()`` zeroes the outputs and disables; ``close()`` finalises. Neither raises.

``read`` and ``write`` never raise and allocate nothing on the normal path; problems are
returned as ``HAL_*`` bits and latched (``ERROR``: zero forces until ``deactivate``).

Fault injection (tests): :class:`SimFaults` adds, from a given cycle (the k-th read after
``activate``, from 0), an encoder jump or a NaN on one slider (passed through unflagged, as an
encoder glitch the link does not see: the core's checks must catch it), a HAL fault status
(latched, as a lost link), or a run of HAL_STALE reads (the reading does not change).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hal.interface import (HAL_BAD_VALUE, HAL_CLIPPED, HAL_DEVICE_ERROR, HAL_FAULT_MASK,
                           HAL_IO_ERROR,
                           HAL_NOT_ACTIVE, HAL_OK, HAL_STALE, Hardware, HalError, HalState,
                           hal_status_names)
from rtctl.model import layout as L
from rtctl.model._jit import compiled_entry, kernel
from sim_hal.plant import plant_measure, plant_step, rng_seed

__all__ = ["SimHardware", "SimFaults", "saturate_forces", "sim_write"]

# the states as module constants: an Enum member lookup (HalState.ACTIVE) costs about as much
# as the rest of a read
_UNCONFIGURED, _INACTIVE, _ACTIVE = HalState.UNCONFIGURED, HalState.INACTIVE, HalState.ACTIVE
_ERROR, _FINALIZED = HalState.ERROR, HalState.FINALIZED
_ST_NONFINITE = L.ST_NONFINITE
_ST_SATURATED = L.ST_FORCE_SATURATED


@dataclass(frozen=True)
class SimFaults:
    """Faults to inject; cycles count reads since ``activate()`` (0-based); -1 = never.

    Attributes
    ----------
    jump_slider, jump_cycle, jump_m : int, int, float
        From ``jump_cycle`` on, slider ``jump_slider`` (1..4) reads ``jump_m`` metres more.
    nan_slider, nan_cycle : int, int
        From ``nan_cycle`` on, slider ``nan_slider`` (1..4) reads NaN.
    hal_fault_cycle, hal_fault_status : int, int
        The read of cycle ``hal_fault_cycle`` returns ``hal_fault_status`` (HAL_* bits within
        HAL_FAULT_MASK) and the backend latches ERROR.
    stale_cycle, stale_cycles : int, int
        Reads ``stale_cycle .. stale_cycle + stale_cycles - 1`` return HAL_STALE and repeat the
        previous reading.
    """

    jump_slider: int = 0
    jump_cycle: int = -1
    jump_m: float = 1e-3
    nan_slider: int = 0
    nan_cycle: int = -1
    hal_fault_cycle: int = -1
    hal_fault_status: int = HAL_IO_ERROR
    stale_cycle: int = -1
    stale_cycles: int = 0

    def __post_init__(self) -> None:
        for name in ("jump_slider", "nan_slider"):
            v = getattr(self, name)
            if not 0 <= v <= 4:
                raise ValueError(f"{name} = {v!r}: must be 1..4 (0 = none)")
        if not (self.hal_fault_status & HAL_FAULT_MASK) or self.hal_fault_status & ~HAL_FAULT_MASK:
            raise ValueError(f"hal_fault_status = {self.hal_fault_status!r}: must be HAL_* bits "
                             f"within HAL_FAULT_MASK ({HAL_FAULT_MASK:#x})")
        if self.stale_cycles < 0:
            raise ValueError(f"stale_cycles = {self.stale_cycles!r}: must be >= 0")
        if not np.isfinite(self.jump_m):
            raise ValueError(f"jump_m = {self.jump_m!r}: must be finite (unit m)")


NO_FAULTS = SimFaults()


@kernel
def saturate_forces(plant, forces, out_f):
    """Clip ``forces`` to +-``plant[PL_FSAT..]`` into ``out_f``; a NaN/inf zeroes all four.

    Parameters
    ----------
    plant : (PL_SIZE,) float64
    forces : (4,) float64
        Commanded slider forces [N].
    out_f : (4,) float64
        Applied forces [N], modified in place.

    Returns
    -------
    int
        ST_OK, ST_FORCE_SATURATED if a force was clipped, ST_NONFINITE (all zero) if any
        force is NaN or infinite.
    """
    for i in range(4):
        if not np.isfinite(forces[i]):
            for j in range(4):
                out_f[j] = 0.0
            return L.ST_NONFINITE
    st = L.ST_OK
    for i in range(4):
        lim = plant[L.PL_FSAT + i]
        f = forces[i]
        if f > lim:
            f = lim
            st |= L.ST_FORCE_SATURATED
        elif f < -lim:
            f = -lim
            st |= L.ST_FORCE_SATURATED
        out_f[i] = f
    return st


@kernel
def sim_write(model, plant, pstate, forces, mode, t_end, rng_state, ws, applied, out_zs):
    """One write of the simulated machine in one call: forces, integration, next reading.

    Parameters
    ----------
    model, plant : (MODEL_SIZE,), (PL_SIZE,) float64, the plant's vectors.
    pstate : (PS_SIZE,) float64, plant state, modified in place (:func:`plant_step`; when the
        integration fails the pose stays the last good one and the clock goes to ``t_end``).
    forces : (4,) float64, commanded slider forces [N] (read for ``mode`` 1 only).
    mode : int, 1: ``applied`` = :func:`saturate_forces` of ``forces``; 0: ``applied`` as it
        is; -1: ``applied`` = 0.
    t_end : float, plant time to integrate to [s].
    rng_state : (2,) uint64, encoder-noise generator, advanced in place.
    ws : (>= PLANT_WS_MIN,) float64 scratch.
    applied : (4,) float64, the forces held over the interval [N], modified in place.
    out_zs : (4,) float64, the reading at ``t_end`` (:func:`plant_measure`), modified in place.

    Returns
    -------
    int : ``saturation status | integration status << 16`` (ST_* bits of each).
    """
    sat = L.ST_OK
    if mode > 0:
        sat = saturate_forces(plant, forces, applied)
    elif mode < 0:
        for i in range(4):
            applied[i] = 0.0
    st = plant_step(model, plant, pstate, applied, t_end, ws)
    if st:
        pstate[L.PS_T] = t_end
    plant_measure(model, plant, pstate, rng_state, ws, out_zs)
    return sat | (st << 16)


class SimHardware(Hardware):
    """The simulated machine behind the HAL interface.

    Parameters
    ----------
    model : (MODEL_SIZE,) float64
        The plant's model (``build_plant_arrays(cfg).model``).
    plant : (PL_SIZE,) float64
        Plant extras (friction, disturbance, encoders, saturation, substep).
    pstate0 : (PS_SIZE,) float64
        Initial plant state (copied at ``configure``).
    seed : int
        Encoder-noise seed.
    period_s : float
        Control period [s] (> 0).
    delay_cycles : int
        Measurement delay in cycles, 0..10.
    pacing : str
        ``lockstep`` (one period per write) or ``realtime`` (follow ``t_ns``).
    faults : SimFaults, optional
    """

    def __init__(self, model, plant, pstate0, seed: int, *, period_s: float,
                 delay_cycles: int = 0, pacing: str = "lockstep",
                 faults: SimFaults | None = None, enable_latency_cycles: int = 0) -> None:
        super().__init__()
        model = np.asarray(model, dtype=np.float64)
        plant = np.asarray(plant, dtype=np.float64)
        pstate0 = np.asarray(pstate0, dtype=np.float64)
        for name, arr, size in (("model", model, L.MODEL_SIZE), ("plant", plant, L.PL_SIZE),
                                ("pstate0", pstate0, L.PS_SIZE)):
            if arr.shape != (size,):
                raise ValueError(f"{name} shape = {arr.shape}: must be ({size},)")
        if not (np.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s = {period_s!r}: must be > 0 (unit s)")
        if not (isinstance(delay_cycles, (int, np.integer)) and 0 <= delay_cycles <= 10):
            raise ValueError(f"delay_cycles = {delay_cycles!r}: must be an integer in 0..10")
        if pacing not in ("lockstep", "realtime"):
            raise ValueError(f"pacing = {pacing!r}: must be one of lockstep, realtime")
        if not (isinstance(enable_latency_cycles, (int, np.integer))
                and 0 <= enable_latency_cycles <= 1000):
            raise ValueError(f"enable_latency_cycles = {enable_latency_cycles!r}: must be an "
                             "integer in 0..1000")
        self.enable_latency_cycles = int(enable_latency_cycles)
        self.model, self.plant, self._pstate0 = model, plant, pstate0.copy()
        self.seed = int(seed)
        self.period_s = float(period_s)
        self.period_ns = max(1, int(round(period_s * 1e9)))
        self.delay_cycles = int(delay_cycles)
        self.measurement_delay_cycles = int(delay_cycles)
        self.max_delay_cycles = int(delay_cycles)     # the simulated link never runs late
        self.pacing = pacing
        self.faults = faults if faults is not None else NO_FAULTS   # (property: see below)
        self.pstate = self._pstate0.copy()
        self.applied = np.zeros(4)          # forces applied to the plant by the last write
        self.writes = 0
        self.cycle = -1                     # reads since activate() - 1
        self._cmd = np.zeros(4)
        self._zero = np.zeros(4)
        self._ws = np.zeros(L.WS_SIZE)
        self._rng = np.zeros(2, dtype=np.uint64)
        n = self.delay_cycles + 1
        self._ring = np.zeros((n, 4))
        self._rows = [self._ring[i] for i in range(n)]
        self._head = 0
        self._write_fn = sim_write      # sim_write's compiled entry for these arrays (_bind_write)
        self._write_forces = None       # ... and the forces array it was bound with
        self._t_base = 0.0
        self._tick = 0
        self._origin_ns = -1

    @classmethod
    def from_config(cls, cfg, model=None, period_s: float | None = None, *,
                    faults: SimFaults | None = None, pacing: str | None = None) -> "SimHardware":
        """Build from a configuration (``plant.*`` and ``hal.sim.*``): the backends' common
        ``from_config(cfg, model, period_s, **options)`` (:mod:`hal.registry`).

        ``model`` (the controller's MODEL vector) is not used: the plant is the machine of
        ``plant.*``, which may differ from the controller's model. ``pacing`` defaults to
        ``hal.sim.pacing`` or, when that is null, follows ``loop.mode`` (fast -> lockstep,
        realtime -> realtime). ``period_s`` defaults to 1 / ``loop.rate_hz``.
        """
        from rtctl.config.build import build_plant_arrays
        pa = build_plant_arrays(cfg)
        sim = cfg["hal"]["sim"]
        if pacing is None:
            pacing = sim["pacing"]
        if pacing is None:
            pacing = "realtime" if cfg["loop"]["mode"] == "realtime" else "lockstep"
        if period_s is None:
            period_s = 1.0 / float(cfg["loop"]["rate_hz"])
        return cls(pa.model, pa.plant, pa.pstate0, pa.seed, period_s=period_s,
                   delay_cycles=int(sim["delay_cycles"]), pacing=pacing, faults=faults,
                   enable_latency_cycles=int(sim["enable_latency_cycles"]))

    @property
    def faults(self) -> SimFaults:
        """The faults injected (:class:`SimFaults`)."""
        return self._faults

    @faults.setter
    def faults(self, value: SimFaults) -> None:
        self._faults = value
        self._faulty = value != NO_FAULTS     # False: read() skips the fault checks

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        """Reset the plant, seed the encoders, compile the kernels, take the first reading."""
        if self.state not in (HalState.UNCONFIGURED, HalState.INACTIVE):
            raise HalError(f"configure() in state {self.state.name}: only from UNCONFIGURED "
                           "or INACTIVE")
        self.pstate[:] = self._pstate0
        self._rng[:] = rng_seed(self.seed)
        # compile on scratch copies (same types), so the seeded stream and state stay intact
        ps, rng = self.pstate.copy(), self._rng.copy()
        saturate_forces(self.plant, self._zero, self._cmd)
        plant_step(self.model, self.plant, ps, self._zero, ps[L.PS_T] + self.period_s, self._ws)
        plant_measure(self.model, self.plant, ps, rng, self._ws, self._rows[0])
        for mode in (1, 0):
            sim_write(self.model, self.plant, ps, self._zero, mode, ps[L.PS_T] + self.period_s,
                      rng, self._ws, self._cmd, self._rows[0])
        st = plant_measure(self.model, self.plant, self.pstate, self._rng, self._ws,
                           self._rows[0])
        if st & L.ST_SINGULAR or not np.all(np.isfinite(self._ring[0])):
            raise HalError(f"plant.initial_pose = {self._pstate0[:3].tolist()}: outside the "
                           f"workspace (plant_measure status {L.status_names(st)})")
        for row in self._rows[1:]:
            row[:] = self._rows[0]
        self._head = 0
        self.applied[:] = 0.0
        self.error, self.error_status = None, HAL_OK
        self.state = HalState.INACTIVE

    def activate(self, hold_forces: np.ndarray | None = None) -> None:
        """Enable with ``hold_forces`` (4,) [N] applied (saturated; zero when None); the cycle
        counter and the time origin restart.

        With ``enable_latency_cycles`` > 0 the plant first runs that many periods on these
        forces (the enable-to-first-command latency of a card) and takes a fresh reading.
        """
        if self.state != HalState.INACTIVE:
            raise HalError(f"activate() in state {self.state.name}: configure() first "
                           "(or deactivate() after a fault)")
        hold = np.zeros(4)
        if hold_forces is not None:
            hold = np.asarray(hold_forces, dtype=np.float64)
            if hold.shape != (4,) or not np.all(np.isfinite(hold)):
                raise HalError(f"activate(hold_forces = {hold_forces!r}): must be 4 finite "
                               "forces [N]")
        saturate_forces(self.plant, hold, self.applied)
        if self.enable_latency_cycles:
            self._advance(float(self.pstate[L.PS_T]) + self.enable_latency_cycles
                          * self.period_s)
        self.cycle = -1
        self._origin_ns = -1
        self._t_base = float(self.pstate[L.PS_T])
        self._tick = 0
        self.state = HalState.ACTIVE

    def read(self, t_ns: int, out_zs: np.ndarray) -> int:
        """Fill ``out_zs`` (4,) with the delayed encoder reading [m]; returns HAL_* bits."""
        state = self.state
        if state == _UNCONFIGURED or state == _FINALIZED:
            return HAL_NOT_ACTIVE
        status = HAL_OK
        active = state == _ACTIVE
        if active:
            self.cycle += 1
            k = self.cycle
            if self._faulty:
                f = self._faults
                if k == f.hal_fault_cycle:
                    out_zs[:] = self._rows[self._head]
                    return self._latch(f.hal_fault_status, f"injected HAL fault at cycle {k}: "
                                       f"{', '.join(hal_status_names(f.hal_fault_status))}")
                if 0 <= f.stale_cycle <= k < f.stale_cycle + f.stale_cycles:
                    return HAL_STALE              # out_zs keeps the previous reading
            if self.pacing == "realtime" and self._origin_ns >= 0:
                self._catch_up(t_ns)
            self.sample_time_s[0] = self._tick * self.period_s     # the plant's grid time
        elif state == _ERROR:
            status = self.error_status
        idx = self._head - self.delay_cycles
        if idx < 0:
            idx += self.delay_cycles + 1
        out_zs[...] = self._rows[idx]
        if active and self._faulty:
            f = self._faults
            k = self.cycle
            if f.jump_slider and 0 <= f.jump_cycle <= k:
                out_zs[f.jump_slider - 1] += f.jump_m
            if f.nan_slider and 0 <= f.nan_cycle <= k:
                out_zs[f.nan_slider - 1] = np.nan
        return status

    def write(self, t_ns: int, forces: np.ndarray) -> int:
        """Hold ``forces`` (4,) [N] and integrate the plant to the next cycle's time."""
        state = self.state
        if state == _UNCONFIGURED or state == _FINALIZED:
            return HAL_NOT_ACTIVE
        if state == _ACTIVE:        # saturated forces; a non-finite one latches (_advance)
            status, mode = HAL_OK, 1
            if self.pacing == "realtime":     # follow the loop's time
                if self._origin_ns < 0:
                    self._origin_ns = t_ns
                tick = (t_ns - self._origin_ns) // self.period_ns + 1
                self._tick = tick = tick if tick > self._tick else self._tick + 1
            else:                             # one period per write
                self._tick = tick = self._tick + 1
        else:                       # zero forces; the plant's clock goes on
            status, mode = (HAL_NOT_ACTIVE if state == _INACTIVE else self.error_status), -1
            self._tick = tick = self._tick + 1
        status |= self._advance(self._t_base + tick * self.period_s, forces, mode)
        self.writes += 1
        return status

    def _catch_up(self, t_ns: int) -> None:
        """Real-time pacing: when the loop skipped grid cycles, the machine went on moving with
        the forces held; integrate it up to the grid point of ``t_ns`` and take a fresh reading,
        so that the reading and the loop's ``dt`` describe the same time span."""
        tick = (t_ns - self._origin_ns) // self.period_ns
        if tick <= self._tick:
            return
        self._tick = tick
        self._advance(self._t_base + tick * self.period_s)

    def _advance(self, t_end: float, forces: np.ndarray | None = None, mode: int = 0) -> int:
        """Apply the forces (``mode`` of :func:`sim_write`), integrate the plant to ``t_end``
        and push the next reading; latches a non-finite force or a failed integration."""
        head = self._head + 1
        if head > self.delay_cycles:
            head = 0
        self._head = head
        if forces is None:
            forces = self.applied
        write = self._write_fn if forces is self._write_forces else self._bind_write(forces)
        r = write(self.model, self.plant, self.pstate, forces, mode, t_end, self._rng, self._ws,
                  self.applied, self._rows[head])
        if not r:
            return HAL_OK
        status = HAL_OK
        if r & _ST_NONFINITE and mode > 0:
            status = self._latch(HAL_BAD_VALUE, "non-finite force commanded")
        elif r & _ST_SATURATED and mode > 0:
            status = HAL_CLIPPED          # reported, not latched: the clipped force was applied
        st = r >> 16
        if st and self.state == _ACTIVE:  # the clock went on; the pose stays the last good
            status = self._latch(HAL_DEVICE_ERROR, "simulated plant: integration failed "
                                 f"({', '.join(L.status_names(st))}) at t = {t_end:.6f} s")
        return status

    def _bind_write(self, forces: np.ndarray):
        """:func:`sim_write`'s compiled entry for ``forces`` and the backend's own arrays (the
        loop passes the same forces array every cycle: no matching of ten argument types per
        write, about 0.5 us); the dispatcher when ``forces`` is of a type not compiled yet."""
        entry = compiled_entry(sim_write, (self.model, self.plant, self.pstate, forces, 1, 0.0,
                                           self._rng, self._ws, self.applied, self._rows[0]))
        self._write_fn, self._write_forces = (entry or sim_write), forces
        return self._write_fn

    def deactivate(self) -> None:
        """Zero the outputs and disable; callable in any state, idempotent, never raises.

        The simulated amplifiers are off once this returns: the stop is always confirmed.
        """
        self.applied[:] = 0.0
        if self.state in (_ACTIVE, _ERROR):
            self.state = _INACTIVE
        self.stop_confirmed, self.stop_unconfirmed_reason = True, None

    def close(self) -> None:
        """Finalise; idempotent, never raises."""
        self.applied[:] = 0.0
        self.state = HalState.FINALIZED

    # ------------------------------------------------------------------ extras
    @property
    def plant_time(self) -> float:
        """The plant's time [s]."""
        return float(self.pstate[L.PS_T])

    @property
    def plant_pose(self) -> np.ndarray:
        """The plant's true pose (3,) [m, m, rad] (a copy)."""
        return self.pstate[L.PS_Q:L.PS_Q + 3].copy()

    def info(self) -> dict:
        d = super().info()
        d.update(pacing=self.pacing, delay_cycles=self.delay_cycles, period_s=self.period_s,
                 enable_latency_cycles=self.enable_latency_cycles,
                 seed=self.seed, writes=self.writes, plant_time_s=self.plant_time,
                 faults={k: v for k, v in self.faults.__dict__.items()},
                 error=self.error, error_status=hal_status_names(self.error_status))
        return d
