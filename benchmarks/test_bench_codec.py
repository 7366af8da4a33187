"""The UMAC codec's work per cycle, and one loopback round trip against the card emulator.

* ``test_codec_cycle``: encode + decode of one cycle's exchange with the backend's own pieces
  (``hal.umac.backend.UmacHardware``, not connected): forces -> percent of Ixx69
  (``percent_from_force``) -> DAC units on the output M-variables -> the cycle line ->
  GETRESPONSE request -> ``ReplyParser`` fed the card's 10-line reply -> counts -> metres. Median <= 10 us at 2 kHz. The request is checked
  card-side (``RequestParser``) to carry the forces, and the decoded positions to equal the
  encoded ones.
* ``test_emulator_round_trip``: the backend configured against ``sim_hal.emulator`` running in
  its own process on loopback TCP; one round = one exchange (the cycle's read line). The
  reference measured in the same run: a bare TCP echo of the same bytes by a second process,
  i.e. what the operating system's loopback and two Python processes cost by themselves.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from report import BUDGETS, RESULTS, assert_budget, figures_from, sample_calls

backend_mod = pytest.importorskip("hal.umac.backend", reason="hal.umac.backend not available")
proto = pytest.importorskip("hal.umac.protocol", reason="hal.umac.protocol not available")
card_side = pytest.importorskip("hal.umac.card_side", reason="hal.umac.card_side not available")
from hal.umac.cycle import _HB_MOD  # noqa: E402
from hal.umac.scaling import (counts_from_metres, force_from_percent,  # noqa: E402
                              percent_from_force)

CODEC_ROUNDS = 6000
RTT_ROUNDS = 1000
# The backend is built for a long period so that its per-exchange deadline (a fraction of the
# period) cannot cut the round trip this bench measures on a loaded machine; the heartbeat
# timeout the backend writes to the card must then exceed 3 such periods.
RTT_PERIOD_S = 0.25
RTT_HEARTBEAT_SERVO_CYCLES = 4000     # 1.8 s at the card's 2.2588 kHz servo clock
# `#n?` word 1: activated (bit 23), amplifier enabled (19), open loop (18); word 2 clear
_STATUS_OK = f"{(1 << 23) | (1 << 19) | (1 << 18):06X}{0:06X}"


def _backend(cfg, period_s):
    from rtctl.config import build_core_arrays
    hw = backend_mod.UmacHardware.from_config(cfg, build_core_arrays(cfg).model, period_s)
    for name in ("_fmt_write", "_next_heartbeat", "_parse", "scale", "parser", "_pct", "_zs"):
        if not hasattr(hw, name):
            pytest.skip(f"UmacHardware has no {name!r}: the per-cycle codec pieces changed")
    return hw


class CycleCodec:
    """One cycle's exchange without a socket, with the pieces ``write``/``read`` use."""

    def __init__(self, hw, closed_loop) -> None:
        from rtctl.model import layout as L
        self.hw = hw
        self.parser = hw.parser
        n = closed_loop.inp.shape[0]
        self.forces = np.ascontiguousarray(closed_loop.out[:, L.OUT_F:L.OUT_F + 4])
        self.zs = np.ascontiguousarray(closed_loop.inp[:, L.IN_ZS:L.IN_ZS + 4])
        counts = np.zeros(4)
        self.replies = []
        for k in range(n):                          # what the card answers, cycle by cycle
            counts_from_metres(hw.scale, self.zs[k], counts)
            lines = [str(1000 + k)] + [f"{c:.5f}".rstrip("0").rstrip(".") for c in counts]
            lines += ["0", str(k + 1)]              # P101 (the PLC's kill latch), P100 read
            if hw.read_status:                      # back (cycle k is sent with heartbeat k+1)
                lines += [_STATUS_OK] * 4
            self.replies.append(card_side.format_text_reply(lines))
        self.n = n

    def encode(self, forces) -> bytes:
        hw = self.hw
        percent_from_force(hw.scale, forces, hw._pct)
        p, d = hw._pct, hw._dac_per_pct              # outputs in DAC units (M-variables)
        request = proto.getresponse_cycle_request(hw._fmt_write % (
            hw._next_heartbeat(), p[0] * d[0], p[1] * d[1], p[2] * d[2], p[3] * d[3]))
        self.parser.expect(request[1])
        return request

    def decode(self, reply: bytes) -> int:
        replies = self.parser.feed(reply)
        r = replies[-1]
        if len(replies) != 1 or r.kind != proto.ReplyKind.OK:
            raise AssertionError(f"reply {r.kind.name}: {r.detail}")
        return self.hw._parse(r.lines)

    def exchange(self, forces, reply: bytes) -> int:
        self.encode(forces)
        return self.decode(reply)

    def at(self, k: int) -> tuple:
        """Cycle k's arguments of :meth:`exchange` (outside the timed region): the
        heartbeat set so that the line sends the one reply k reads back."""
        self.hw._hb = k
        return self.forces[k], self.replies[k]


