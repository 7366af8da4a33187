"""``rtctl tune``: evaluate candidate gains, choose the most accurate that passes, in parallel.

Per candidate (:func:`evaluate`):

1. the gain check over the uncertainty set (:func:`rtctl.analysis.tuning.robust.robust_check`) at
   the rate and delay; a candidate that fails is not simulated;
2. the offline closed loop (:func:`rtctl.analysis.simulate.simulate_config`, as ``rtctl compare``
   runs it: the configured trajectory, lead-in, encoder noise, disturbance) for ``tune.duration_s``
   at the rate and delay against every corner of ``tune.uncertainty`` (mass, rotor inertia,
   amplifier bandwidth, viscous and Coulomb friction; the rest of the configured plant, e.g.
   its screw efficiency and force offset, stays), stopping at the first trip;
3. the score: the worst over the corners of ``max(max|e_y|, max|e_z|)`` after the transient
   (lead-in + 0.5 s) [m]; a trip, a run that ended early or a non-finite error disqualifies.

The choice (:func:`choose`) is the passing, qualified candidate with the lowest score (ties:
the lower peak force). The search (:func:`tune`): the configured gains and the coarse grid of
:mod:`rtctl.analysis.tuning.space`, then ``tune.search.refine_steps`` rounds of the 3^n - 1
neighbours of the best at half the previous log step.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

from rtctl.config.loader import config_from_dict, merge_overlay
from rtctl.analysis.tuning.robust import corner_label, corner_values, _patch, robust_check
from rtctl.analysis.tuning.space import SearchSpace, search_space

__all__ = ["Setup", "Evaluation", "evaluate", "choose", "tune", "TuneResult", "candidate_table",
           "overlay_data", "make_setup"]


@dataclass(frozen=True)
class Setup:
    """What every evaluation needs (picklable: sent once to each worker).

    ``base`` is the resolved configuration as plain data; ``rate_hz`` and ``delay`` the loop
    to design for; ``source`` names the files.
    """

    base: dict
    source: str
    rate_hz: float
    delay: int

    def config(self, gains: dict, plant_patch: dict | None = None):
        """The loaded configuration with ``gains`` (``{name: [y, z, beta]}``), the rate, the
        delay and an optional plant patch."""
        patch = {"controller": {"gains": dict(gains)}, "loop": {"rate_hz": self.rate_hz},
                 "hal": {"sim": {"delay_cycles": self.delay}}}
        data = merge_overlay(self.base, patch)
        if plant_patch:
            data = merge_overlay(data, plant_patch)
        return config_from_dict(data, self.source)


def make_setup(cfg, rate_hz: float | None = None, delay: int | None = None) -> Setup:
    """A :class:`Setup` for a loaded configuration (rate and delay default to the configured
    ``loop.rate_hz`` and ``hal.sim.delay_cycles``).

    Raises ValueError naming the value and the allowed range for a bad rate or delay.
    """
    rate = float(cfg["loop"]["rate_hz"]) if rate_hz is None else float(rate_hz)
    if not (math.isfinite(rate) and 10.0 <= rate <= 20000.0):
        raise ValueError(f"--rate = {rate_hz!r}: must be in [10, 20000] (unit Hz, as "
                         "loop.rate_hz)")
    d = int(cfg["hal"]["sim"]["delay_cycles"]) if delay is None else delay
    if isinstance(d, bool) or not (isinstance(d, int) and 0 <= d <= 10):
        raise ValueError(f"--delay = {delay!r}: must be an integer in 0..10 (cycles)")
    if rate > float(cfg["plant"]["substep_hz"]):
        raise ValueError(f"--rate = {rate:g}: must be <= plant.substep_hz = "
                         f"{cfg['plant']['substep_hz']:g} (unit Hz)")
    return Setup(cfg.to_dict(), cfg.source, rate, d)


@dataclass
class Evaluation:
    """One candidate's figures (SI units).

    ``point`` the y-axis values of the searched gains; ``gains`` their vectors; ``stage``
    ``configured``, ``grid`` or ``refine N``; ``passed`` the robust gain check; ``radius``,
    ``margin`` its largest fast-mode radius and the limit minus it; ``failed`` why it failed;
    ``worst_error`` the score [m] (``inf`` when not simulated or disqualified);
    ``worst_plant`` the corner that gave it; ``peak_force`` [N] over every corner;
    ``fault`` the first trip (``""`` none).
    """

    point: tuple
    gains: dict
    stage: str
    passed: bool
    radius: float
    margin: float
    failed: str = ""
    worst_error: float = math.inf
    worst_plant: str = ""
    peak_force: float = math.nan
    fault: str = ""
    per_plant: list = field(default_factory=list)

    @property
    def qualified(self) -> bool:
        """Passed the check, simulated on every corner without a trip, finite score."""
        return self.passed and not self.fault and math.isfinite(self.worst_error)


def evaluate(setup: Setup, point: tuple, gains: dict, stage: str = "") -> Evaluation:
    """Check, simulate and score one candidate (module docstring)."""
    from rtctl.analysis.simulate import simulate_config

    cfg = setup.config(gains)
    verdict = robust_check(cfg, setup.rate_hz, setup.delay)
    ev = Evaluation(tuple(point), gains, stage, verdict.ok, verdict.radius_fast,
                    verdict.margin, verdict.failed)
    if not verdict.ok:
        return ev
    duration = float(cfg["tune"]["duration_s"])
    worst, peak = -1.0, 0.0
    for values in corner_values(cfg):
        label = corner_label(values)
        res = simulate_config(setup.config(gains, _patch(values)), duration,
                              delay_cycles=setup.delay, stop_on_fault=True, record=False)
        m = res.metrics
        err = max(m.max_abs_ey, m.max_abs_ez)
        peak = max(peak, float(m.peak_force.max()))
        ev.per_plant.append((label, err, float(m.peak_force.max())))
        expected = int(round(duration * setup.rate_hz))
        if m.first_fault is not None or m.cycles < expected:
            names = ",".join(m.first_fault["names"]) if m.first_fault else "ended early"
            t = m.first_fault["t"] if m.first_fault else m.cycles / setup.rate_hz
            ev.fault = f"{names} at {t:.3f} s ({label})"
            break
        if not math.isfinite(err):
            ev.fault = f"non-finite error ({label})"
            break
        if err > worst:
            worst, ev.worst_plant = err, label
    ev.peak_force = peak
    if not ev.fault:
        ev.worst_error = worst
    return ev


def choose(evaluations: list[Evaluation]) -> Evaluation | None:
    """The qualified candidate with the lowest score (ties: lower peak force); None if none."""
    ok = [e for e in evaluations if e.qualified]
    if not ok:
        return None
    return min(ok, key=lambda e: (e.worst_error, e.peak_force))


# ----------------------------------------------------------------------------- parallel runs
_WORKER_SETUP: Setup | None = None


def _init_worker(setup: Setup) -> None:
    global _WORKER_SETUP
    _WORKER_SETUP = setup
    from rtctl.logs import configure_logging   # the lead-in warning of every run: not here
    configure_logging(level="error", force=True)


def _run_one(point, gains, stage):
    return evaluate(_WORKER_SETUP, point, gains, stage)


def _context():
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods else "spawn")


def default_jobs() -> int:
    """The number of local cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


