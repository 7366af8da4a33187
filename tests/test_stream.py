"""The live stream (``rtctl run --stream udp://HOST:PORT``): URL checks, the message, the
decimation, the bounded queue, and a fast-mode sim run received on 127.0.0.1.

Nothing here depends on timing: the queue is pumped by hand where counts are asserted, and in
the end-to-end run the whole stream (about fifty datagrams) fits in the receiver's buffer.
"""

from __future__ import annotations

import json
import math
import socket
import threading

import numpy as np
import pytest

from rtctl.runtime import telemetry as T
from rtctl.cli.main import main
from rtctl.runtime.stream import TelemetryStream, check_stream_hz, message_fields, parse_stream_url


@pytest.fixture
def receiver():
    """A UDP socket on 127.0.0.1 (an ephemeral port) and a thread collecting its datagrams."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    got: list[bytes] = []
    stop = threading.Event()

    def collect():
        while not stop.is_set():
            try:
                got.append(sock.recv(65536))
            except socket.timeout:
                continue

    t = threading.Thread(target=collect, daemon=True)
    t.start()

    class R:
        port = sock.getsockname()[1]
        url = f"udp://127.0.0.1:{port}"
        messages = got

        @staticmethod
        def drain():
            stop.set()
            t.join()
            sock.settimeout(0)          # whatever is still queued in the buffer
            while True:
                try:
                    got.append(sock.recv(65536))
                except (BlockingIOError, socket.timeout):
                    break
            return [json.loads(m) for m in got]
    try:
        yield R
    finally:
        stop.set()
        t.join()
        sock.close()


# ----------------------------------------------------------------------------- URL and rate
@pytest.mark.parametrize("url, host, port", [
    ("udp://127.0.0.1:9870", "127.0.0.1", 9870),
    ("udp://localhost:1", "localhost", 1),
    ("udp://[::1]:65535", "::1", 65535),
])
def test_good_urls(url, host, port):
    h, p, (family, addr) = parse_stream_url(url)
    assert (h, p) == (host, port)
    assert addr[1] == port


@pytest.mark.parametrize("url, why", [
    ("127.0.0.1:9870", "not a URL"),
    ("tcp://127.0.0.1:9870", "scheme 'tcp' is not udp"),
    ("udp://:9870", "no host"),
    ("udp://127.0.0.1", "port must be an integer in 1..65535"),
    ("udp://127.0.0.1:0", "port must be an integer in 1..65535"),
    ("udp://127.0.0.1:70000", "port must be an integer in 1..65535"),
    ("udp://127.0.0.1:http", "port must be an integer in 1..65535"),
    ("udp://127.0.0.1:9870/plot", "only a host and a port"),
    ("udp://user@127.0.0.1:9870", "only a host and a port"),
])
def test_bad_urls_name_the_flag_and_the_value(url, why):
    with pytest.raises(ValueError) as exc:
        parse_stream_url(url, "--stream")
    msg = str(exc.value)
    assert msg.startswith(f"--stream = {url!r}: ") and why in msg and "udp://HOST:PORT" in msg


@pytest.mark.parametrize("hz", [0.0, -5.0, float("nan"), float("inf"), 2001.0])
def test_bad_stream_rates(hz):
    with pytest.raises(ValueError, match=r"--stream-hz = .*must be > 0 and <= 1000"):
        check_stream_hz(hz, 2000.0, "--stream-hz")


@pytest.mark.parametrize("argv, needle", [
    (["--stream", "tcp://127.0.0.1:9870"], "--stream = 'tcp://127.0.0.1:9870'"),
    (["--stream", "udp://127.0.0.1:99999"], "--stream = 'udp://127.0.0.1:99999'"),
    (["--stream", "udp://127.0.0.1:9870", "--stream-hz", "0"], "--stream-hz = 0.0"),
])
def test_cli_rejects_a_bad_stream_before_running(argv, needle, capsys, tmp_path):
    rec = tmp_path / "r.npz"
    assert main(["run", "--hal", "sim", "--record", str(rec), *argv]) == 2
    assert needle in capsys.readouterr().err
    assert not rec.exists() and not T.partial_dir_for(rec).exists()


# ----------------------------------------------------------------------------- the queue
def _filled(n_rows: int, capacity: int = 5000) -> T.Telemetry:
    tel = T.Telemetry(None, capacity)
    rows = np.arange(capacity, dtype=float)
    tel.data[:, T.COL["cycle"]] = rows
    tel.data[:, T.COL["t_s"]] = rows * 0.0005
    tel.data[:, T.COL["e_y_m"]] = rows * 1e-6
    tel.data[:, T.COL["lateness_ns"]] = 1500.0
    tel.n = n_rows
    return tel


def test_message_carries_named_signals_and_null_for_non_finite():
    tel = _filled(100)
    s = TelemetryStream(tel, "udp://127.0.0.1:9", rate_hz=2000.0, stream_hz=50.0)
    m = json.loads(s.message(80))
    assert m["timestamp"] == pytest.approx(0.04) and m["cycle"] == 80 and m["seq"] == 2
    assert set(m) >= {"pose", "reference", "error", "force_cmd_n", "status", "timing_us"}
    assert set(m["pose"]) == {"y_m", "z_m", "beta_rad"}
    assert m["error"]["y_m"] == pytest.approx(80e-6)
    assert m["timing_us"]["lateness"] == pytest.approx(1.5)
    tel.data[80, T.COL["e_z_m"]] = np.nan
    m = json.loads(s.message(80))                 # strict JSON: NaN is not a JSON number
    assert m["error"]["z_m"] is None and m["error"]["y_m"] == pytest.approx(80e-6)
    # every field of the layout is in the message, once
    assert sum(len(v) if isinstance(v, dict) else 1 for v in m.values()) == \
        len(message_fields()) + 1                 # + seq


def test_pump_decimates_and_drops_the_oldest_beyond_the_bound(receiver):
    tel = _filled(0)
    s = TelemetryStream(tel, receiver.url, rate_hz=2000.0, stream_hz=50.0, queue_rows=5)
    assert s.decimation == 40 and s.stats()["effective_hz"] == 50.0
    s.open()
    tel.n = 81                                    # rows 0, 40, 80 are due
    assert s.pump() == 3 and s.dropped == 0
    assert s.pump() == 0                          # nothing new
    tel.n = 1000                                  # rows 120 ... 960: 22 due, room for 5
    assert s.pump() == 5
    st = s.stop()
    assert (st["sent"], st["dropped"], st["send_errors"]) == (8, 17, 0)
    msgs = receiver.drain()
    assert [m["cycle"] for m in msgs] == [0, 40, 80, 800, 840, 880, 920, 960]
    assert [m["seq"] for m in msgs] == [0, 1, 2, 20, 21, 22, 23, 24]


def test_a_skipped_deadline_keeps_one_message_per_block_of_cycles(receiver):
    tel = _filled(0)
    # cycles 0..38, then 45..79 (39..44 skipped: an overrun), then 80..
    cycles = np.r_[np.arange(0, 39), np.arange(45, 80), np.arange(80, 200)].astype(float)
    tel.data[:cycles.size, T.COL["cycle"]] = cycles
    tel.data[:cycles.size, T.COL["t_s"]] = cycles * 0.0005
    s = TelemetryStream(tel, receiver.url, rate_hz=2000.0, stream_hz=50.0)
    s.open()
    tel.n = 50                      # up to cycle 55: blocks 0 and 1
    assert s.pump() == 2
    tel.n = cycles.size             # blocks 2, 3, 4
    assert s.pump() == 3
    s.stop()
    msgs = receiver.drain()
    assert [m["cycle"] for m in msgs] == [0, 45, 80, 120, 160]
    assert [m["seq"] for m in msgs] == [0, 1, 2, 3, 4]
    assert [m["timestamp"] for m in msgs] == pytest.approx([0.0, 0.0225, 0.04, 0.06, 0.08])


def test_refused_sends_are_counted_not_raised():
    class Refusing:
        def sendto(self, data, addr):
            raise BlockingIOError(11, "Resource temporarily unavailable")

        def close(self):
            pass
    tel = _filled(200)
    s = TelemetryStream(tel, "udp://127.0.0.1:9", rate_hz=2000.0, stream_hz=100.0)
    s._sock = Refusing()
    assert s.pump() == 0
    assert (s.sent, s.dropped, s.send_errors) == (0, 10, 10)


# ----------------------------------------------------------------------------- end to end
def test_fast_sim_run_streams_decimated_messages(receiver, tmp_path, capsys):
    rec_path = tmp_path / "run.npz"
    code = main(["run", "--hal", "sim", "--fast", "--duration", "1.0", "--record",
                 str(rec_path), "--stream", receiver.url, "--stream-hz", "50"])
    assert code == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    msgs = receiver.drain()
    rec = T.load_record(rec_path)
    st = rec.meta["stream"]
    rate = rec.meta["rate_hz"]
    k = int(round(rate / 50.0))
    assert st["decimation"] == k and st["effective_hz"] == pytest.approx(50.0)
    assert st["sent"] + st["dropped"] == math.ceil(len(rec) / k)
    assert st["dropped"] == 0 and st["send_errors"] == 0     # ~50 messages, bound 256
    assert f"{st['sent']} sent, 0 dropped" in out
    assert len(msgs) == st["sent"]
    seq = [m["seq"] for m in msgs]
    assert seq == list(range(len(msgs)))
    t = np.array([m["timestamp"] for m in msgs])
    # decimation at the simulated clock: one message every 1 / stream_hz of run time
    np.testing.assert_allclose(np.diff(t), 1.0 / 50.0, rtol=0, atol=1e-9)
    assert [m["cycle"] for m in msgs] == [k * s for s in seq]
    # the values are the record's
    for m in msgs:
        row = rec.data[m["cycle"]]
        assert m["timestamp"] == pytest.approx(row[T.COL["t_s"]], abs=1e-12)
        assert m["pose"]["y_m"] == pytest.approx(row[T.COL["q_y_m"]], rel=1e-9, abs=1e-15)
        assert m["force_cmd_n"]["F3"] == pytest.approx(row[T.COL["F3_cmd_n"]], rel=1e-9,
                                                       abs=1e-12)
        assert m["status"]["core"] == row[T.COL["core_status"]]
        assert abs(m["pose"]["y_m"]) < 0.13 and abs(m["pose"]["z_m"]) < 0.12
        assert m["timing_us"]["lateness"] == 0.0      # fast mode does not wait
    after = [m for m in msgs if m["timestamp"] > 0.5]  # on the circle: mm-level errors
    assert after and max(math.hypot(m["error"]["y_m"], m["error"]["z_m"]) for m in after) < 1e-3


def test_a_stream_that_fails_to_stop_costs_neither_the_record_nor_the_exit_code(
        receiver, tmp_path, capsys, monkeypatch):
    def broken_stop(self):
        raise OSError("socket gone")

    monkeypatch.setattr(TelemetryStream, "stop", broken_stop)
    rec_path = tmp_path / "run.npz"
    code = main(["run", "--hal", "sim", "--fast", "--duration", "0.2", "--record",
                 str(rec_path), "--stream", receiver.url])
    assert code == 0, capsys.readouterr().err
    rec = T.load_record(rec_path)
    assert rec.complete and len(rec) == 400                  # 0.2 s at 2 kHz: every cycle
    assert rec.meta["stream"] == {"error": "OSError: socket gone"}
    assert "stream: stopped with an error: OSError: socket gone" in capsys.readouterr().out
