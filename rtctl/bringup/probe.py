"""``rtctl probe``: the card's reply time to the real cycle line, and the rate the link holds.

With the amplifiers off (read back off before the first line and in every reply; the probe
never enables), it sends the backend's own per-cycle line (:mod:`hal.umac.backend`: heartbeat,
outputs, servo counter, positions, P101, status words) paced on absolute deadlines like the
loop, at each rate of ``probe.rates_hz`` for ``probe.seconds_per_rate``, and times each reply
(send to the complete reply). The outputs in the line are zeros (``probe.line: zero_outputs``):
writes of 0 DAC units to the motors' filter-result registers, which cannot enable an amplifier
and command no torque, so the line is the one the loop sends, byte for byte in length and
parsing work; ``probe.line: read_only`` sends the read part only (the backend's INACTIVE line)
where even zero writes to those registers must be avoided.

The decision is a pure function of the samples (:func:`summarize`): per rate, p50 / p99 / max
reply time, and the fraction of replies past the deadline the backend would apply
(``hal.umac.exchange_timeout_fraction`` x period; a reply that never came counts as past). The
recommended rate is the highest with less than ``probe.past_fraction_max`` (0.1 %) past. The
delay to plan with: the backend sends the outputs computed from a reply with the next exchange
(1 cycle); a reply up to f periods late adds cycles, so the gain check covers every delay up to
``max_delay_cycles = ceil(f)``. The probe reports ``ceil(max reply / period)`` at the chosen
rate (at least 1), which is at most ``ceil(f)`` when nothing was past the deadline.

The overlay (written only when a rate passed) holds ``loop.rate_hz``,
``hal.umac.exchange_timeout_fraction`` and the heartbeat timeout the backend needs at that rate
(``timeout_servo_cycles`` of at least 3 periods and 2 deadlines, and, less
``send_margin_servo_cycles``, more than 2 periods and one period plus the deadline).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from hal.interface import HalError
from hal.umac import protocol as proto

__all__ = ["RateStats", "ProbeResult", "summarize", "heartbeat_needed", "measure_rate",
           "overlay_data", "format_table", "LOST"]

#: the reply time recorded for a reply that never came [ns] (counts as past the deadline)
LOST = np.iinfo(np.int64).max


@dataclass
class RateStats:
    """One rate's figures (times in microseconds)."""

    rate_hz: float
    samples: int
    lost: int
    p50_us: float
    p99_us: float
    max_us: float
    deadline_us: float
    past: int
    past_fraction: float
    passed: bool


@dataclass
class ProbeResult:
    """Every rate's figures and the decision."""

    rates: list[RateStats]
    fraction: float                  # hal.umac.exchange_timeout_fraction judged against
    past_fraction_max: float
    rate_hz: float | None = None     # the highest rate that passed (None: none did)
    delay_cycles: int | None = None  # ceil(max reply / period) at that rate (>= 1)
    max_delay_cycles: int = field(default=1)  # ceil(fraction): what the gain check covers

    def to_dict(self) -> dict:
        return asdict(self)


def summarize(samples: Mapping[float, Sequence[int]], fraction: float,
              past_fraction_max: float = 1e-3) -> ProbeResult:
    """The figures and the decision from measured reply times (pure: no clock, no link).

    Parameters
    ----------
    samples : mapping rate [Hz] -> reply times [ns] (``LOST`` for a reply that never came)
    fraction : float
        ``hal.umac.exchange_timeout_fraction``: the deadline is ``fraction / rate``.
    past_fraction_max : float
        A rate passes with a fraction of replies past the deadline below this (and at least
        one sample).
    """
    if not (math.isfinite(fraction) and fraction > 0):
        raise ValueError(f"fraction = {fraction!r}: must be > 0")
    out = []
    for rate in sorted(samples):
        if not rate > 0:
            raise ValueError(f"rate = {rate!r} Hz: must be > 0")
        t = np.asarray(samples[rate], dtype=np.int64)
        deadline_ns = fraction / rate * 1e9
        lost = int(np.count_nonzero(t == LOST))
        got = t[t != LOST].astype(np.float64) * 1e-3
        past = int(np.count_nonzero(t > deadline_ns))
        n = int(t.size)
        frac = past / n if n else 1.0
        pct = (lambda q: float(np.percentile(got, q))) if got.size else (lambda q: math.nan)
        out.append(RateStats(rate_hz=float(rate), samples=n, lost=lost, p50_us=pct(50),
                             p99_us=pct(99), max_us=float(got.max()) if got.size else math.nan,
                             deadline_us=deadline_ns * 1e-3, past=past, past_fraction=frac,
                             passed=bool(n > 0 and frac < past_fraction_max)))
    res = ProbeResult(rates=out, fraction=float(fraction), past_fraction_max=past_fraction_max,
                      max_delay_cycles=max(1, math.ceil(fraction - 1e-9)))
    passed = [r for r in out if r.passed]
    if passed:
        best = max(passed, key=lambda r: r.rate_hz)
        res.rate_hz = best.rate_hz
        res.delay_cycles = max(1, math.ceil(best.max_us * 1e-6 * best.rate_hz - 1e-9))
    return res