@dataclass
class TuneResult:
    """All evaluations in the order they were made, and the choice (None: nothing passed)."""

    setup: Setup
    space: SearchSpace
    evaluations: list
    chosen: Evaluation | None


def _progress_printer(stream):
    def show(stage: str, done: int, total: int, passed: int) -> None:
        stream.write(f"tune: {stage} {done}/{total} candidates, {passed} passed\n")
        stream.flush()
    return show


def tune(cfg, rate_hz: float | None = None, delay: int | None = None, jobs: int | None = None,
         progress=None) -> TuneResult:
    """Design the gains of ``cfg``'s law for a rate and a delay (module docstring).

    Parameters
    ----------
    cfg : a loaded Config (its ``tune`` section: ranges, uncertainty, margin).
    rate_hz, delay : the loop [Hz], [cycles]; default the configured ones.
    jobs : worker processes (default: the local cores).
    progress : callable ``(stage, done, total, passed)`` or None (a line on stderr).

    Raises
    ------
    ValueError
        For a bad rate, delay, search range or controller type (the message names it).
    """
    setup = make_setup(cfg, rate_hz, delay)
    space = search_space(cfg)
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise ValueError(f"--jobs = {jobs}: must be >= 1")
    show = progress if progress is not None else _progress_printer(sys.stderr)
    evaluations: list[Evaluation] = []
    seen: set = set()

    with ProcessPoolExecutor(max_workers=jobs, mp_context=_context(), initializer=_init_worker,
                             initargs=(setup,)) as pool:
        def run(points, stage):
            todo = [p for p in dict.fromkeys(points) if p not in seen]
            seen.update(todo)
            futures = [pool.submit(_run_one, p, space.gains(p), stage) for p in todo]
            done = passed = 0
            every = max(1, len(todo) // 10)
            batch = []
            for fut in as_completed(futures):
                ev = fut.result()
                batch.append(ev)
                done += 1
                passed += ev.passed
                if done % every == 0 or done == len(todo):
                    show(stage, done, len(todo), passed)
            order = {p: i for i, p in enumerate(todo)}
            batch.sort(key=lambda e: order[e.point])
            evaluations.extend(batch)

        run([space.configured], "configured")
        run(space.grid(), "grid")
        for r in range(1, int(cfg["tune"]["search"]["refine_steps"]) + 1):
            best = choose(evaluations)
            if best is None:
                break
            run(space.neighbours(best.point, r), f"refine {r}")
    return TuneResult(setup, space, evaluations, choose(evaluations))


# ----------------------------------------------------------------------------- output
def candidate_table(result: TuneResult, limit: int | None = None) -> str:
    """The candidates as a text table: gains, radius and margin, worst max error [mm], peak
    force [N], verdict; the chosen one marked ``*``. Sorted: qualified by score, then the
    rest by radius. ``limit`` keeps that many rows (the chosen and configured are kept)."""
    dims = result.space.dims
    head = (" ".join(f"{d.gain + ' [' + d.unit + ']':>14}" for d in dims)
            + f"{'radius':>9}{'margin':>9}{'worst max|e| mm':>16}{'peak|F| N':>10}  "
              "stage / verdict")
    rows = sorted(result.evaluations, key=lambda e: (not e.qualified, e.worst_error, e.radius))
    if limit is not None and len(rows) > limit:
        keep = rows[:limit]
        keep += [e for e in rows[limit:] if e is result.chosen or e.stage == "configured"]
        rows = keep
    lines = [head]
    for e in rows:
        mark = "*" if e is result.chosen else " "
        gains = " ".join(f"{v:>14g}" for v in e.point)
        err = f"{1e3 * e.worst_error:>16.4f}" if math.isfinite(e.worst_error) else f"{'-':>16}"
        force = f"{e.peak_force:>10.0f}" if math.isfinite(e.peak_force) else f"{'-':>10}"
        if not e.passed:
            verdict = "gain check: " + e.failed
        elif e.fault:
            verdict = "trip: " + e.fault
        else:
            verdict = f"ok (worst: {e.worst_plant})"
        lines.append(f"{mark}{gains[1:]}{e.radius:>9.5f}"
                     f"{e.margin:>+9.5f}{err}{force}  {e.stage}: {verdict}")
    return "\n".join(lines)


def overlay_data(result: TuneResult) -> dict:
    """The overlay of the chosen gains (with the law, rate and delay they were designed for)."""
    e = result.chosen
    if e is None:
        raise ValueError("no candidate passed: there is no overlay to write")
    c = result.setup.base["controller"]
    return {"controller": {"type": c["type"], "law": c["law"], "gains": dict(e.gains)},
            "loop": {"rate_hz": result.setup.rate_hz},
            "hal": {"sim": {"delay_cycles": result.setup.delay}}}
