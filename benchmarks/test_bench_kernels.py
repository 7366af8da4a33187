"""Per-kernel and fused per-cycle latency, against a plain-NumPy step measured in the same run.

Inputs are the cycles of a recorded closed loop (``closed_loop`` fixture: the default
configuration on the simulated plant, lead-in then the circle): every round replays one
recorded cycle with its own state, so the kernels run the nominal path of a real run.

* ``test_numpy_twin_matches_kernel``: the NumPy step (``numpy_step.py``) gives the kernel's
  forces, signals, status and next state on every recorded cycle: the reference computes the
  same step.
* ``test_kernel``: FK, dynamics, control law and allocation, each called alone from Python
  (dispatch included), against the matching NumPy piece.
* ``test_fused_step``: ``control_step`` (median <= 2 us at 2 kHz, >= 20x faster than NumPy);
  its body is also timed inside a compiled replay loop to split dispatch from compute.
* ``test_fused_step_infeasible``: the bounded worst case (allocation infeasible).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

import numpy_step as nps
from report import (FUSED_SPEEDUP_MIN, KERNEL_SPEEDUP_MIN, RESULTS, assert_budget, figures_from,
                    sample_calls)
from rtctl.model import layout as L
from rtctl.model._jit import kernel
from rtctl.control.allocation import ALLOC_WS_SIZE, allocate_bounded
from rtctl.control.laws import LAW_WS_MIN, control_law
from rtctl.control.core import control_step
from rtctl.model.dynamics import dynamics_terms
from rtctl.model.kinematics import forward_kinematics, jacobian

KERNEL_ROUNDS = 9000     # three passes over the 3000 recorded cycles
NUMPY_ROUNDS = 1500
FUSED_ROUNDS = 15000


@kernel
def replay_steps(params, opts, cstates, inps, start, stop, cstate, ws, out):
    """Run ``control_step`` on recorded cycles ``start .. stop - 1`` (state row k, input row k).

    A compiled loop: the per-call time it gives has no Python dispatch in it. Returns the OR
    of the statuses.
    """
    st = 0
    for k in range(start, stop):
        for j in range(cstate.shape[0]):
            cstate[j] = cstates[k, j]
        st |= control_step(params, opts, cstate, inps[k], ws, out)
    return st


@kernel
def _noop6(params, opts, cstate, inp, ws, out):
    """The fused step's argument list and nothing else: the cost of a Python -> numba call."""
    return 0


@kernel
def _loop_fk(model, zs, weights, guess, max_iter, tol, ws, pose, info):
    st = 0
    for k in range(zs.shape[0]):
        st |= forward_kinematics(model, zs[k], weights, guess[k], max_iter, tol, ws, pose, info)
    return st


@kernel
def _loop_dynamics(model, q, qdot, M, C, G):
    st = 0
    for k in range(q.shape[0]):
        st |= dynamics_terms(model, q[k], qdot[k], M, C, G)
    return st


@kernel
def _loop_law(gains, opts, rho, tau_hat, qd, qd_dot, qd_ddot, q, qdot, alpha, M, C, G, ws, A, e,
              s, tau):
    st = 0
    for k in range(q.shape[0]):
        st |= control_law(gains, opts, rho[k], tau_hat[k], qd[k], qd_dot[k], qd_ddot[k], q[k],
                          qdot[k], alpha[k], M[k], C[k], G[k], ws, A, e, s, tau)
    return st


@kernel
def _loop_allocation(J, tau, fmin, fmax, preload, ws, F, info):
    st = 0
    for k in range(J.shape[0]):
        st |= allocate_bounded(J[k], tau[k], fmin, fmax, preload, ws, F, info)
    return st


@kernel
def _loop_reshape(ws, n):
    """``n`` views ``ws[0:9].reshape((3, 3))``, as the kernels carve their matrices."""
    acc = 0.0
    for _ in range(n):
        m = ws[0:9].reshape((3, 3))
        acc += m[1, 1]
    return acc


