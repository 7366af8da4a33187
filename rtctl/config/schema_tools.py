"""Schema sections of the bring-up tools: ``probe`` and ``commission`` (rtctl probe /
rtctl commission --hal umac, docs/umac.md) and ``tune`` (rtctl tune, docs/tuning.md); the
sections are part of :data:`rtctl.config.schema.SCHEMA`."""

from __future__ import annotations

from rtctl.config.spec import Key, Section

__all__ = ["PROBE", "COMMISSION", "TUNE"]


def _v(kind, value, n, **kw) -> Key:
    """A fixed-length vector key (a scalar default is repeated ``n`` times)."""
    return Key(kind, list(value) if isinstance(value, (list, tuple)) else [value] * n,
               shape=(n,), **kw)


# ----------------------------------------------------------------------------- bring-up tools
PROBE = Section("rtctl probe: the card's reply time to the cycle line (amplifiers off).", {
    "rates_hz": Key(float, [250.0, 500.0, 1000.0, 2000.0], shape=(None,), unit="Hz", lo=1,
                    hi=20000, doc="rates probed, each for seconds_per_rate"),
    "seconds_per_rate": Key(float, 5.0, unit="s", lo=0, lo_open=True, hi=3600,
                            doc="probe length per rate"),
    "past_fraction_max": Key(float, 0.001, lo=0, lo_open=True, hi=1,
                             doc="a rate passes with a smaller fraction of replies past the "
                                 "deadline (hal.umac.exchange_timeout_fraction x period)"),
    "line": Key(str, "zero_outputs", choices=("zero_outputs", "read_only"),
                doc="zero_outputs: the cycle line with 0 DAC written to the output registers "
                    "(the loop's line); read_only: its read part only"),
})

COMMISSION = Section("rtctl commission: guided checks before the first powered run.", {
    "force_share": Key(float, 0.01, lo=0, lo_open=True, hi=0.1,
                       doc="push per motor as a share of allocation.force_max, on top of the "
                           "hold forces"),
    "push_s": Key(float, 0.04, unit="s", lo=0, lo_open=True, hi=2,
                  doc="length of each push (one each way per motor)"),
    "travel_m": Key(float, 0.004, unit="m", lo=0, lo_open=True, hi=0.05,
                    doc="stop at once when any slider moves farther than this from its start"),
    "speed_max_m_s": Key(float, 0.2, unit="m/s", lo=0, lo_open=True, hi=2,
                         doc="stop at once when any slider moves faster than this"),
    "rest_pose": Key(float, None, shape=(3,), nullable=True, unit="m, m, rad",
                     doc="the pose the platform rests at, measured by hand (names an offset "
                         "per slider); null = the FK residual check only"),
    "rest_tolerance_m": Key(float, 2e-4, unit="m", lo=0, lo_open=True,
                            doc="largest slider error at rest against rest_pose"),
    "scale_tolerance": Key(float, 0.005, lo=0, lo_open=True, hi=0.5,
                           doc="largest relative encoder scale error (counts_per_metre)"),
    "model_tolerance": Key(float, 0.25, lo=0, lo_open=True, hi=1,
                           doc="relative error of the model in each entry of the predicted "
                               "push response, after each push's gain is fitted (mapping and "
                               "sign)"),
    "match_margin": Key(float, 25.0, lo=1, hi=1000,
                        doc="chi2 by which a wiring must explain the pushes better than "
                            "another to be told from it; a fit explains them at chi2 <= 12 + "
                            "this (mapping and sign)"),
    "gain_tolerance": Key(float, 0.3, lo=0, lo_open=True, hi=1,
                          doc="largest relative difference between a push's measured and "
                              "predicted size (drive train, masses, drive scaling)"),
})
# ----------------------------------------------------------------------------- tune
TUNE = Section("rtctl tune: gain design for a rate and a delay (docs/tuning.md).", {
    "duration_s": Key(float, 3.0, unit="s", lo=0, lo_open=True,
                      doc="simulated time per candidate and plant; the error is scored after the "
                          "lead-in + 0.5 s"),
    "search": Section("The gains searched: log-spaced grid, then local refinement.", {
        "Lambda": _v(float, [10.0, 1000.0], 2, unit="1/s", lo=0, lo_open=True,
                     doc="[lowest, highest] sliding-surface slope (y axis; the other axes keep "
                         "their configured ratio to it)"),
        "k_reaching": _v(float, [5.0, 500.0], 2, unit="1/s", lo=0, lo_open=True,
                         doc="[lowest, highest] reaching gain k when controller.law = reaching"),
        "k_printed": _v(float, [40.0, 4000.0], 2, unit="N s/m", lo=0, lo_open=True,
                        doc="[lowest, highest] reaching gain k when controller.law = printed"),
        "gamma": _v(float, [200.0, 20000.0], 2, unit="N/m", lo=0, lo_open=True,
                    doc="[lowest, highest] adaptation rate of tau_hat (y axis; asmc only), "
                        "searched when gamma_points > 0"),
        "gamma_points": Key(int, 0, lo=0, hi=50,
                            doc="grid points of gamma; 0 keeps the configured gamma"),
        "points": Key(int, 7, lo=1, hi=50, doc="grid points per searched gain (log-spaced)"),
        "refine_steps": Key(int, 2, lo=0, hi=10,
                            doc="local refinement rounds around the best (each halves the "
                                "log step)"),
    }),
    "uncertainty": Section("The plants every candidate must pass and is scored on: the corners "
                           "of these ranges (they replace the configured plant keys).", {
        "mass_scale": _v(float, [0.7, 1.3], 2, lo=0.1, hi=10,
                         doc="[lowest, highest] plant.mass_scale (+-30 %)"),
        "rotor_inertia": _v(float, [1.43e-4, 1.63e-4], 2, unit="kg m^2", lo=0,
                            doc="[lowest, highest] plant.drive_train.rotor_inertia, every slider "
                                "(HF-KP73 without / with brake, VERIFY)"),
        "amplifier_bandwidth": _v(float, [600.0, 900.0], 2, unit="Hz", lo=1,
                                  doc="[lowest, highest] plant.drive_train.amplifier_bandwidth_hz, "
                                      "every slider (MR-J3-70A: the catalogue's 900 Hz speed "
                                      "response as the upper end, VERIFY)"),
        "viscous": _v(float, [0.0, 20.0], 2, unit="N s/m", lo=0,
                      doc="[lowest, highest] plant.drive_train.friction.viscous, every slider "
                          "(config/disturbed.yaml: 20)"),
        "coulomb": _v(float, [0.0, 5.0], 2, unit="N", lo=0,
                      doc="[lowest, highest] plant.drive_train.friction.coulomb, every slider, "
                          "simulation only (config/disturbed.yaml: 5)"),
    }),
    "margin": Section("How far inside the stability boundary a candidate must stay.", {
        "max_spectral_radius": Key(float, 0.995, lo=0, lo_open=True, hi=1, hi_open=True,
                                   doc="largest fast-mode spectral radius of the sampled loop at "
                                       "every corner (gain_check.max_spectral_radius is 0.999)"),
        "extra_delay_cycles": Key(int, 1, lo=0, hi=5,
                                  doc="the check also runs with up to this many more cycles of "
                                      "delay (a UMAC reply deadline of 2 periods accepts one more)"),
    }),
})


# ----------------------------------------------------------------------------- identification
