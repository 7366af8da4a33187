"""Replay of the golden cases (``tests/golden/golden.npz``, recorded by
``python3 -m tests.golden.record``): the fused control step, the sim plant and the UMAC cycle
codec must give bit for bit the recorded outputs (raw bytes compared, so NaN payloads and
signed zeros count)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hal.umac import protocol as P
from hal.umac.cycle_codec import CycleLine, CycleReply
from rtctl.model import layout as L
from rtctl.control.core import control_step
from sim_hal.plant import plant_measure, plant_step

DATA = Path(__file__).resolve().parent / "golden" / "golden.npz"


@pytest.fixture(scope="module")
def golden():
    with np.load(DATA) as data:
        return {k: data[k] for k in data.files}


def _same(a, b) -> bool:
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_enough_cases(golden):
    n = (golden["cs_out"].shape[0] * golden["cs_out"].shape[1]
         + golden["pl_pstate"].shape[0] * golden["pl_pstate"].shape[1]
         + golden["enc_n"].shape[0] + golden["dec_n"].shape[0])
    assert n >= 10_000
    # every option value of every slot occurs
    from golden.record import OPTION_VALUES
    for slot, values in OPTION_VALUES.items():
        assert set(np.unique(golden["cs_opts"][:, slot]).tolist()) == set(values), slot


# The recording predates the run's start moving from the parameters to the controller state:
# its params hold the start in the trajectory block (P0 at 10..12, T0 at 13, the planned
# lead-in at 9, 43 slots) and its cstate has the 23 slots before CS_START. Its gains are the 35
# slots of the gain blocks declared then (GAIN_GAMMA .. GAIN_VEL_BANDWIDTH); a gain declared
# in the controller table since has its slots after them (tests/test_controllers.py keeps the
# recorded ones in place) and takes the configuration's value: no recorded law reads it. The
# replay moves the start into the state, checks that what is left is exactly the configured
# parameters, and runs on those (read-only, as the loop does).
_REC_TRAJ_LEAD, _REC_TRAJ_P0, _REC_TRAJ_T0, _REC_TRAJ_SIZE = 9, 10, 13, 43
_REC_GAIN_SIZE = 35
_REC_OFF_LIMITS = L.OFF_GAINS + _REC_GAIN_SIZE
_REC_OFF_TRAJ = _REC_OFF_LIMITS + L.LIM_SIZE


def _replay_arrays(g, k, built):
    """``(params, cstate0, n_state)`` of recorded sequence ``k`` in the current layout;
    ``n_state`` is the number of recorded state slots (compared at the end)."""
    params = np.array(g["cs_params"][k], dtype=np.float64, order="C")
    cstate = np.array(g["cs_cstate0"][k], dtype=np.float64, order="C")
    if cstate.shape[0] == L.CS_SIZE:
        params.flags.writeable = False
        return params, cstate, L.CS_SIZE
    assert cstate.shape[0] == L.CS_START
    assert params.shape[0] == _REC_OFF_TRAJ + _REC_TRAJ_SIZE + L.DRV_SIZE
    rec_traj = params[_REC_OFF_TRAJ:_REC_OFF_TRAJ + _REC_TRAJ_SIZE]
    start = np.zeros(L.START_SIZE)
    start[L.START_P0:L.START_P0 + 3] = rec_traj[_REC_TRAJ_P0:_REC_TRAJ_P0 + 3]
    start[L.START_T0] = rec_traj[_REC_TRAJ_T0]
    start[L.START_LEAD] = rec_traj[_REC_TRAJ_LEAD]
    assert _same(start[L.START_P0:L.START_P0 + 3], g["cs_p0"][k])
    assert start[L.START_T0] == g["cs_t0"][k] and start[L.START_LEAD] == g["cs_lead"][k]
    now = built[int(g["cs_cfg"][k])]
    rest = np.concatenate((params[:_REC_OFF_LIMITS],                   # model, recorded gains
                           now[_REC_OFF_LIMITS:L.OFF_LIMITS],          # gains declared since
                           params[_REC_OFF_LIMITS:_REC_OFF_TRAJ + _REC_TRAJ_LEAD],
                           rec_traj[_REC_TRAJ_T0 + 1:],
                           params[_REC_OFF_TRAJ + _REC_TRAJ_SIZE:]))
    # every slot but TRAJ_LEAD_MIN (the configured minimum; the recording held the planned
    # lead-in there) is the configuration's
    assert _same(np.delete(now, L.OFF_TRAJ + L.TRAJ_LEAD_MIN), rest), k
    new_state = np.zeros(L.CS_SIZE)
    new_state[:L.CS_START] = cstate
    new_state[L.CS_START:L.CS_START + L.START_SIZE] = start
    return now, new_state, L.CS_START


@pytest.fixture(scope="module")
def built_params():
    from golden.record import CONFIGS, ROOT
    from rtctl.config.build import build_core_arrays
    from rtctl.config.loader import load_config
    return [build_core_arrays(load_config([ROOT / p for p in c])).params for c in CONFIGS]


def test_control_step_is_bit_identical(golden, built_params):
    g = golden
    n_seq, n_step = g["cs_out"].shape[:2]
    ws = np.zeros(L.WS_SIZE)
    out = np.zeros(L.OUT_SIZE)
    bad = []
    for k in range(n_seq):
        params, cstate, n_state = _replay_arrays(g, k, built_params)
        before, start0 = params.copy(), cstate[L.CS_START:].copy()
        assert not params.flags.writeable
        opts = np.array(g["cs_opts"][k], dtype=np.int64, order="C")
        ws[:] = 0.0
        for j in range(n_step):
            inp = np.array(g["cs_inp"][k, j], dtype=np.float64, order="C")
            st = control_step(params, opts, cstate, inp, ws, out)
            if st != g["cs_status"][k, j] or not _same(out, g["cs_out"][k, j]):
                bad.append((k, j, opts.tolist(), st, int(g["cs_status"][k, j]),
                            np.flatnonzero(out.view(np.uint64)
                                           != g["cs_out"][k, j].view(np.uint64)).tolist()))
                break
        else:
            if not _same(cstate[:n_state], g["cs_cstate1"][k]):
                bad.append((k, "final state", opts.tolist()))
            if not _same(cstate[L.CS_START:], start0):
                bad.append((k, "start written"))
        if not _same(params, before):
            bad.append((k, "params written"))
    assert not bad, f"{len(bad)} of {n_seq} sequences differ, first: {bad[:3]}"


def test_plant_is_bit_identical(golden):
    g = golden
    n_seq, n_step = g["pl_pstate"].shape[:2]
    ws = np.zeros(64)          # one scratch for all, as recorded
    zs = np.zeros(4)
    bad = []
    for k in range(n_seq):
        model = np.array(g["pl_model"][k], dtype=np.float64, order="C")
        plant = np.array(g["pl_plant"][k], dtype=np.float64, order="C")
        ps = np.array(g["pl_pstate0"][k], dtype=np.float64, order="C")
        rs = np.array(g["pl_rng0"][k], dtype=np.uint64, order="C")
        for j in range(n_step):
            f = np.array(g["pl_forces"][k, j], dtype=np.float64, order="C")
            st = plant_step(model, plant, ps, f, float(g["pl_t_end"][k, j]), ws)
            mst = plant_measure(model, plant, ps, rs, ws, zs)
            if (st != g["pl_status"][k, j] or mst != g["pl_mstatus"][k, j]
                    or not _same(ps, g["pl_pstate"][k, j]) or not _same(zs, g["pl_zs"][k, j])):
                bad.append((k, j, st, int(g["pl_status"][k, j])))
                break
    assert not bad, f"{len(bad)} of {n_seq} plant sequences differ, first: {bad[:3]}"


def test_cycle_line_encoding_is_bit_identical(golden):
    from golden.record import LINE_SCALES, LINE_TEMPLATES
    g = golden
    lines = [CycleLine(f, s) for f, s in zip(LINE_TEMPLATES, LINE_SCALES)]
    bad = []
    for k in range(g["enc_n"].shape[0]):
        line = lines[int(g["enc_template"][k])]
        nf = line.inputs.shape[0]
        line.inputs[:] = g["enc_inputs"][k, :nf]
        before = line.n_general
        got = bytes(line.encode())
        n = int(g["enc_n"][k])
        want = g["enc_bytes"][k, :n].tobytes()
        if got != want or int(line.n_general == before) != g["enc_fast"][k]:
            bad.append((k, g["enc_inputs"][k, :nf].tolist(), got, want))
    assert not bad, f"{len(bad)} encodings differ, first: {bad[:3]}"


def test_cycle_reply_decoding_is_bit_identical(golden):
    from golden.record import FAULT_MASK, M_PER_COUNT, NEED, OFFSET, REPLY_KINDS
    g = golden
    reply = CycleReply(REPLY_KINDS)
    for i in range(4):
        reply.set_affine(1 + i, M_PER_COUNT[i], OFFSET[i])
        reply.set_masks(6 + i, FAULT_MASK, NEED)
    bad = []
    for k in range(g["dec_n"].shape[0]):
        n = int(g["dec_n"][k])
        data = g["dec_bytes"][k, :n].tobytes()
        buf = np.frombuffer(bytearray(data), dtype=np.uint8)
        reply.values[:] = 0.0
        reply.words[:] = 0
        r = reply.decode(buf, n)
        ok = (r == g["dec_r"][k] and _same(reply.values, g["dec_values"][k])
              and _same(reply.words, g["dec_words"][k]))
        parser = P.ReplyParser()
        parser.expect(P.VR_PMAC_GETRESPONSE)
        got = parser.feed(data)
        kind, err, lines = (-1, 0, ()) if not got else (int(got[0].kind), got[0].error_code,
                                                        got[0].lines)
        text = np.zeros(g["dec_lines"].shape[1], dtype=np.uint8)
        enc = "\n".join(lines).encode("latin-1")[:text.shape[0]]
        text[:len(enc)] = np.frombuffer(enc, dtype=np.uint8)
        ok &= (kind == g["dec_kind"][k] and err == g["dec_error"][k]
               and len(lines) == g["dec_nlines"][k] and _same(text, g["dec_lines"][k]))
        reply.values[:] = 0.0
        reply.words[:] = 0
        try:
            gen = reply.from_lines(lines)
        except ValueError:
            gen = -2
        ok &= (gen == g["dec_general"][k] and _same(reply.values, g["dec_gvalues"][k])
               and _same(reply.words, g["dec_gwords"][k]))
        if not ok:
            bad.append((k, data))
    assert not bad, f"{len(bad)} replies differ, first: {bad[:3]}"