def test_codec_cycle(bench, cfg, period_s, closed_loop):
    """Encode + decode of one cycle: budget; the bytes carry the forces and the positions."""
    from hal.interface import HAL_FAULT_MASK
    codec = CycleCodec(_backend(cfg, period_s), closed_loop)
    st = codec.exchange(*codec.at(0))
    assert not st & HAL_FAULT_MASK, f"decode status {st}"
    state = {"k": -1}

    def setup():
        state["k"] = (state["k"] + 1) % codec.n
        return codec.at(state["k"]), {}
    fig, entry = bench.run("codec_cycle", codec.exchange, setup, CODEC_ROUNDS,
                           budget="codec_cycle", read_status=codec.hw.read_status)

    # identities: the card reads back the forces, the host reads back the positions
    card = card_side.RequestParser()
    pct, back = np.zeros(4), np.zeros(4)
    checked = 0
    for k in range(0, codec.n, 211):
        if percent_from_force(codec.hw.scale, codec.forces[k], pct):
            continue                                   # saturated: the card gets the limit
        checked += 1
        request = codec.encode(codec.at(k)[0])
        (req,) = card.feed(request)
        line = req.payload.decode("ascii")
        dac = np.array(codec.hw._dac_per_pct)
        for i, var in enumerate(codec.hw.u["output"]["variables"]):
            pct[i] = float(line.split(f"{var.upper()}=")[1].split()[0]) / dac[i]
        force_from_percent(codec.hw.scale, pct, back)
        lsb = 0.5 / dac / np.abs(codec.hw.scale[0:4])    # half a DAC unit [N]
        assert np.all(np.abs(back - codec.forces[k]) <= lsb + 1e-9 * np.abs(codec.forces[k])), k
        codec.decode(codec.replies[k])
        np.testing.assert_allclose(codec.hw._zs, codec.zs[k], rtol=0, atol=1e-6)
    assert checked > 0, "every sampled force saturated the output: nothing was checked"

    enc = figures_from(sample_calls(codec.encode, lambda: ((codec.forces[7],), {}), 3000))
    dec_state = {"k": -1}

    def dec_setup():
        dec_state["k"] = (dec_state["k"] + 1) % codec.n
        codec.parser.expect(proto.VR_PMAC_GETRESPONSE)
        codec.hw._hb = dec_state["k"] + 1          # the heartbeat its reply reads back
        return (codec.replies[dec_state["k"]],), {}
    dec = figures_from(sample_calls(codec.decode, dec_setup, 3000))
    codec.parser.reset()
    RESULTS.add_figure("codec_cycle_parts", encode=enc.as_dict(), decode=dec.as_dict(),
                       request_bytes=len(request), reply_bytes=len(codec.replies[0]))
    assert_budget("codec encode + decode", entry,
                  f"encode {enc.median / 1e3:.3f} us, decode {dec.median / 1e3:.3f} us (median)")


# ----------------------------------------------------------------------------- kernels
CODEC_KERNEL_ROUNDS = 2000     # per block; blocks alternate with the Python codec's
CODEC_KERNEL_BLOCKS = 3
# kernels over the Python codec, same run: at most the ratio of their targets (5 us / 10 us),
# the part of the budget that does not move with the machine's load
CODEC_KERNEL_RATIO_MAX = 0.5