class Cycles:
    """Per-cycle inputs of every kernel, from the recorded closed loop (C-contiguous rows)."""

    def __init__(self, rec) -> None:
        core = rec.core
        self.params, self.opts = core.params, core.opts
        self.model = np.ascontiguousarray(core.model)
        self.gains = np.ascontiguousarray(core.params[L.OFF_GAINS:L.OFF_GAINS + L.GAIN_SIZE])
        self.lim = np.ascontiguousarray(core.params[L.OFF_LIMITS:L.OFF_LIMITS + L.LIM_SIZE])
        self.n = rec.inp.shape[0]
        cols = lambda a, i, k: np.ascontiguousarray(a[:, i:i + k])  # noqa: E731
        self.inp, self.cst, self.out = rec.inp, rec.cstate, rec.out
        self.zs = cols(rec.inp, L.IN_ZS, 4)
        self.guess = cols(rec.cstate, L.CS_QFK, 3)
        self.rho = cols(rec.cstate, L.CS_RHO, 3)
        self.tau_hat = cols(rec.cstate, L.CS_TAUHAT, 3)
        self.q, self.qdot = cols(rec.out, L.SIG_Q, 3), cols(rec.out, L.SIG_QDOT, 3)
        self.qd, self.qd_dot = cols(rec.out, L.SIG_QD, 3), cols(rec.out, L.SIG_QD_DOT, 3)
        self.qd_ddot, self.tau = cols(rec.out, L.SIG_QD_DDOT, 3), cols(rec.out, L.SIG_TAU, 3)
        self.alpha = rec.out[:, L.SIG_ALPHA].copy()
        self.M, self.C = np.zeros((self.n, 3, 3)), np.zeros((self.n, 3, 3))
        self.G, self.J = np.zeros((self.n, 3)), np.zeros((self.n, 4, 3))
        for k in range(self.n):
            dynamics_terms(self.model, self.q[k], self.qdot[k], self.M[k], self.C[k], self.G[k])
            jacobian(self.model, self.q[k], self.J[k])
        self.fmin = np.ascontiguousarray(self.lim[L.LIM_FMIN:L.LIM_FMIN + 4])
        self.fmax = np.ascontiguousarray(self.lim[L.LIM_FMAX:L.LIM_FMAX + 4])
        self.preload = np.ascontiguousarray(self.lim[L.LIM_PRELOAD:L.LIM_PRELOAD + 4])
        self.max_iter, self.tol = float(self.lim[L.LIM_FK_ITER]), float(self.lim[L.LIM_FK_TOL])
        self.weights = np.ones(4)
        # scratch and outputs shared by the calls (as in the loop)
        self.ws = np.zeros(L.WS_SIZE)
        self.ws_law, self.ws_alloc = np.zeros(LAW_WS_MIN), np.zeros(ALLOC_WS_SIZE)
        self.o_pose, self.o_info = np.zeros(3), np.zeros(2)
        self.o_M, self.o_C, self.o_G = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3)
        self.o_A, self.o_e = np.zeros((3, 3)), np.zeros(3)
        self.o_s, self.o_tau = np.zeros(3), np.zeros(3)
        self.o_F = np.zeros(4)

    # one (kernel, kernel args of cycle k, numpy piece, numpy args of cycle k) per stage
    def fk(self, k):
        return ((self.model, self.zs[k], self.weights, self.guess[k], self.max_iter, self.tol,
                 self.ws, self.o_pose, self.o_info),
                (self.model, self.zs[k], self.weights, self.guess[k], self.max_iter, self.tol))

    def dynamics(self, k):
        return ((self.model, self.q[k], self.qdot[k], self.o_M, self.o_C, self.o_G),
                (self.model, self.q[k], self.qdot[k]))

    def control_law(self, k):
        common = (self.gains, self.opts, self.rho[k], self.tau_hat[k], self.qd[k], self.qd_dot[k],
                  self.qd_ddot[k], self.q[k], self.qdot[k], float(self.alpha[k]), self.M[k],
                  self.C[k], self.G[k])
        return (common + (self.ws_law, self.o_A, self.o_e, self.o_s, self.o_tau), common)

    def allocation(self, k):
        return ((self.J[k], self.tau[k], self.fmin, self.fmax, self.preload, self.ws_alloc,
                 self.o_F, self.o_info),
                (self.lim, self.opts, self.J[k], self.tau[k]))


