"""Record the golden cases: inputs and outputs of the fused control step, the sim plant and the
UMAC cycle codec, drawn with fixed seeds from the code as it is now.

    python3 -m tests.golden.record          # writes tests/golden/golden.npz

Not part of the default run. ``tests/test_golden.py`` replays every case and requires the
outputs to be bit-identical; re-record only for a change that is meant to change behaviour
(and say so in the commit).

Cases
-----
* ``cs_*``: :func:`rtctl.control.core.control_step`. ``N_SEQ`` sequences of ``N_STEP`` cycles; each
  sequence has its configuration (one of ``CONFIGS``), option codes (the full product of
  controller x law x allocation x velocity estimator x trajectory kind, the other options
  drawn at random, then random combinations), a start pose in the workspace and start time
  (``Core.activate``, lead-in as configured), a start state (fresh, or random integrals,
  estimates and filters), then per cycle slider readings of a random motion about the start
  pose (with a few bad inputs: NaN, a jump, dt = 0). Recorded: params, opts, the start state,
  every cycle's input, output and status, and the final state.
* ``pl_*``: :func:`sim_hal.plant.plant_step` and :func:`sim_hal.plant.plant_measure`.
  Sequences from random plant states (pose in the workspace, velocity, amplifier forces) under
  random forces; per step the status, the state after it and the encoder readings.
* ``enc_*``: :class:`hal.umac.cycle_codec.CycleLine` (the backend's two line templates and the
  percent template) on random and edge values: the request bytes and whether the fast path
  took it.
* ``dec_*``: :class:`hal.umac.cycle_codec.CycleReply` (affine map and masks as the backend
  sets them) and :class:`hal.umac.protocol.ReplyParser` on whole, error and odd replies: the
  kernel's result, values, words, and the general path's kind, error code, lines and result.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hal.umac import protocol as P
from hal.umac.cycle_codec import CycleLine, CycleReply
from rtctl.model import layout as L
from rtctl.config.build import build_core_arrays, build_plant_arrays
from rtctl.config.loader import load_config
from rtctl.control.core import Core, LeadIn
from rtctl.model.kinematics import inverse_kinematics
from sim_hal.plant import plant_measure, plant_step, rng_seed

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).resolve().parent / "golden.npz"

CONFIGS = (("config/default.yaml",), ("config/default.yaml", "config/drive_train.yaml"),
           ("config/default.yaml", "config/disturbed.yaml"),
           ("config/default.yaml", "config/paper_raw_start.yaml"))
N_STEP = 20
N_RANDOM_SEQ = 58
PL_SEQ, PL_STEP = 300, 10
N_ENC = 2400
N_DEC = 2400
REPLY_KINDS = "f" * 6 + "x" * 4
MAX_BYTES = 256

OPTION_VALUES = {
    L.OPT_CONTROLLER: (L.CTRL_ASMC, L.CTRL_SMC, L.CTRL_PDG, L.CTRL_CTPD),
    L.OPT_LAW: (L.LAW_PRINTED, L.LAW_REACHING),
    L.OPT_SIGMA: (L.SIGMA_PAPER, L.SIGMA_PROJECTOR),
    L.OPT_SWITCH: (L.SWITCH_SGN, L.SWITCH_SAT),
    L.OPT_RHO_NORM: (L.RHO_NORM2, L.RHO_PER_AXIS),
    L.OPT_ALLOC: (L.ALLOC_MIN_NORM, L.ALLOC_BOUNDED),
    L.OPT_TRAJ: (L.TRAJ_KIND_CIRCLE, L.TRAJ_KIND_POINTS, L.TRAJ_KIND_HOLD, L.TRAJ_KIND_SINES),
    L.OPT_FK_EXCLUDE: (0, 1, 2, 4),
    L.OPT_VEL_EST: (L.VEL_DIRTY, L.VEL_DIFF, L.VEL_TRACK),
    L.OPT_ADAPT: (L.ADAPT_DIAG, L.ADAPT_FULL),
}
MAIN = (L.OPT_CONTROLLER, L.OPT_LAW, L.OPT_ALLOC, L.OPT_VEL_EST, L.OPT_TRAJ)

# the backend's templates (hal/umac/backend.py) when recorded, and the percent-output form
# (the backend's line has since read back P100 after P101: one more read, which the codec
# packs and parses as any other, so these cases still cover it)
LINE_TEMPLATES = (
    "P100=%d M1101=%.0f M1201=%.0f M1301=%.0f M1401=%.0f M0 #1P#2P#3P#4P P101 #1?#2?#3?#4?",
    "P100=%d M0 #1P#2P#3P#4P P101 #1?#2?#3?#4?",
    "P100=%d #1O%.4f#2O%.4f#3O%.4f#4O%.4f M0 #1P#2P#3P#4P #1?#2?#3?#4?",
)
LINE_SCALES = ((1.0, 327.67, 327.67, 251.2, 251.2), None, None)
M_PER_COUNT = (1 / 131072.0, -1 / 131072.0, 2.5e-7, -3.1e-7)
OFFSET = (0.0, 0.125, -0.01, 0.3)
FAULT_MASK, NEED = 0x64, 1 << 43


def _option_sets(rng) -> list[np.ndarray]:
    sets = []
    grids = np.array(np.meshgrid(*[OPTION_VALUES[s] for s in MAIN], indexing="ij"))
    for combo in grids.reshape(len(MAIN), -1).T:
        o = np.array([rng.choice(OPTION_VALUES[s]) for s in range(L.OPT_SIZE)], dtype=np.int64)
        o[list(MAIN)] = combo
        sets.append(o)
    for _ in range(N_RANDOM_SEQ):
        sets.append(np.array([rng.choice(OPTION_VALUES[s]) for s in range(L.OPT_SIZE)],
                             dtype=np.int64))
    return sets


def _random_state(rng, cstate, p0) -> None:
    cstate[L.CS_RHO:L.CS_RHO + 3] = rng.normal(0.0, 1e-3, 3)
    cstate[L.CS_TAUHAT:L.CS_TAUHAT + 3] = rng.normal(0.0, 20.0, 3)
    cstate[L.CS_QPREV:L.CS_QPREV + 3] = p0 + rng.normal(0.0, 1e-4, 3)
    cstate[L.CS_QDOT:L.CS_QDOT + 3] = rng.normal(0.0, 0.05, 3)
    cstate[L.CS_QFK:L.CS_QFK + 3] = p0 + rng.normal(0.0, 1e-5, 3)
    cstate[L.CS_INIT] = 1.0
    cstate[L.CS_ALPHA] = rng.uniform(-math.pi, math.pi)
    cstate[L.CS_QHAT:L.CS_QHAT + 3] = p0 + rng.normal(0.0, 1e-4, 3)
    cstate[L.CS_AHAT:L.CS_AHAT + 3] = rng.normal(0.0, 1.0, 3)


def _pose(rng, scale=1.0) -> np.ndarray:
    return np.array([rng.uniform(-0.06, 0.06) * scale, rng.uniform(-0.06, 0.06) * scale,
                     rng.uniform(-0.15, 0.15) * scale])


def record_control_step(rng) -> dict:
    arrays = [build_core_arrays(load_config([ROOT / p for p in c])) for c in CONFIGS]
    sets = _option_sets(rng)
    n = len(sets)
    rec = {k: [] for k in ("cfg", "params", "opts", "cstate0", "inp", "out", "status",
                           "cstate1", "p0", "t0", "lead")}
    zs = np.zeros(4)
    for k, opts in enumerate(sets):
        ci = k % len(arrays)
        core = Core(arrays[ci], LeadIn(enabled=bool(rng.random() < 0.7)))
        core.opts[:] = opts
        p0 = _pose(rng)
        t0 = float(rng.choice([0.0, rng.uniform(0.0, 20.0)]))
        try:
            lead = core.activate(p0, t0)
        except ValueError:
            core.lead_in = LeadIn(enabled=False)
            lead = core.activate(p0, t0)
        if rng.random() < 0.6:
            _random_state(rng, core.cstate, p0)
        rec["cstate0"].append(core.cstate.copy())
        amp, freq, ph = rng.normal(0, 2e-3, 3), rng.uniform(0.5, 20.0, 3), rng.uniform(0, 6.3, 3)
        dt0 = core.dt
        t = t0
        inps, outs, sts = [], [], []
        for j in range(N_STEP):
            dt = dt0 * (1.0 + rng.normal(0.0, 0.05)) if rng.random() < 0.5 else dt0
            t = t + dt
            pose = p0 + amp * np.sin(2 * np.pi * freq * (t - t0) + ph)
            inverse_kinematics(core.model, pose, zs)
            zs_in = zs + rng.normal(0.0, 2e-7, 4)
            u = rng.random()
            if u < 0.01:
                zs_in[rng.integers(0, 4)] = np.nan
            elif u < 0.02:
                zs_in += rng.normal(0.0, 5e-3, 4)
            elif u < 0.03:
                dt = 0.0
            st = core.step(zs_in, t, dt)
            inps.append(core.inp.copy())
            outs.append(core.out.copy())
            sts.append(st)
        rec["cfg"].append(ci)
        rec["params"].append(core.params.copy())
        rec["opts"].append(core.opts.copy())
        rec["inp"].append(inps)
        rec["out"].append(outs)
        rec["status"].append(sts)
        rec["cstate1"].append(core.cstate.copy())
        rec["p0"].append(p0)
        rec["t0"].append(t0)
        rec["lead"].append(lead)
    out = {f"cs_{k}": np.array(v) for k, v in rec.items()}
    out["cs_status"] = out["cs_status"].astype(np.int64)
    out["cs_opts"] = out["cs_opts"].astype(np.int64)
    assert out["cs_out"].shape == (n, N_STEP, L.OUT_SIZE)
    return out


def record_plant(rng) -> dict:
    plants = [build_plant_arrays(load_config([ROOT / p for p in c])) for c in CONFIGS]
    rec = {k: [] for k in ("cfg", "model", "plant", "pstate0", "rng0", "forces", "t_end",
                           "status", "pstate", "zs", "mstatus")}
    ws = np.zeros(64)
    zs = np.zeros(4)
    for k in range(PL_SEQ):
        ci = k % len(plants)
        pa = plants[ci]
        model, plant = np.array(pa.model), np.array(pa.plant)
        if rng.random() < 0.3:
            plant[L.PL_ENC_OFFSET:L.PL_ENC_OFFSET + 4] = rng.normal(0.0, 1e-4, 4)
        if rng.random() < 0.3:
            plant[L.PL_NOISE:L.PL_NOISE + 4] = rng.uniform(0.0, 3.0, 4)
        ps = np.zeros(L.PS_SIZE)
        ps[L.PS_Q:L.PS_Q + 3] = _pose(rng, 0.8)
        ps[L.PS_QD:L.PS_QD + 3] = rng.normal(0.0, 0.05, 3)
        ps[L.PS_T] = float(rng.choice([0.0, rng.uniform(0.0, 10.0)]))
        ps[L.PS_FAMP:L.PS_FAMP + 4] = rng.normal(0.0, 100.0, 4)
        rs = rng_seed(int(rng.integers(0, 2**31)))
        rec["cfg"].append(ci)
        rec["model"].append(model)
        rec["plant"].append(plant)
        rec["pstate0"].append(ps.copy())
        rec["rng0"].append(rs.copy())
        fs, tes, sts, pss, zss, msts = [], [], [], [], [], []
        dt = float(rng.choice([5e-4, 1e-3, 2.5e-4]))
        for _ in range(PL_STEP):
            f = rng.normal(0.0, 300.0, 4)
            if rng.random() < 0.05:
                f[rng.integers(0, 4)] = rng.choice([np.nan, np.inf, 1e6])
            te = ps[L.PS_T] + dt * float(rng.choice([1.0, 1.0, 1.0, 0.37, 2.6, 0.0]))
            if rng.random() < 0.02:
                te = ps[L.PS_T] - dt
            st = plant_step(model, plant, ps, f, te, ws)
            mst = plant_measure(model, plant, ps, rs, ws, zs)
            fs.append(f)
            tes.append(te)
            sts.append(st)
            pss.append(ps.copy())
            zss.append(zs.copy())
            msts.append(mst)
        for key, v in (("forces", fs), ("t_end", tes), ("status", sts), ("pstate", pss),
                       ("zs", zss), ("mstatus", msts)):
            rec[key].append(v)
    out = {f"pl_{k}": np.array(v) for k, v in rec.items()}
    for key in ("pl_status", "pl_mstatus"):
        out[key] = out[key].astype(np.int64)
    return out


def _values(rng, n) -> np.ndarray:
    v = rng.normal(0.0, 1.0, n) * 10.0 ** rng.uniform(-9, 11, n)
    kind = rng.integers(0, 7, n)
    v = np.where(kind == 1, np.floor(rng.uniform(-1e8, 1e8, n)) / 1e4 + 0.00005, v)
    v = np.where(kind == 2, rng.integers(-10**6, 10**6, n) / 8.0, v)
    v = np.where(kind == 3, -rng.uniform(0, 5e-5, n), v)
    v = np.where(kind == 4, rng.integers(-10**9, 10**9, n).astype(float), v)
    v = np.where(kind == 5, rng.uniform(-32767.0, 32767.0, n), v)
    return v


def _bytes_row(data: bytes) -> np.ndarray:
    row = np.zeros(MAX_BYTES, dtype=np.uint8)
    row[:len(data)] = np.frombuffer(data, dtype=np.uint8)
    return row


def record_encode(rng) -> dict:
    lines = [CycleLine(f, s) for f, s in zip(LINE_TEMPLATES, LINE_SCALES)]
    specials = [0.0, -0.0, 0.5, -0.5, 1.5, 2.5, -2.5, 0.125, 0.375, 5e-5, -5e-5, 1e-300,
                2.0 ** 52 / 1e4, 2.0 ** 52, 1e17, np.nan, np.inf, -np.inf]
    vals = _values(rng, 4 * N_ENC).reshape(N_ENC, 4)
    vals[:len(specials), 0] = specials
    rec = {k: [] for k in ("template", "inputs", "bytes", "n", "fast")}
    for k in range(N_ENC):
        ti = k % len(lines)
        line = lines[ti]
        x = np.concatenate(([float(rng.integers(1, 10**6))], vals[k]))[:line.inputs.shape[0]]
        if rng.random() < 0.01:
            x[0] = 0.5
        line.inputs[:] = x
        before = line.n_general
        got = bytes(line.encode())
        rec["template"].append(ti)
        rec["inputs"].append(np.concatenate((x, np.zeros(5 - x.shape[0]))))
        rec["bytes"].append(_bytes_row(got))
        rec["n"].append(len(got))
        rec["fast"].append(int(line.n_general == before))
    out = {f"enc_{k}": np.array(v) for k, v in rec.items()}
    for key in ("enc_template", "enc_n", "enc_fast"):
        out[key] = out[key].astype(np.int64)
    return out


def _number_text(rng) -> str:
    form = int(rng.integers(0, 9))
    x = rng.normal(0.0, 1.0) * 10.0 ** rng.uniform(-6, 8)
    if form == 0:
        return repr(x)
    if form == 1:
        return f"{x:.3e}"
    if form == 2:
        return str(int(rng.integers(-2**40, 2**40)))
    if form == 3:
        return f"{x:+.7f}"
    if form == 4:
        digits = "".join(rng.choice(list("0123456789"), int(rng.integers(1, 20))))
        return digits[:3] + "." + digits[3:]
    if form == 5:
        return f"{x:.2f}E{int(rng.integers(-25, 25)):+d}"
    return f"{x:.5f}".rstrip("0").rstrip(".")


def _reply_bytes(rng) -> bytes:
    u = rng.random()
    counts = [_number_text(rng) for _ in range(4)]
    words = [f"{int(w):012X}" for w in rng.integers(0, 1 << 48, 4)]
    if rng.random() < 0.2:
        words = [w.lower() for w in words]
    lines = [str(int(rng.integers(0, 2**24)))] + counts + [_number_text(rng)] + words
    if u < 0.75:
        return P.format_text_reply(lines)
    if u < 0.80:
        return P.format_error_reply(int(rng.integers(1, 20)))
    if u < 0.85:
        return P.format_text_reply(lines[:int(rng.integers(1, 10))])
    if u < 0.90:
        data = bytearray(P.format_text_reply(lines))
        data[int(rng.integers(0, len(data)))] = int(rng.integers(0, 256))
        return bytes(data)
    if u < 0.95:
        lines[int(rng.integers(0, 10))] = rng.choice(["", "nan", "inf", "1e999", "0x1F", "--1",
                                                      "1.2.3", "FFFFFFFFFFFFFFFF"])
        return P.format_text_reply(lines)
    return b"\x02" + b"PLC MSG\r" + P.format_text_reply(lines)


def _lines_row(lines) -> np.ndarray:
    return _bytes_row("\n".join(lines).encode("latin-1")[:MAX_BYTES])


def record_decode(rng) -> dict:
    reply = CycleReply(REPLY_KINDS)
    for i in range(4):
        reply.set_affine(1 + i, M_PER_COUNT[i], OFFSET[i])
        reply.set_masks(6 + i, FAULT_MASK, NEED)
    rec = {k: [] for k in ("bytes", "n", "r", "values", "words", "kind", "error", "lines",
                           "nlines", "general", "gvalues", "gwords")}
    for _ in range(N_DEC):
        data = _reply_bytes(rng)[:MAX_BYTES]
        buf = np.frombuffer(bytearray(data), dtype=np.uint8)
        reply.values[:] = 0.0
        reply.words[:] = 0
        r = reply.decode(buf, len(data))
        rec["bytes"].append(_bytes_row(data))
        rec["n"].append(len(data))
        rec["r"].append(r)
        rec["values"].append(reply.values.copy())
        rec["words"].append(reply.words.copy())
        parser = P.ReplyParser()
        parser.expect(P.VR_PMAC_GETRESPONSE)
        got = parser.feed(data)
        kind, err, lines = (-1, 0, ()) if not got else (int(got[0].kind), got[0].error_code,
                                                        got[0].lines)
        rec["kind"].append(kind)
        rec["error"].append(err)
        rec["lines"].append(_lines_row(lines))
        rec["nlines"].append(len(lines))
        reply.values[:] = 0.0
        reply.words[:] = 0
        try:
            g = reply.from_lines(lines)
        except ValueError:
            g = -2
        rec["general"].append(g)
        rec["gvalues"].append(reply.values.copy())
        rec["gwords"].append(reply.words.copy())
    out = {f"dec_{k}": np.array(v) for k, v in rec.items()}
    for key in ("dec_n", "dec_r", "dec_kind", "dec_error", "dec_nlines", "dec_general"):
        out[key] = out[key].astype(np.int64)
    return out


def record() -> dict:
    data = {}
    data.update(record_control_step(np.random.default_rng(20261223)))
    data.update(record_plant(np.random.default_rng(1223)))
    data.update(record_encode(np.random.default_rng(12)))
    data.update(record_decode(np.random.default_rng(23)))
    return data


def main() -> None:
    data = record()
    np.savez_compressed(DATA, **data)
    n_cs = data["cs_out"].shape[0] * data["cs_out"].shape[1]
    n_pl = data["pl_pstate"].shape[0] * data["pl_pstate"].shape[1]
    print(f"{DATA}: {DATA.stat().st_size / 1e6:.2f} MB; control_step {n_cs}, plant {n_pl}, "
          f"encode {data['enc_n'].shape[0]}, decode {data['dec_n'].shape[0]} cases")


if __name__ == "__main__":
    main()