class KernelCycleCodec:
    """The same cycle on the backend's own compiled path (:mod:`hal.umac.cycle`).

    Encode: the forces converted straight into the line's inputs (``percent_from_force`` into
    ``hw._pct``, a view of ``hw._line_write.inputs``, as ``write`` does: through the compiled
    entry bound to the caller's force array, which the loop passes every cycle), the
    heartbeat, the request packed into its buffer (``hw._line_write.encode(hb)``, as ``read``
    does). Decode: the reply bytes, in a receive buffer the reply is bound to (as the
    transport's is), parsed into ``hw._reply`` (counts mapped to metres in the same pass, the
    status words checked against the fault bits and the amplifier-enabled bit), then
    ``hw._accept()``: every check the backend makes of a cycle reply (servo counter, P101,
    status words). ``load(k)`` (outside the timed region) puts cycle k's forces in the force
    array and its reply in the buffer, as the loop and the socket do.
    """

    def __init__(self, hw, codec: CycleCodec) -> None:
        self.hw = hw
        self.line, self.reply = hw._line_write, hw._reply
        self.pct = hw._pct
        self.zs = hw._zs
        self.forces, self.n = codec.forces, codec.n
        self.replies = [np.frombuffer(r, dtype=np.uint8) for r in codec.replies]
        self.fw = np.zeros(4)                      # the loop's force array
        self.buf = np.zeros(4096, dtype=np.uint8)  # the link's receive buffer
        self.reply.bind(self.buf)
        hw._bind_forces(self.fw)

    def load(self, k: int) -> int:
        self.hw._hb = k                            # the line sends k + 1, which reply k reads
        self.fw[:] = self.forces[k]
        r = self.replies[k]
        self.buf[:r.shape[0]] = r
        return r.shape[0]

    def encode(self):
        hw = self.hw
        hw._put_forces(hw.scale, self.fw, self.pct)
        hw._hb = hb = hw._hb % _HB_MOD + 1
        return self.line.encode(hb)

    def decode(self, n) -> int:
        flags = self.reply.decode(self.buf, n)
        if flags:
            raise AssertionError(f"the bench's reply left the fast path or flagged ({flags})")
        return self.hw._accept()

    def exchange(self, n) -> int:
        self.encode()
        return self.decode(n)


def test_codec_cycle_kernels(cfg, period_s, closed_loop):
    """Encode + decode of one cycle with the kernels: <= 5 us median, and at most
    ``CODEC_KERNEL_RATIO_MAX`` of the Python codec (``CycleCodec`` above) measured in
    alternating blocks of the same run."""
    codec = CycleCodec(_backend(cfg, period_s), closed_loop)
    fast = KernelCycleCodec(codec.hw, codec)
    # the same bytes as the Python codec's request, and the same positions decoded
    for k in range(0, codec.n, 97):
        n = fast.load(k)
        request = bytes(fast.encode())
        assert request == codec.encode(codec.at(k)[0])  # the same heartbeat for both
        codec.parser.reset()
        fast.decode(n)
        z_fast = fast.zs.copy()
        np.testing.assert_array_equal(z_fast, _decoded_zs(codec, k))
    state = {"k": -1}

    def setup_fast():
        k = state["k"] = (state["k"] + 1) % codec.n
        return (fast.load(k),), {}

    def setup_py():
        k = state["k"] = (state["k"] + 1) % codec.n
        return codec.at(k), {}
    new, old = [], []
    for _ in range(CODEC_KERNEL_BLOCKS):
        old.append(sample_calls(codec.exchange, setup_py, CODEC_KERNEL_ROUNDS))
        new.append(sample_calls(fast.exchange, setup_fast, CODEC_KERNEL_ROUNDS))
    fn, fo = figures_from(np.concatenate(new)), figures_from(np.concatenate(old))
    n7 = fast.load(7)
    enc = figures_from(sample_calls(fast.encode, lambda: ((), {}), 3000))

    def setup_dec():
        fast.hw._hb = 8                            # what cycle 7's reply reads back
        return (n7,), {}
    dec = figures_from(sample_calls(fast.decode, setup_dec, 3000))
    med, p99 = BUDGETS["codec_cycle_kernels"]
    entry = RESULTS.add_bench("codec_cycle_kernels", fn, period_s=period_s, median_frac=med,
                              p99_frac=p99, encode=enc.as_dict(), decode=dec.as_dict())
    RESULTS.add_bench("codec_cycle_python_same_run", fo, period_s=period_s)
    ratio = fn.median / fo.median
    RESULTS.add_ratio("codec_kernels_over_python", ratio, ceiling=CODEC_KERNEL_RATIO_MAX)
    assert fast.line.n_general == 0 and fast.reply.n_general == 0
    assert ratio <= CODEC_KERNEL_RATIO_MAX, (
        f"kernels {fn.median / 1e3:.3f} us, Python codec {fo.median / 1e3:.3f} us in the same "
        f"run (median): ratio {ratio:.2f} > {CODEC_KERNEL_RATIO_MAX}")
    assert_budget("codec encode + decode (kernels)", entry,
                  f"encode {enc.median / 1e3:.3f} us, decode {dec.median / 1e3:.3f} us; the "
                  f"Python codec in the same run {fo.median / 1e3:.3f} us (ratio "
                  f"{fn.median / fo.median:.2f})")