STAGES = {
    "fk": (forward_kinematics, nps.forward_kinematics),
    "dynamics": (dynamics_terms, nps.dynamics),
    "control_law": (control_law, nps.control_law),
    "allocation": (allocate_bounded, nps.allocate),
}


@pytest.fixture(scope="module")
def cycles(closed_loop) -> Cycles:
    return Cycles(closed_loop)


def _cycler(n: int, make):
    """A pedantic ``setup``: the arguments of cycle 0, 1, ..., n - 1, 0, ... in turn."""
    state = {"k": -1}

    def setup():
        state["k"] = (state["k"] + 1) % n
        return make(state["k"]), {}
    return setup


# ----------------------------------------------------------------------------- the reference
def test_numpy_twin_matches_kernel(cycles):
    """The NumPy step and the kernel agree on every recorded cycle (forces, signals, state)."""
    c = cycles
    worst_out = worst_state = 0.0
    for k in range(c.n):
        cs_k, cs_n = c.cst[k].copy(), c.cst[k].copy()
        out_k, out_n = np.zeros(L.OUT_SIZE), np.zeros(L.OUT_SIZE)
        st_k = control_step(c.params, c.opts, cs_k, c.inp[k].copy(), c.ws, out_k)
        st_n = nps.numpy_control_step(c.params, c.opts, cs_n, c.inp[k].copy(), out_n)
        assert st_k == st_n, f"cycle {k}: status {st_k} (kernel) != {st_n} (NumPy)"
        worst_out = max(worst_out, float(np.max(np.abs(out_k - out_n) / (1.0 + np.abs(out_k)))))
        worst_state = max(worst_state, float(np.max(np.abs(cs_k - cs_n) / (1.0 + np.abs(cs_k)))))
    RESULTS.add_figure("numpy_twin_agreement", max_rel_out=worst_out, max_rel_state=worst_state,
                       cycles=c.n)
    assert worst_out < 1e-8, f"NumPy step and kernel outputs differ by {worst_out:.3g} (relative)"
    assert worst_state < 1e-8, f"next states differ by {worst_state:.3g} (relative)"


def test_numpy_pieces_match_kernels(cycles):
    """Each NumPy piece gives its kernel's result (sampled cycles)."""
    c = cycles
    for k in range(0, c.n, 97):
        kargs, nargs = c.fk(k)
        forward_kinematics(*kargs)
        st, pose, res, _ = nps.forward_kinematics(*nargs)
        np.testing.assert_allclose(pose, c.o_pose, rtol=0, atol=1e-12)
        kargs, nargs = c.dynamics(k)
        dynamics_terms(*kargs)
        _, M, C, G = nps.dynamics(*nargs)
        for a, b in ((M, c.o_M), (C, c.o_C), (G, c.o_G)):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-9)
        kargs, nargs = c.control_law(k)
        control_law(*kargs)
        _, _, _, _, tau = nps.control_law(*nargs)
        np.testing.assert_allclose(tau, c.o_tau, rtol=1e-9, atol=1e-6)
        kargs, nargs = c.allocation(k)
        allocate_bounded(*kargs)
        _, F, _ = nps.allocate(*nargs)
        np.testing.assert_allclose(F, c.o_F, rtol=1e-9, atol=1e-6)


