"""``python3 -m benchmarks.report --markdown``: the README / docs tables from one run's JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import tables  # noqa: E402


def _record() -> dict:
    def bench(med, p99, budget=None, ok=True, mx=None):
        b = {"median_ns": med, "p99_ns": p99}
        if budget is not None:
            b.update(budget_median_ns=budget, median_ok=ok)
        if mx is not None:
            b["max_ns"] = mx
        return b
    return {
        "started_utc": "2026-12-16T12:00:00Z", "git_commit": "0123456789abcdef",
        "machine": {"cpu_model": "CPU X", "logical_cpus": 2, "loadavg": [0.5, 0.4, 0.3]},
        "benches": {
            "product_cycle_sim": bench(9100.0, 30500.0, 10000.0, True, 410000.0),
            "bare_cycle_sim_lower_bound": bench(7000.0, 13000.0),
            "codec_cycle_kernels": bench(4200.0, 9000.0, 5000.0, True),
            "codec_cycle_python_same_run": bench(21000.0, 50000.0),
            "codec_cycle": bench(21000.0, 50000.0, 10000.0, False),
            "loop_fast_stream_on_work": bench(9300.0, 31000.0),
            "loop_fast_stream_off_work": bench(9200.0, 30000.0),
        },
        "ratios": {"product_over_bare_cycle_sim": {"value": 1.3, "ceiling": 2.0, "ok": True},
                   "codec_kernels_over_python": {"value": 0.2},
                   "loop_fast_stream_on_over_off_work_median": {"value": 1.01, "ceiling": 1.2,
                                                                "ok": True}},
        "figures": {},
    }


def test_tables_carry_the_record_figures_and_only_the_benches_it_has():
    text = tables.render(_record())
    readme = text.split("<!-- bench-table:docs -->")[0]
    assert readme.startswith("<!-- bench-table:readme -->") and text.count("<!-- /bench-table -->") == 2
    assert "run 2026-12-16T12:00:00Z, commit 0123456789" in readme
    rows = [line for line in readme.splitlines() if line.startswith("| ") and "bench |" not in line]
    assert len(rows) == 4                      # the product cycle, both codec rows, the stream
    stream = next(r for r in rows if "live stream" in r)
    assert "9.30 us" in stream and "stream off 9.20 us: work ratio 1.01 (<= 1.2)" in stream
    product = next(r for r in rows if "product's cycle over the sim" in r)
    cells = [c.strip() for c in product.split("|")[1:-1]]
    assert cells[1:5] == ["9.10 us", "30.5 us", "410 us", "<= 10.0 us"]
    assert "7.00 us: 1.30x (<= 2x)" in cells[5]
    docs = tables.docs_table(_record())
    assert "| met |" in docs and "| **missed** |" in docs        # the Python codec's budget
    assert "emulator" not in docs                                # not in this record: no row


def test_command_line_renders_a_record_and_refuses_a_missing_one(tmp_path):
    path = tmp_path / "run.json"
    path.write_text(json.dumps(_record()))
    cmd = [sys.executable, "-m", "benchmarks.report", "--markdown"]
    ok = subprocess.run([*cmd, str(path), "--table", "readme"], capture_output=True, text=True,
                        cwd=ROOT, timeout=60)
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout == tables.render(_record(), str(path), "readme")
    bad = subprocess.run([*cmd, str(tmp_path / "none.json")], capture_output=True, text=True,
                         cwd=ROOT, timeout=60)
    assert bad.returncode == 2 and "cannot read the benchmark record" in bad.stderr
