"""Schema sections of the identification: ``identify`` and ``trajectory.sines`` (the
excitation trajectory), with the consistency check of the latter (see :mod:`.schema`)."""

from __future__ import annotations

from rtctl.config.spec import ConfigError, Key, Section
from rtctl.model.layout import TRAJ_SINES_N

__all__ = ["IDENTIFY", "SINES", "check_sines"]

_ASSUME = "assumption"


def _vec(value, n, **kw) -> Key:
    """A fixed-length float vector key."""
    return Key(float, list(value), shape=(n,), **kw)


_N = TRAJ_SINES_N
SINES = Section(f"Sums of {_N} sines per axis about (center, beta) in a window that starts and "
                "ends at rest (trajectory.kind sines; the identification's excitation).", {
    "duration": Key(float, 6.0, unit="s", lo=0, lo_open=True,
                    doc="length of the window; the reference holds the centre after it"),
    "ramp": Key(float, 1.0, unit="s", lo=0, lo_open=True,
                doc="quintic ramp of the window at each end, <= duration / 2"),
    "amplitude": Key(float, [[0.01, 0.005, 0.0025], [0.01, 0.005, 0.0025], [0.1, 0.05, 0.025]],
                     shape=(3, _N), unit="m, m, rad",
                     doc=f"amplitudes, one row per axis (y, z, beta), {_N} sines each"),
    "frequency": Key(float, [[0.5, 1.1, 1.7], [0.7, 1.3, 2.3], [0.4, 0.9, 1.9]], shape=(3, _N),
                     unit="Hz", lo=0, doc="frequencies, rows as amplitude"),
    "phase": Key(float, [[0.0] * _N] * 3, shape=(3, _N), unit="rad",
                 doc="phases at the start of the window, rows as amplitude"),
})


def check_sines(traj, qmin, qmax, source: str) -> list:
    """``trajectory.sines`` when the kind is sines: the window holds both ramps, and the
    centre plus the sum of the amplitudes stays inside the position limits per axis."""
    if traj["kind"] != "sines":
        return []
    sn, errors = traj["sines"], []
    if not sn["duration"] >= 2.0 * sn["ramp"]:
        errors.append(ConfigError(source, "trajectory.sines.duration", "must be >= 2 * "
                                  f"trajectory.sines.ramp = {2.0 * sn['ramp']:g} (unit s)",
                                  sn["duration"]))
    centre = [traj["center"][0], traj["center"][1], traj["beta"]]
    for i, axis in enumerate(("y", "z", "beta")):
        c, a = centre[i], sum(abs(x) for x in sn["amplitude"][i])
        if qmin[i] < qmax[i] and not (qmin[i] <= c - a and c + a <= qmax[i]):
            errors.append(ConfigError(
                source, f"trajectory.sines.amplitude[{i}]", f"{axis} may reach [{c - a:g}, "
                f"{c + a:g}], outside the supervisor position limits [{qmin[i]:g}, {qmax[i]:g}]",
                sn["amplitude"][i]))
    return errors


IDENTIFY = Section("Identification of the machine's parameters (rtctl identify, "
                   "docs/identification.md).", {
    "output": Key("path", "runs/identified.yaml", nullable=True,
                  doc="overlay with the identified machine.* keys, written only when every "
                      "check passes; null = none"),
    "record_dir": Key("path", "runs/identify", nullable=True,
                      doc="folder of the excitation and validation runs' records; null = "
                          "in memory only"),
    "parameters": Key(str, ["rigid", "viscous", "coulomb", "offset"], shape=(None,),
                      choices=("rigid", "viscous", "coulomb", "offset", "reflected"),
                      doc="parameter groups fitted: rigid (masses, I_p), viscous and coulomb "
                          "(slider friction), offset (slider force offsets), reflected (rotor "
                          "inertia reflected to each slider)"),
    "coulomb_smoothing_speed": Key(float, 1e-3, unit="m/s", lo=0, lo_open=True,
                                   doc="v_eps of the Coulomb term Fc tanh(v / v_eps) in the fit "
                                       f"({_ASSUME})"),
    "rank_tolerance": Key(float, 0.003, lo=0, lo_open=True, hi=1, hi_open=True,
                          doc="a parameter whose column of the measured regressor (unit-norm "
                              "columns, QR in order) keeps less than this share off the earlier "
                              "ones is grouped with them (not told apart by the excitation); "
                              "a grouped column's remainder biases the others (0.03 grouped "
                              "m_l3 and biased I_p by -54 %)"),
    "excitation": Section("Excitation runs: sums of sines per axis (trajectory.kind sines) about "
                          "the start pose, within the limits; frequencies and phases from a "
                          "random search for the best-conditioned regressor.", {
        "segments": Key(int, 4, lo=1, hi=100, doc="runs of the excitation"),
        "segment_s": Key(float, 6.0, unit="s", lo=0.5, hi=600,
                         doc="window of the sines in each run (trajectory.sines.duration)"),
        "ramp_s": Key(float, 0.8, unit="s", lo=0, lo_open=True,
                      doc="ramp of the window at each end (trajectory.sines.ramp), <= segment_s / 2"),
        "candidates": Key(int, 12, lo=1, hi=10000, doc="random segment sets compared"),
        "seed": Key(int, 0, lo=0, doc="seed of the random search"),
        "amplitude": _vec([0.03, 0.03, 0.3], 3, unit="m, m, rad", lo=0,
                          doc="largest peak of each axis' sum of sines about the start pose "
                              "(shrunk per run until the limits hold)"),
        "frequency": _vec([0.2, 2.0], 2, unit="Hz", lo=0, lo_open=True,
                          doc="range [min, max] the sines' frequencies are drawn from"),
        "force_fraction": Key(float, 0.8, lo=0, lo_open=True, hi=1,
                              doc="share of the force bounds / trips the nominal forces may use"),
        "position_margin": Key(float, 0.005, unit="m, rad", lo=0,
                               doc="distance kept from the supervisor's position limits"),
        "sample_hz": Key(float, 50.0, unit="Hz", lo=1, hi=10000,
                         doc="sampling of the reference for the limit checks and the design"),
    }),
    "validation": Section("The second, different trajectory the fit is checked on.", {
        "segments": Key(int, 2, lo=1, hi=100, doc="runs of the validation"),
        "seed": Key(int, 1, lo=0, doc="seed of its random design (differs from the excitation's)"),
    }),
    "filter": Section("Signal processing of the recorded runs.", {
        "cutoff_hz": Key(float, 25.0, unit="Hz", lo=0, lo_open=True,
                         doc="cutoff of the zero-phase Butterworth low pass on pose and forces"),
        "order": Key(int, 4, lo=1, hi=10, doc="order of the low pass (run forwards and backwards)"),
        "trim_s": Key(float, 0.15, unit="s", lo=0, doc="dropped at both ends of each run "
                      "(filter transients)"),
        "sample_hz": Key(float, 200.0, unit="Hz", lo=1, doc="rate the samples are decimated to"),
    }),
    "checks": Section("The overlay is written only when the fit passes all of these.", {
        "max_condition": Key(float, 2000.0, lo=1, doc="condition number of the measured base "
                             "regressor (columns scaled to unit norm)"),
        "max_residual": Key(float, 0.05, lo=0, lo_open=True,
                            doc="fit residual, rms over rms of the task forces' variation"),
        "max_validation_error": Key(float, 0.1, lo=0, lo_open=True,
                                    doc="validation force prediction error, rms over rms of "
                                        "the task forces' variation"),
    }),
})