# ----------------------------------------------------------------------------- kernels alone
@pytest.mark.parametrize("stage", list(STAGES))
def test_kernel(bench, cycles, stage):
    """One kernel called from Python on recorded cycles; budget and speed-up over NumPy."""
    fn, ref = STAGES[stage]
    make = getattr(cycles, stage)
    fn(*make(0)[0])                                        # compiled before the measurement
    fig, entry = bench.run(f"kernel_{stage}", fn, _cycler(cycles.n, lambda k: make(k)[0]),
                           KERNEL_ROUNDS, budget="kernel", compiled=(fn,))
    ref_fig = figures_from(sample_calls(ref, _cycler(cycles.n, lambda k: make(k)[1]),
                                        NUMPY_ROUNDS))
    RESULTS.add_bench(f"numpy_{stage}", ref_fig, period_s=bench.period_s)
    ratio = ref_fig.median / fig.median
    RESULTS.add_ratio(f"speedup_{stage}", ratio, floor=KERNEL_SPEEDUP_MIN)
    assert_budget(f"kernel {stage}", entry)
    assert ratio >= KERNEL_SPEEDUP_MIN, (f"{stage}: kernel {fig.median / 1e3:.3f} us vs NumPy "
                                         f"{ref_fig.median / 1e3:.3f} us: only {ratio:.1f}x")


# ----------------------------------------------------------------------------- the fused step
def _body_ns(c, reps: int = 7) -> float:
    """Per-call time of ``control_step`` inside a compiled loop over the record [ns] (no
    Python dispatch): the fastest of ``reps`` passes, the least disturbed by other processes."""
    cs, out = np.zeros(L.CS_SIZE), np.zeros(L.OUT_SIZE)
    assert replay_steps(c.params, c.opts, c.cst, c.inp, 0, c.n, cs, c.ws, out) == 0
    return _per_call_ns(replay_steps, (c.params, c.opts, c.cst, c.inp, 0, c.n, cs, c.ws, out),
                        c.n, reps)


def _per_call_ns(fn, args, n: int, reps: int = 7) -> float:
    """Fastest of ``reps`` runs of (time of one call of the compiled loop ``fn``) / ``n`` [ns]."""
    fn(*args)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        fn(*args)
        times.append((time.perf_counter_ns() - t0) / n)
    return float(np.min(times))


def stage_profile(c: Cycles) -> dict:
    """Cost of each stage inside compiled code (no dispatch) on the recorded cycles [ns]."""
    law = (c.gains, c.opts, c.rho, c.tau_hat, c.qd, c.qd_dot, c.qd_ddot, c.q, c.qdot, c.alpha,
           c.M, c.C, c.G, c.ws_law, c.o_A, c.o_e, c.o_s, c.o_tau)
    prof = {
        "fk": _per_call_ns(_loop_fk, (c.model, c.zs, c.weights, c.guess, c.max_iter, c.tol,
                                      c.ws, c.o_pose, c.o_info), c.n),
        "dynamics": _per_call_ns(_loop_dynamics, (c.model, c.q, c.qdot, c.o_M, c.o_C, c.o_G),
                                 c.n),
        "control_law": _per_call_ns(_loop_law, law, c.n),
        "allocation": _per_call_ns(_loop_allocation, (c.J, c.tau, c.fmin, c.fmax, c.preload,
                                                      c.ws_alloc, c.o_F, c.o_info), c.n),
        "reshape_view": _per_call_ns(_loop_reshape, (c.ws, 100_000), 100_000),
    }
    cs, out = np.zeros(L.CS_SIZE), np.zeros(L.OUT_SIZE)
    prof["dispatch"] = float(np.median(sample_calls(
        _noop6, lambda: ((c.params, c.opts, cs, c.inp[0], c.ws, out), {}), 5000)))
    prof["timer"] = float(np.median(sample_calls(lambda: None, lambda: ((), {}), 5000)))
    return prof


