"""Sampled-data stability check of the controller gains at the loop rate and measurement delay.

Method
------
For each pose ``p`` of ``gain_check.poses`` the controller holds ``p`` (trajectory kind
``hold``) on the nominal machine (the ``machine`` model; no friction, disturbance, noise,
quantisation or force saturation), so the equilibrium is ``q = p, qdot = 0`` with the
gravity forces. The *one-cycle map* of the loop as it runs (:mod:`rtctl.analysis.simulate`) is::

    x_k = [q, qd (plant) | q_prev, qdot_filt (velocity estimator) | zs_{k-1} .. zs_{k-d} (delay)
           | q_hat, a_hat (tracker only; its v_hat is qdot_filt) | tau_hat (adaptive SMC only)
           | F_amp (the amplifiers' lag, when machine.drive_train has a finite bandwidth)]
    zs_k = IK(q_k);  F_k = control_step(zs_{k-d}, ...);  plant_step over one period, F_k held

and it is linearised by central finite differences around the equilibrium (zero-order hold,
RK4 plant, the real compiled ``control_step``). The spectral radius of that Jacobian is
compared with ``gain_check.max_spectral_radius``.

Choices made for the linearisation (and why):

* The drive train is the machine's (``machine.drive_train``): the reflected rotor inertia is in
  M and C of both the plant and the controller, the plant's screw efficiency and force offset
  are the ones the feedforward inverts (so they cancel), and the amplifiers' first-order lag
  is part of the plant (four states, exact over each period). Friction is left out of the
  plant (it only damps) and its feedforward uses the reference velocity, which is zero at a
  hold, so it has no linear term. What the check does not cover: a plant whose drive train
  differs from the model (see ``rtctl compare`` and docs/control.md).

* ``rho`` is held at its equilibrium 0 and left out of the state: it enters the command only
  through ``k_w ||rho|| sw(s)`` (or ``|rho_i|``), which has no first-order term at ``rho = 0``,
  and its own modes are ``exp(k_f dt) < 1`` (``k_f < 0`` is enforced by the schema).
  So the weighted-integral switching term has no linear effect, with ``sgn`` or ``sat``.
* The conventional SMC's constant switching term is kept through the boundary layer when
  ``controller.switching = sat`` (linear gain ``k_sw / phi``) and dropped for ``sgn``
  (discontinuous; its effect is a limit cycle, not a linear mode).
* The adaptive estimate ``tau_hat`` is part of the state (adaptive SMC only), and so is the
  tracker's ``q_hat, a_hat`` (``velocity_estimator.kind = tracker``; equilibrium ``q_hat = p``,
  ``a_hat = 0``).
* The sync matrix depends on the tangent angle; the check takes the worst of
  ``alpha = 0, pi/4, pi/2, 3pi/4`` (``sigma`` has period pi in ``alpha``).

Verdict. Every continuous-time closed-loop pole ``lambda`` appears as ``z = exp(lambda dt)``,
so slow modes (the adaptation, the printed law's force-level error mode ``-k A / M`` of a few
1/s) sit just inside the unit circle at any rate and creep towards 1 as the rate rises: a
plain ``radius < max_spectral_radius`` would reject fast loops for modes that sampling does
not affect. The eigenvalues are therefore split:

* *fast modes*, ``|z - 1| >= SLOW_MODE_RADIUS`` (0.01: they change by more than 1 % per
  cycle), which is where sampling and delay act: they must satisfy
  ``|z| < gain_check.max_spectral_radius``;
* *slow modes*, ``|z - 1| < 0.01`` (continuous-time poles slower than about 1 % of the rate):
  they must be stable, ``|z| < 1``.

The plain spectral radius is reported too. :func:`minimum_stable_rate` scans the rate on a
logarithmic grid over 10 Hz .. 20 kHz and bisects the first passing interval (0.1 %).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rtctl.model import layout as L
from rtctl.model.controllers import GAIN_SLOTS, law_of
from rtctl.control.core import control_step
from rtctl.model.kinematics import inverse_kinematics
from sim_hal.plant import plant_step

__all__ = ["GainReport", "PoseCheck", "GainCheckError", "check_gains", "minimum_stable_rate",
           "enforce_gain_check", "loop_jacobian", "classify_modes", "LoopModel",
           "SLOW_MODE_RADIUS"]

ALPHAS = (0.0, 0.25 * math.pi, 0.5 * math.pi, 0.75 * math.pi)
RATE_MIN_HZ = 10.0
RATE_MAX_HZ = 20000.0
SLOW_MODE_RADIUS = 0.01   # eigenvalues with |z - 1| below this are slow modes


class GainCheckError(ValueError):
    """The gains are not stable (with margin) at the configured rate and delay."""


@dataclass
class PoseCheck:
    """One pose of the check (worst tangent angle).

    Attributes
    ----------
    pose : (y, z, beta) [m, m, rad]; alpha : the worst tangent angle [rad];
    radius : plain spectral radius of the one-cycle map;
    radius_fast : largest |z| of the fast modes (0 if none), gated by max_spectral_radius;
    radius_slow : largest |z| of the slow modes (0 if none), must be < 1.
    """

    pose: tuple
    alpha: float
    radius: float
    radius_fast: float
    radius_slow: float

    def passes(self, limit: float) -> bool:
        return self.radius_fast < limit and self.radius_slow < 1.0


@dataclass
class GainReport:
    """Result of :func:`check_gains`.

    Attributes
    ----------
    rate_hz, delay_cycles : the loop checked; max_spectral_radius : the limit;
    controller : str, the controller and its options; poses : list of PoseCheck;
    min_rate_hz : float or None (filled by :func:`enforce_gain_check` on failure).
    """

    rate_hz: float
    delay_cycles: int
    max_spectral_radius: float
    controller: str
    poses: list = field(default_factory=list)
    min_rate_hz: float | None = None

    @property
    def radius(self) -> float:
        """Largest gated (fast-mode) radius over the poses."""
        return max(p.radius_fast for p in self.poses)

    @property
    def worst(self) -> PoseCheck:
        """The failing pose with the largest fast-mode radius (or that pose if none fails)."""
        failing = [p for p in self.poses if not p.passes(self.max_spectral_radius)]
        return max(failing or self.poses, key=lambda p: (p.radius_fast, p.radius_slow))

    @property
    def ok(self) -> bool:
        """True when every pose passes."""
        return all(p.passes(self.max_spectral_radius) for p in self.poses)

    def table(self) -> str:
        """The report as a text table."""
        rows = [f"gain check: {self.controller}, rate {self.rate_hz:g} Hz, delay "
                f"{self.delay_cycles} cycle(s), limit {self.max_spectral_radius:g} on fast modes",
                f"{'pose [m, m, rad]':<26}{'alpha [deg]':>12}{'radius':>11}{'fast':>11}"
                f"{'slow':>11}  verdict"]
        for p in self.poses:
            pose = "[" + ", ".join(f"{v:+.3f}" for v in p.pose) + "]"
            verdict = "ok" if p.passes(self.max_spectral_radius) else "UNSTABLE"
            rows.append(f"{pose:<26}{math.degrees(p.alpha):>12.1f}{p.radius:>11.6f}"
                        f"{p.radius_fast:>11.6f}{p.radius_slow:>11.6f}  {verdict}")
        if self.min_rate_hz is not None:
            rows.append(f"minimum stable rate: {self.min_rate_hz:.0f} Hz")
        return "\n".join(rows)


class LoopModel:
    """The arrays of the linearised loop for one configuration (built once, for every rate).

    Parameters
    ----------
    cfg : a loaded Config. The controller runs its configured law on the ``machine`` model;
        the plant is the same model without friction, disturbance, encoder noise or
        quantisation and without force saturation or trip limits.
    """

    def __init__(self, cfg):
        from rtctl.config.build import build_core_arrays
        arrays = build_core_arrays(cfg)
        self.params = np.array(arrays.params, dtype=np.float64)
        self.opts = np.array(arrays.opts, dtype=np.int64)
        self.opts[L.OPT_TRAJ] = L.TRAJ_KIND_HOLD
        lim = L.OFF_LIMITS
        self.params[lim + L.LIM_FTRIP:lim + L.LIM_FTRIP + 4] = np.inf
        law = law_of(self.opts[L.OPT_CONTROLLER])  # how this law is linearised
        if self.opts[L.OPT_SWITCH] == L.SWITCH_SGN:
            for key in law.gain_check.zero_with_sgn:
                g = L.OFF_GAINS + GAIN_SLOTS[key]
                self.params[g:g + 3] = 0.0
        self.model = np.array(self.params[L.OFF_MODEL:L.OFF_MODEL + L.MODEL_SIZE])
        self.plant = np.zeros(L.PL_SIZE)
        self.plant[L.PL_FSAT:L.PL_FSAT + 4] = np.inf
        self.plant[L.PL_VEPS] = 1e-3
        self.plant[L.PL_DT_SUB] = 1.0 / float(cfg["plant"]["substep_hz"])
        drv = self.params[L.OFF_DRIVE:L.OFF_DRIVE + L.DRV_SIZE]   # the machine's drive train
        self.plant[L.PL_ETA:L.PL_ETA + 4] = drv[L.DRV_ETA:L.DRV_ETA + 4]
        self.plant[L.PL_FOFF:L.PL_FOFF + 4] = drv[L.DRV_FOFF:L.DRV_FOFF + 4]
        self.plant[L.PL_AMP_BW:L.PL_AMP_BW + 4] = drv[L.DRV_AMP_BW:L.DRV_AMP_BW + 4]
        self.lag = bool(np.any(np.isfinite(drv[L.DRV_AMP_BW:L.DRV_AMP_BW + 4])))
        self.adaptive = "tau_hat" in law.gain_check.state
        self.tracker = int(self.opts[L.OPT_VEL_EST]) == L.VEL_TRACK
        self.cstate = np.zeros(L.CS_SIZE)
        self.pstate = np.zeros(L.PS_SIZE)
        self.inp = np.zeros(L.IN_SIZE)
        self.ws = np.zeros(L.WS_SIZE)
        self.pws = np.zeros(L.WS_SIZE)
        self.out = np.zeros(L.OUT_SIZE)
        self.zs = np.zeros(4)
        c = cfg["controller"]
        self.label = law.gain_check.label.format(
            type=c["type"], law=c["law"], sigma=c["sigma"], switching=c["switching"],
            velocity=c["velocity_estimator"]["kind"])

    def size(self, delay: int) -> int:
        """Length of the state vector for ``delay`` cycles."""
        return (12 + 4 * delay + (6 if self.tracker else 0) + (3 if self.adaptive else 0)
                + (4 if self.lag else 0))

    def hold(self, pose) -> np.ndarray:
        """Hold ``pose`` (3,); returns its slider positions (4,); ValueError if outside."""
        pose = np.asarray(pose, dtype=np.float64)
        self.cstate[L.CS_START + L.START_P0:L.CS_START + L.START_P0 + 3] = pose
        zs = np.zeros(4)
        st = inverse_kinematics(self.model, pose, zs)
        if st != L.ST_OK:
            raise ValueError(f"gain_check.poses entry {pose.tolist()}: outside the workspace "
                             f"({', '.join(L.status_names(st))})")
        return zs

    def step(self, x, pose, alpha: float, dt: float, delay: int) -> np.ndarray:
        """The one-cycle map (module docstring) from state ``x``; returns the next state.

        ``x = [q (3), qd (3), q_prev (3), qdot_filt (3), zs_{k-1} .. zs_{k-d} (4 d), q_hat (3),
        a_hat (3) (tracker only), tau_hat (3, adaptive SMC only), F_amp (4, amplifier lag
        only)]``.
        """
        cs, ps = self.cstate, self.pstate
        cs[:L.CS_START] = 0.0                  # the run's start: the held pose, at t0 = 0
        cs[L.CS_QPREV:L.CS_QPREV + 3] = x[6:9]
        cs[L.CS_QDOT:L.CS_QDOT + 3] = x[9:12]
        cs[L.CS_QFK:L.CS_QFK + 3] = pose
        cs[L.CS_INIT] = 1.0
        cs[L.CS_ALPHA] = alpha
        o = 12 + 4 * delay
        t = o + (6 if self.tracker else 0)      # tau_hat
        if self.tracker:
            cs[L.CS_QHAT:L.CS_QHAT + 3] = x[o:o + 3]
            cs[L.CS_AHAT:L.CS_AHAT + 3] = x[o + 3:o + 6]
        if self.adaptive:
            cs[L.CS_TAUHAT:L.CS_TAUHAT + 3] = x[t:t + 3]
        inverse_kinematics(self.model, np.ascontiguousarray(x[0:3]), self.zs)
        self.inp[0:4] = self.zs if delay == 0 else x[o - 4:o]
        self.inp[L.IN_T] = 0.0
        self.inp[L.IN_DT] = dt
        control_step(self.params, self.opts, cs, self.inp, self.ws, self.out)
        ps[0:6] = x[0:6]
        ps[L.PS_T] = 0.0
        a = t + (3 if self.adaptive else 0)     # F_amp
        if self.lag:
            ps[L.PS_FAMP:L.PS_FAMP + 4] = x[a:a + 4]
        plant_step(self.model, self.plant, ps, self.out[L.OUT_F:L.OUT_F + 4], dt, self.pws)
        nxt = np.empty_like(x)
        nxt[0:6] = ps[0:6]
        nxt[6:9] = cs[L.CS_QPREV:L.CS_QPREV + 3]
        nxt[9:12] = cs[L.CS_QDOT:L.CS_QDOT + 3]
        if delay:
            nxt[12:16] = self.zs
            nxt[16:o] = x[12:o - 4]
        if self.tracker:
            nxt[o:o + 3] = cs[L.CS_QHAT:L.CS_QHAT + 3]
            nxt[o + 3:o + 6] = cs[L.CS_AHAT:L.CS_AHAT + 3]
        if self.adaptive:
            nxt[t:t + 3] = cs[L.CS_TAUHAT:L.CS_TAUHAT + 3]
        if self.lag:
            nxt[a:a + 4] = ps[L.PS_FAMP:L.PS_FAMP + 4]
        return nxt


def loop_jacobian(lm: LoopModel, pose, alpha: float, rate_hz: float, delay: int) -> np.ndarray:
    """Central-difference Jacobian (n, n) of the one-cycle map at the equilibrium of ``pose``.

    Steps: 1e-7 m (rad) for positions and readings, 1e-5 m/s for velocities, 1e-3 m/s^2 for
    the tracker's acceleration, 1e-3 N for ``tau_hat`` and the amplifier forces (whose
    equilibrium is the hold command).
    """
    pose = np.asarray(pose, dtype=np.float64)
    zs = lm.hold(pose)
    dt = 1.0 / rate_hz
    n = lm.size(delay)
    x0 = np.zeros(n)
    x0[0:3] = pose
    x0[6:9] = pose
    for j in range(delay):
        x0[12 + 4 * j:16 + 4 * j] = zs
    step = np.full(n, 1e-7)
    step[3:6] = step[9:12] = 1e-5
    if lm.tracker:
        o = 12 + 4 * delay
        x0[o:o + 3] = pose                  # q_hat = q at the equilibrium, a_hat = 0
        step[o + 3:o + 6] = 1e-3
    a = 12 + 4 * delay + (6 if lm.tracker else 0)
    if lm.adaptive:
        step[a:a + 3] = 1e-3
        a += 3
    if lm.lag:
        lm.step(x0, pose, alpha, dt, delay)    # the command at the equilibrium
        x0[a:a + 4] = lm.out[L.OUT_F:L.OUT_F + 4]
        step[a:a + 4] = 1e-3
    jac = np.empty((n, n))
    for i in range(n):
        xp, xm = x0.copy(), x0.copy()
        xp[i] += step[i]
        xm[i] -= step[i]
        jac[:, i] = (lm.step(xp, pose, alpha, dt, delay)
                     - lm.step(xm, pose, alpha, dt, delay)) / (2.0 * step[i])
    return jac


def classify_modes(jac) -> tuple[float, float, float]:
    """``(radius, radius_fast, radius_slow)`` of the eigenvalues of ``jac`` (module docstring)."""
    z = np.linalg.eigvals(jac)
    mag = np.abs(z)
    slow = np.abs(z - 1.0) < SLOW_MODE_RADIUS
    fast_r = float(mag[~slow].max()) if (~slow).any() else 0.0
    slow_r = float(mag[slow].max()) if slow.any() else 0.0
    return float(mag.max()), fast_r, slow_r


def _resolve(cfg, delay_cycles):
    if delay_cycles is None:
        delay_cycles = int(cfg["hal"]["sim"]["delay_cycles"])
    if isinstance(delay_cycles, bool) or not (
            isinstance(delay_cycles, (int, np.integer)) and 0 <= delay_cycles <= 10):
        raise ValueError(f"delay_cycles = {delay_cycles!r}: must be an integer in 0..10")
    return int(delay_cycles)


def _pose_check(lm, pose, rate_hz, delay) -> PoseCheck:
    best = None
    for a in (ALPHAS if lm.adaptive else (0.0,)):
        r, rf, rs = classify_modes(loop_jacobian(lm, pose, a, rate_hz, delay))
        key = (rf, rs)
        if best is None or key > best[0]:
            best = (key, PoseCheck(tuple(float(v) for v in pose), a, r, rf, rs))
    return best[1]


def _passes(lm, poses, rate_hz, delay, limit) -> bool:
    return all(_pose_check(lm, p, rate_hz, delay).passes(limit) for p in poses)


def check_gains(cfg, delay_cycles: int | None = None, rate_hz: float | None = None) -> GainReport:
    """Linearised sampled-loop stability at every ``gain_check.poses`` entry.

    Parameters
    ----------
    cfg : a loaded Config.
    delay_cycles : measurement delay [cycles] (default ``hal.sim.delay_cycles``).
    rate_hz : loop rate [Hz] (default ``loop.rate_hz``).

    Returns
    -------
    GainReport
    """
    delay = _resolve(cfg, delay_cycles)
    rate = float(cfg["loop"]["rate_hz"]) if rate_hz is None else float(rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate_hz = {rate_hz!r}: must be > 0 (unit Hz)")
    lm = LoopModel(cfg)
    report = GainReport(rate, delay, float(cfg["gain_check"]["max_spectral_radius"]), lm.label)
    for pose in cfg["gain_check"]["poses"]:
        report.poses.append(_pose_check(lm, pose, rate, delay))
    return report


def minimum_stable_rate(cfg, delay_cycles: int | None = None) -> float:
    """Lowest loop rate [Hz] in 10 Hz .. 20 kHz at which the check passes (``inf``: none).

    Logarithmic scan (24 points), then bisection of the first passing interval to 0.1 %.
    """
    delay = _resolve(cfg, delay_cycles)
    lm = LoopModel(cfg)
    poses = list(cfg["gain_check"]["poses"])
    limit = float(cfg["gain_check"]["max_spectral_radius"])
    grid = np.geomspace(RATE_MIN_HZ, RATE_MAX_HZ, 24)
    prev = None
    for f in grid:
        if _passes(lm, poses, f, delay, limit):
            break
        prev = f
    else:
        return math.inf
    if prev is None:
        return float(grid[0])
    lo, hi = float(prev), float(f)
    while hi / lo > 1.001:
        mid = math.sqrt(lo * hi)
        if _passes(lm, poses, mid, delay, limit):
            hi = mid
        else:
            lo = mid
    return hi


def enforce_gain_check(cfg, delay_cycles: int | None = None) -> GainReport | None:
    """Run :func:`check_gains`; raise :class:`GainCheckError` when it fails.

    Returns the report, or None when ``gain_check.enabled`` is false (nothing is checked).

    Raises
    ------
    GainCheckError
        Naming the radius, the pose and the minimum stable rate.
    """
    if not cfg["gain_check"]["enabled"]:
        return None
    report = check_gains(cfg, delay_cycles)
    if report.ok:
        return report
    report.min_rate_hz = minimum_stable_rate(cfg, report.delay_cycles)
    w = report.worst
    if w.radius_fast >= report.max_spectral_radius:
        what = (f"spectral radius {w.radius_fast:.6f} of the fast modes is not below "
                f"gain_check.max_spectral_radius = {report.max_spectral_radius:g}")
    else:
        what = f"a slow mode is unstable (spectral radius {w.radius_slow:.6f} >= 1)"
    raise GainCheckError(
        f"gain check failed for {report.controller} at {report.rate_hz:g} Hz with "
        f"{report.delay_cycles} cycle(s) of measurement delay: {what} at pose "
        f"{list(w.pose)} (tangent angle {math.degrees(w.alpha):.0f} deg); minimum stable rate "
        f"{report.min_rate_hz:.0f} Hz. Raise loop.rate_hz, choose controller.law = reaching, "
        f"or lower the gains")