def _decoded_zs(codec: CycleCodec, k: int) -> np.ndarray:
    codec.parser.expect(proto.VR_PMAC_GETRESPONSE)
    from hal.interface import HAL_FAULT_MASK
    assert not codec.decode(codec.replies[k]) & HAL_FAULT_MASK
    return codec.hw._zs.copy()


# ----------------------------------------------------------------------------- round trip
_ECHO = r"""
import socket, sys
srv = socket.socket(); srv.bind(("127.0.0.1", 0)); srv.listen(1)
sys.stdout.write(f"{srv.getsockname()[1]}\n"); sys.stdout.flush()
conn, _ = srv.accept(); conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
while True:
    data = conn.recv(4096)
    if not data:
        break
    conn.sendall(data)
"""


def _echo_rtt(unpinned, payload: bytes, reply_len: int, rounds: int) -> np.ndarray:
    """Round trips [ns] of ``payload`` to a bare echo process (``reply_len`` bytes back)."""
    with unpinned():
        proc = subprocess.Popen([sys.executable, "-c", _ECHO], stdout=subprocess.PIPE, text=True)
    with proc:
        try:
            port = int(proc.stdout.readline())
            sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            message = (payload * (reply_len // len(payload) + 1))[:max(reply_len, 1)]
            buf = bytearray(65536)

            def round_trip():
                sock.sendall(message)
                got = 0
                while got < len(message):
                    got += sock.recv_into(buf)
            with sock:
                return sample_calls(round_trip, lambda: ((), {}), rounds, warmup_rounds=50)
        finally:
            proc.kill()


def test_emulator_round_trip(bench, cfg, period_s, unpinned):
    """One exchange with the emulator on loopback: budget, and the ratio to a bare echo."""
    from hal.interface import HAL_FAULT_MASK
    from rtctl.config import build_core_arrays, load_default
    emulator = pytest.importorskip("sim_hal.emulator_process",
                                   reason="sim_hal.emulator_process not available")

    t0 = time.perf_counter()
    with unpinned():
        handle = emulator.start_emulator_process(cfg, port=0)
    start_s = time.perf_counter() - t0
    try:
        cfg_emu = load_default([f"hal.umac.host={handle.host}", f"hal.umac.port={handle.port}",
                                "hal.umac.heartbeat.timeout_servo_cycles="
                                f"{RTT_HEARTBEAT_SERVO_CYCLES}"])
        # (the budget below is that of the default rate, not of RTT_PERIOD_S)
        hw = backend_mod.UmacHardware.from_config(cfg_emu, build_core_arrays(cfg_emu).model,
                                                  RTT_PERIOD_S)
        hw.configure()
        zs = np.zeros(4)
        assert not hw.read(0, zs) & HAL_FAULT_MASK
        statuses = []

        def exchange():
            statuses.append(hw.read(0, zs))
        fracs = (float(cfg["hal"]["umac"]["exchange_timeout_fraction"]),
                 BUDGETS["emulator_round_trip"][1])
        fig, entry = bench.run("emulator_round_trip", exchange, None, RTT_ROUNDS,
                               budget="emulator_round_trip", fractions=fracs,
                               emulator_start_s=start_s)
        link = hw.transport.stats() if hasattr(hw.transport, "stats") else {}
        line = proto.getresponse_request(hw._fmt_read % 1)
        reply_len = len(card_side.format_text_reply(["0"] * hw.n_reply))
        hw.deactivate()
        hw.close()
    finally:
        handle.stop()
    bad = [s for s in statuses if s & HAL_FAULT_MASK]
    assert not bad, f"{len(bad)} exchanges failed (status {bad[0]})"
    echo = figures_from(_echo_rtt(unpinned, line, reply_len, RTT_ROUNDS))
    RESULTS.add_bench("loopback_echo_round_trip", echo, period_s=period_s,
                      request_bytes=len(line), reply_bytes=reply_len)
    RESULTS.add_ratio("emulator_over_echo", fig.median / echo.median, link=link)
    assert_budget("emulator round trip", entry,
                  f"bare loopback echo between two processes: median {echo.median / 1e3:.1f} us, "
                  f"p99 {echo.p99 / 1e3:.1f} us; the emulator adds "
                  f"{(fig.median - echo.median) / 1e3:.1f} us per exchange")


# ----------------------------------------------------------------------------- the link
LINK_ROUNDS = 3000
LINK_MAX_RATIO = 1.0
LINK_SPIN_US = 2000.0          # the poll window of the polled round trip (hal.umac.link_io)
LINK_BLOCKING_MAX_RATIO = 1.05  # the blocking round trip: the same two calls plus the deadline


def test_transport_vs_minimal_client(cfg, period_s, unpinned):
    """The transport's round trip <= 1.0x a minimal blocking client, same emulator, same socket.

    One connection to the emulator (own process), with a poll window of ``LINK_SPIN_US``;
    each round runs, in a shuffled order, ``Transport.exchange`` (stale-byte check, send,
    bounded receive, reply parse into a :class:`Reply`), ``Transport.exchange_cycle`` (the
    backend's cycle: the polled round trip, then the reply parsed into a
    :class:`hal.umac.cycle_codec.CycleReply` by the kernel), ``Transport.round_trip`` polled
    (its I/O alone: send and poll in one compiled call, :mod:`hal.umac.link_io`) and blocking
    (no request array: one ``send``, a ``recv_into`` under the deadline), and the plainest
    client on the same socket (``sendall`` the packet, ``recv`` until the ACK), all sending
    the cycle's read line. Medians are compared; the budget (<= 1.0) is on the polled round
    trip, like for like with the minimal client (the decode is the codec's budget,
    ``test_codec_cycle_kernels``); the blocking round trip is held to
    ``LINK_BLOCKING_MAX_RATIO`` (parity: the same two system calls, plus the deadline's
    Python); the ratio with the decode is recorded beside them. The stale-reply check is not
    in the link: it is the backend's, on the reply's content (the heartbeat echo).
    """
    from hal.umac.transport import Transport
    emulator = pytest.importorskip("sim_hal.emulator_process",
                                   reason="sim_hal.emulator_process not available")
    with unpinned():
        handle = emulator.start_emulator_process(cfg, port=0)
    try:
        hw = _backend(cfg, period_s)
        hw._line_read.inputs[0] = 1
        cycle_request = hw._line_read.encode()        # the backend's own request buffer
        request = proto.getresponse_request(hw._fmt_read % 1)
        assert bytes(cycle_request) == request
        link = Transport(handle.host, handle.port, sync_command="I3=2 I6=1 I4=0",
                         receive_spin_us=LINK_SPIN_US)
        array = hw._line_read.array
        link.connect()
        parser = proto.ReplyParser()
        assert link.reset(parser) == 0, link.latch_reason
        reply = hw._reply                             # the backend's own reply arrays
        sock = link.sock
        clock = time.perf_counter_ns
        mono = time.monotonic_ns
        times = np.empty((5, LINK_ROUNDS))
        bad = [0] * 5
        buf = link._buf

        def general() -> bool:
            replies = link.exchange(request, parser, mono() + 10**9)
            return not isinstance(replies, int) and len(replies[0].lines) == hw.n_reply

        def cycle() -> bool:
            return link.exchange_cycle(cycle_request, reply, parser, mono() + 10**9, array) == 0

        def round_trip() -> bool:
            n = link.round_trip(cycle_request, mono() + 10**9, array)
            while n and buf[n - 1] != 6:           # (a reply in two segments: the rest)
                n = link._recv(mono() + 10**9)
            return n > 0

        def blocking() -> bool:
            n = link.round_trip(cycle_request, mono() + 10**9)
            while n and buf[n - 1] != 6:
                n = link._recv(mono() + 10**9)
            return n > 0

        def minimal() -> bool:
            sock.sendall(request)
            data = sock.recv(4096)
            while data[-1] != 6:
                data += sock.recv(4096)
            return True
        clients = (general, cycle, minimal, round_trip, blocking)
        orders = [np.random.default_rng(i).permutation(5) for i in range(LINK_ROUNDS)]
        for _ in range(50):
            for c in clients:
                c()
        import gc
        gc.collect()
        gc.disable()
        try:
            for i in range(LINK_ROUNDS):
                # the order is shuffled every round: the request that follows a reply closely
                # waits for the emulator's work after that reply, whichever client sends it (a
                # rotation of a fixed order would give each client the same predecessor)
                for k in orders[i]:
                    t0 = clock()
                    ok = clients[k]()
                    times[k, i] = clock() - t0
                    bad[k] += not ok
        finally:
            gc.enable()
        link.close()
    finally:
        handle.stop()
    fl, fc, fm, fr, fb = (figures_from(t) for t in times)
    RESULTS.add_bench("transport_exchange", fl, period_s=period_s, max_ns=float(times[0].max()))
    RESULTS.add_bench("transport_exchange_cycle", fc, period_s=period_s,
                      max_ns=float(times[1].max()))
    RESULTS.add_bench("minimal_client_exchange", fm, period_s=period_s,
                      max_ns=float(times[2].max()))
    RESULTS.add_bench("transport_round_trip", fr, period_s=period_s,
                      max_ns=float(times[3].max()), spin_us=LINK_SPIN_US,
                      spin_misses=int(link.n_spin_misses))
    RESULTS.add_bench("transport_round_trip_blocking", fb, period_s=period_s,
                      max_ns=float(times[4].max()))
    ratio = fr.median / fm.median
    blocking_ratio = fb.median / fm.median
    RESULTS.add_ratio("transport_over_minimal_client", ratio, ceiling=LINK_MAX_RATIO,
                      request_bytes=len(request), general_path_ratio=fl.median / fm.median,
                      with_decode_ratio=fc.median / fm.median, spin_us=LINK_SPIN_US)
    RESULTS.add_ratio("transport_blocking_over_minimal_client", blocking_ratio,
                      ceiling=LINK_BLOCKING_MAX_RATIO)
    assert bad == [0] * 5, f"failed exchanges (general, cycle, minimal, polled, blocking): {bad}"
    assert blocking_ratio <= LINK_BLOCKING_MAX_RATIO, (
        f"blocking round trip {fb.median / 1e3:.1f} us, minimal client {fm.median / 1e3:.1f} us "
        f"(median): ratio {blocking_ratio:.3f}")
    assert ratio <= LINK_MAX_RATIO, (
        f"transport round trip (polled) {fr.median / 1e3:.1f} us, minimal client "
        f"{fm.median / 1e3:.1f} us "
        f"(median): ratio {ratio:.3f}; with the in-place decode {fc.median / 1e3:.1f} us, the "
        f"general exchange {fl.median / 1e3:.1f} us")