def heartbeat_needed(rate_hz: float, fraction: float, servo_period_s: float,
                     timeout_servo_cycles: int, send_margin_servo_cycles: int) -> int:
    """The smallest ``hal.umac.heartbeat.timeout_servo_cycles`` (at least the present one)
    that the backend accepts at ``rate_hz`` (see the module docstring)."""
    period, deadline = 1.0 / rate_hz, fraction / rate_hz
    need_total = max(3.0 * period, 2.0 * deadline) / servo_period_s
    need_stall = max(2.0 * period, period + deadline) / servo_period_s
    return int(max(timeout_servo_cycles, math.floor(need_total) + 1,
                   math.floor(need_stall) + 1 + send_margin_servo_cycles))


def measure_rate(hw, rate_hz: float, seconds: float, *, read_only: bool = False,
                 clock: Callable[[], int] | None = None,
                 sleep: Callable[[float], None] | None = None,
                 wait_s: float = 1.0) -> np.ndarray:
    """Reply times [ns] of the cycle line at ``rate_hz`` for ``seconds``, paced on absolute
    deadlines (a reply later than the next deadline skips the deadlines it missed, as the loop
    does, so a slow link gives fewer samples than ``seconds x rate_hz``). A reply not there within ``wait_s`` is ``LOST`` (the link is resynchronised).

    Raises HalError when a reply shows an amplifier enabled or an unexpected reply.
    """
    from hal.umac.backend import STATUS_AMP_ENABLED
    from rtctl.bringup.bringup_link import cycle_line, cycle_reply, wall_sleep
    clock = hw.clock if clock is None else clock
    sleep = wall_sleep if sleep is None else sleep
    n = max(1, int(round(seconds * rate_hz)))
    period_ns = int(round(1e9 / rate_hz))
    out = np.empty(n, dtype=np.int64)
    zeros = None if read_only else (0.0, 0.0, 0.0, 0.0)
    t_next = clock()
    t_end = t_next + n * period_ns
    k = 0
    while k < n and (k == 0 or t_next < t_end):
        sleep((t_next - clock()) * 1e-9)
        request = proto.getresponse_cycle_request(cycle_line(hw, zeros))
        t0 = clock()
        replies = hw.transport.exchange(request, hw.parser, t0 + int(wait_s * 1e9))
        t1 = clock()
        if isinstance(replies, int):
            out[k] = LOST
            if hw.transport.reset(hw.parser, timeout_s=hw._setup_s):
                raise HalError(f"probe: the link did not recover ({hw.transport.latch_reason})")
        else:
            out[k] = t1 - t0
            words = cycle_reply(hw, replies[-1], "probe").words
            on = [m for m, w in zip(hw.numbers, words) if w & STATUS_AMP_ENABLED]
            if on:
                raise HalError(f"probe: amplifiers of motors {on} read enabled: the probe "
                               "runs with the amplifiers off only")
        k += 1
        t_next += period_ns
        now = clock()
        if now > t_next:                       # skip the deadlines this reply missed
            t_next += ((now - t_next) // period_ns + 1) * period_ns
    return out[:k].copy()


def overlay_data(res: ProbeResult, heartbeat_timeout: int) -> dict:
    """The overlay of a passed probe (``loop.rate_hz`` and the deadline-related keys)."""
    if res.rate_hz is None:
        raise ValueError("no rate passed: nothing to write")
    return {"loop": {"rate_hz": res.rate_hz},
            "hal": {"umac": {"exchange_timeout_fraction": res.fraction,
                             "heartbeat": {"timeout_servo_cycles": int(heartbeat_timeout)}}}}


def format_table(res: ProbeResult) -> str:
    """The summary table (stdout)."""
    rows = ["| rate Hz | samples | p50 us | p99 us | max us | deadline us | past | result |",
            "|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in res.rates:
        rows.append(f"| {r.rate_hz:g} | {r.samples} | {r.p50_us:.0f} | {r.p99_us:.0f} | "
                    f"{r.max_us:.0f} | {r.deadline_us:.0f} | {r.past} "
                    f"({100 * r.past_fraction:.2f} %) | {'pass' if r.passed else 'FAIL'} |")
    rows.append("")
    if res.rate_hz is None:
        rows.append(f"no rate kept {100 * res.past_fraction_max:g} % or fewer replies past the "
                    f"deadline ({res.fraction:g} periods): lower the rates or raise "
                    "hal.umac.exchange_timeout_fraction (with gains that pass its delays)")
    else:
        rows.append(f"recommended loop.rate_hz = {res.rate_hz:g} (the highest rate with under "
                    f"{100 * res.past_fraction_max:g} % of replies past "
                    f"{res.fraction:g} periods)")
        rows.append(f"delay to plan with: {res.delay_cycles} cycle(s) measured (max reply / "
                    f"period, rounded up); the gain check covers delays 1..{res.max_delay_cycles}"
                    f" (max_delay_cycles = ceil(exchange_timeout_fraction)): "
                    f"rtctl gain-check --delay {res.max_delay_cycles} --rate {res.rate_hz:g}")
    return "\n".join(rows)