def _profile_text(fused_median: float, body: float, prof: dict) -> str:
    stages = ("fk", "dynamics", "control_law", "allocation")
    rest = body - sum(prof[s] for s in stages)
    return (f"profile (compiled code, no dispatch): control_step body {body / 1e3:.3f} us = "
            + " + ".join(f"{s} {prof[s] / 1e3:.3f}" for s in stages)
            + f" + the rest {rest / 1e3:.3f} us (input checks, margins, reference, limit checks, "
            f"state update, matrix views: one ws[..].reshape costs {prof['reshape_view']:.0f} ns); "
            f"a Python call with the six arrays costs {prof['dispatch'] / 1e3:.3f} us (an empty "
            f"Python call timed the same way: {prof['timer'] / 1e3:.3f} us)")


def test_fused_step(bench, cycles):
    """``control_step`` on the recorded cycles: median/p99 budget and >= 20x over NumPy."""
    c = cycles
    cs, out = np.zeros(L.CS_SIZE), np.zeros(L.OUT_SIZE)

    def make(k):
        cs[:] = c.cst[k]
        return c.params, c.opts, cs, c.inp[k], c.ws, out
    control_step(*make(0))
    fig, entry = bench.run("fused_step", control_step, _cycler(c.n, make), FUSED_ROUNDS,
                           budget="fused_step", compiled=(control_step,))
    # the same cycles reproduce the recorded outputs: the measured path is the run's path
    for k in (0, c.n // 2, c.n - 1):
        assert control_step(*make(k)) == 0
        np.testing.assert_allclose(out, c.out[k], rtol=1e-12, atol=1e-12)

    cs_n, out_n = np.zeros(L.CS_SIZE), np.zeros(L.OUT_SIZE)

    def make_numpy(k):
        cs_n[:] = c.cst[k]
        return c.params, c.opts, cs_n, c.inp[k], out_n
    ref = figures_from(sample_calls(nps.numpy_control_step, _cycler(c.n, make_numpy),
                                    NUMPY_ROUNDS))
    RESULTS.add_bench("numpy_step", ref, period_s=bench.period_s)
    ratio = ref.median / fig.median
    RESULTS.add_ratio("speedup_fused_step", ratio, floor=FUSED_SPEEDUP_MIN,
                      numpy_median_ns=ref.median, kernel_median_ns=fig.median)
    body = _body_ns(c)
    prof = stage_profile(c)
    RESULTS.add_figure("fused_step_profile", call_median_ns=fig.median, body_ns=body,
                       **{f"{k}_ns": v for k, v in prof.items()})
    assert ratio >= FUSED_SPEEDUP_MIN, (f"fused step {fig.median / 1e3:.3f} us vs NumPy "
                                        f"{ref.median / 1e3:.3f} us: {ratio:.1f}x < "
                                        f"{FUSED_SPEEDUP_MIN}x")
    assert_budget("fused step", entry, _profile_text(fig.median, body, prof))


def test_fused_step_infeasible(bench, cycles):
    """Worst case of the bounded allocation (no force in the box gives tau): 81 patterns."""
    c = cycles
    k0 = (2 * c.n) // 3
    inp = c.inp[k0].copy()
    cs, out = np.zeros(L.CS_SIZE), np.zeros(L.OUT_SIZE)
    for dz in (1e-4, 3e-4, 1e-3, 3e-3):
        inp[:] = c.inp[k0]
        inp[L.IN_ZS:L.IN_ZS + 4] += dz            # every slider reads dz higher: a jump in z
        cs[:] = c.cst[k0]
        st = control_step(c.params, c.opts, cs, inp, c.ws, out)
        if st & L.ST_ALLOC_INFEASIBLE and not st & (L.ST_NONFINITE | L.ST_BAD_INPUT):
            break
    else:
        pytest.fail("no reading jump up to 3 mm made the allocation infeasible")

    def make(_k):
        cs[:] = c.cst[k0]
        return c.params, c.opts, cs, inp, c.ws, out
    fig, entry = bench.run("fused_step_infeasible", control_step, _cycler(1, make), 3000,
                           budget="fused_step_infeasible", compiled=(control_step,),
                           jump_m=dz, status=L.status_names(int(st)))
    assert_budget("fused step, allocation infeasible", entry)
