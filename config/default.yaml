# rtctl default configuration: the paper's machine (Sec. 5) in simulation.
#
# Every key of the schema (rtctl/config/schema.py) is stated here with its unit in [brackets],
# its meaning and its source: "paper Sec. 5" (or another section / equation of the paper) for
# values taken from the paper, "assumption" for values the paper does not give. Keys with no
# source are software settings. Units are SI (m, rad, kg, N, N m, s).
#
# This file equals the schema defaults except for the simulated plant's uncertainty, which is
# off here (see config/disturbed.yaml for +20 % masses, tau_d and friction):
#   plant.drive_train.friction.viscous, plant.drive_train.friction.coulomb,
#   plant.disturbance.amplitude = 0
# The drive train (rotor inertia, screw, amplifier lag) is the same in the model and the plant
# here; config/drive_train.yaml makes the plant differ in each of its terms.
#
# Check a file:   rtctl check-config config/default.yaml --set controller.type=smc

# --- The manipulator's model as the controller sees it (paper Sec. 5).
machine:
  # Rigid-body masses.
  masses:
    platform: 8.103   # [kg] moving platform mass m_p (paper Sec. 5); > 0
    # [kg] slider masses m_b1..m_b4 (paper Sec. 5); each >= 0
    sliders: [11.815, 11.815, 16.401, 70.318]
    legs: [10.875, 10.875, 8.525]   # [kg] leg masses m_l1..m_l3 (paper Sec. 5); each >= 0
  # [kg m^2] platform inertia about the beta axis I_p = 1/2 m_p r1^2 (assumption: the paper gives
  # none); >= 0
  platform_inertia: 0.039046
  leg_lengths: [0.269, 0.269, 0.216]   # [m] leg lengths L1..L3 (paper Sec. 5); each > 0
  # [m] platform joint radii r1..r3 = |P_i O'| (paper Sec. 5); each > 0
  platform_radii: [0.09817, 0.09817, 0.14]
  # [m] base joint radii R1..R3 = |B_i O| (paper Sec. 5); each > 0
  base_radii: [0.21391, 0.21391, 0.2078]
  gravity: 9.81   # [m/s^2] gravitational acceleration along -Z (paper eq. 20); >= 0
  # Servo motor, ball screw and amplifier of each slider as the controller models them (reflected
  # inertia, efficiency and force offset in the model and feedforward, friction compensated;
  # docs/model.md section 8).
  drive_train:
    # [kg m^2] motor rotor inertia J_rotor per slider (Mitsubishi HF-KP73B, with brake, MR-J3
    # catalogue: 1.43e-4 without brake + 0.20e-4 brake, VERIFY); reflected to the slider as
    # J_rotor (2 pi / lead)^2; each >= 0
    rotor_inertia: [1.63e-4, 1.63e-4, 1.63e-4, 1.63e-4]
    # [m] ball-screw lead per slider (assumption: 10 mm, VERIFY); each in [0.0001, 0.1]
    screw_lead: [0.01, 0.01, 0.01, 0.01]
    # ball-screw efficiency eta: slider force = eta * motor torque * 2 pi / lead (assumption:
    # 0.9, VERIFY); each in [0.1, 1]
    screw_efficiency: [0.9, 0.9, 0.9, 0.9]
    # [Hz] torque-loop bandwidth of the amplifier, a first-order lag on the force; .inf = no lag
    # (Mitsubishi MR-J3-70A, catalogue speed frequency response 900 Hz; the torque loop is
    # faster, so this is a lower bound, VERIFY); each >= 1
    amplifier_bandwidth_hz: [900.0, 900.0, 900.0, 900.0]
    # Slider friction F_v v + F_c tanh(v / v_eps) compensated by the feedforward (0 = none until
    # identified).
    friction:
      viscous: [0.0, 0.0, 0.0, 0.0]   # [N s/m] viscous coefficient (assumption, VERIFY); each >= 0
      coulomb: [0.0, 0.0, 0.0, 0.0]   # [N] Coulomb level (assumption, VERIFY); each >= 0
      smoothing_speed: 0.001   # [m/s] tanh smoothing speed v_eps (assumption); > 0
    # [N] constant force added at the slider (amplifier offset, unbalanced load) (assumption: 0)
    force_offset: [0.0, 0.0, 0.0, 0.0]

# --- The control law and its options.
controller:
  # asmc: the paper's synchronized adaptive SMC; smc: conventional SMC; pd_gravity: PD + gravity
  # compensation; computed_torque: computed-torque PD; one of: asmc, smc, pd_gravity,
  # computed_torque
  type: asmc
  # printed: eq. (35) as printed; reaching: the form that enforces the reaching law (33) (see
  # docs/model.md); one of: printed, reaching
  law: printed
  # paper: eq. (29) as printed; projector: n n^T (corrected eq. 27); one of: paper, projector
  sigma: paper
  switching: sgn   # sgn(s) as in eq. (35), or sat(s/phi) with boundary layer phi; one of: sgn, sat
  # norm2: k_w ||rho||_2 sgn(s) as printed; per_axis: k_w |rho_i| sgn(s_i); one of: norm2, per_axis
  rho_norm: norm2
  # diagonal: the paper's (I + Gamma sigma)_ii s_i; full: (I + Gamma sigma)^T s; one of: diagonal,
  # full
  adaptation: diagonal
  # Controller gains, per axis [y, z, beta].
  gains:
    Gamma: [0.3, 0.3, 0.3]   # synchronisation (contour) error weight (paper Sec. 5); each in [0, 1]
    Lambda: [600.0, 600.0, 600.0]   # [1/s] sliding-surface slope (paper Sec. 5); each > 0
    k: [400.0, 400.0, 400.0]   # [N s/m, N m s/rad] reaching gain (paper Sec. 5); each >= 0
    # [N/m, N m/rad] weighted-integral switching gain (paper Sec. 5); each >= 0
    k_w: [10.0, 10.0, 10.0]
    k_f: [-5.0, -5.0, -5.0]   # [1/s] rho leak, < 0 (paper Sec. 5); each < 0
    # [N/m, N m/rad] adaptation rate of tau_hat (assumption: the paper gives none); each >= 0
    gamma: [2000.0, 2000.0, 20.0]
    # [m/s, rad/s] boundary-layer width of sat(s/phi) (assumption); each > 0
    phi: [0.005, 0.005, 0.005]
    # [N, N m] switching gain of the conventional SMC (assumption); each >= 0
    k_sw: [200.0, 200.0, 5.0]
    # [N/m, N m/rad] PD baselines: proportional gain (assumption); each >= 0
    kp: [400000.0, 400000.0, 2000.0]
    # [N s/m, N m s/rad] PD baselines: derivative gain (assumption); each >= 0
    kd: [4000.0, 4000.0, 40.0]
    # [N, N m] |tau_hat| clamp, anti-windup (assumption); each >= 0
    tau_hat_max: [500.0, 1500.0, 50.0]
  # Task-space velocity from the measured pose.
  velocity_estimator:
    # dirty: first-order filtered difference; difference: raw backward difference; tracker:
    # alpha-beta-gamma tracker (constant acceleration); one of: dirty, difference, tracker
    kind: dirty
    cutoff_hz: 400.0   # [Hz] dirty-derivative cutoff frequency (assumption); > 0
    # [Hz] tracker bandwidth f_b: triple error pole at z = exp(-2 pi f_b dt) (assumption); > 0
    bandwidth_hz: 800.0
  # Pose from the slider encoders.
  forward_kinematics:
    exclude_slider: 0   # 0: FK from all four sliders; n in 1..4: from the other three; in [0, 4]
    tolerance: 1e-12   # [m] convergence tolerance on the pose step (assumption); > 0
    max_iterations: 10   # Newton iteration cap (assumption); in [1, 1000]

# --- Task-space command tau -> four slider forces F (J^T F = tau).
allocation:
  # min_norm: F = J (J^T J)^-1 tau (eq. 24), no limits; bounded: minimum-norm F inside [force_min,
  # force_max] (+ preload); one of: min_norm, bounded
  kind: bounded
  force_max: [3000.0, 3000.0, 3000.0, 3000.0]   # [N] upper force bound per slider (assumption)
  force_min: [-3000.0, -3000.0, -3000.0, -3000.0]   # [N] lower force bound per slider (assumption)
  # [N] signed preload per slider: +p keeps F >= p, -p keeps F <= -p, 0 none
  preload: [0.0, 0.0, 0.0, 0.0]

# --- The reference trajectory.
trajectory:
  # circle (paper Sec. 5), points (12 test points, paper Sec. 6), hold (hold the start pose),
  # sines (sums of sines about centre and beta: excitation); one of: circle, points, hold, sines
  kind: circle
  center: [0.0, 0.0]   # [m] circle centre (y, z) (paper Sec. 5)
  radius: 0.05   # [m] circle radius (paper Sec. 5); >= 0
  frequency: 1.0   # [Hz] revolutions per second (paper Sec. 5: 2 pi t); >= 0
  phase: 0.0   # [rad] angle at t = 0 (the paper's circle starts at (r, 0))
  beta: 0.0   # [rad] constant beta reference (paper Sec. 5); in [-1.5, 1.5]
  # Test points on the circle (paper Sec. 6).
  points:
    count: 12   # number of test points (12 in paper Sec. 6); in [1, 1000]
    move_time: 0.5   # [s] time between neighbouring points (assumption); > 0
    dwell_time: 0.5   # [s] dwell at each point (assumption); >= 0
  # Smooth move from the start pose onto the trajectory.
  lead_in:
    enabled: true   # false reproduces the paper's raw start
    max_slider_speed: 0.2   # [m/s] slider speed limit during the lead-in (paper Sec. 6); > 0
    # [m/s^2] slider acceleration limit during the lead-in (paper Sec. 6); > 0
    max_slider_accel: 100.0
    min_duration: 0.2   # [s] shortest lead-in (assumption); >= 0
  # Sums of 3 sines per axis about (center, beta) in a window that starts and ends at rest
  # (trajectory.kind sines; the identification's excitation).
  sines:
    duration: 6.0   # [s] length of the window; the reference holds the centre after it; > 0
    ramp: 1.0   # [s] quintic ramp of the window at each end, <= duration / 2; > 0
    # [m, m, rad] amplitudes, one row per axis (y, z, beta), 3 sines each
    amplitude: [[0.01, 0.005, 0.0025], [0.01, 0.005, 0.0025], [0.1, 0.05, 0.025]]
    # [Hz] frequencies, rows as amplitude; each >= 0
    frequency: [[0.5, 1.1, 1.7], [0.7, 1.3, 2.3], [0.4, 0.9, 1.9]]
    # [rad] phases at the start of the window, rows as amplitude
    phase: [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]

# --- The fixed-rate control loop.
loop:
  # [Hz] control rate; the printed law needs > ~1.0 kHz, > ~2.3 kHz with a one-cycle delay
  # (docs/model.md, sampling); in [10, 20000]
  rate_hz: 2000.0
  duration_s: 5.0   # [s] run length, .inf = until stopped (assumption); > 0
  # fast: as fast as possible on the simulated clock; realtime: wall-clock deadlines; one of: fast,
  # realtime
  mode: fast
  # [us] sleep until deadline - window, then spin (ur_rtde uses 300 us); in [0, 10000]
  spin_window_us: 300.0
  # Overrun policy: too many overruns in a window trips a safe stop.
  overrun:
    max_in_window: 20   # overruns allowed in the window (assumption); >= 0
    window_cycles: 2000   # window length in cycles; >= 1
  # Best-effort real-time setup (each step logged).
  realtime:
    fifo_priority: 0   # SCHED_FIFO priority; 0 = off; in [0, 99]
    cpu: -1   # CPU to pin the loop to; -1 = none; >= -1
    mlockall: false   # lock all memory (MCL_CURRENT | MCL_FUTURE)
    timer_slack_ns: 1   # [ns] PR_SET_TIMERSLACK; 0 = leave as is; >= 0
    # cyclic garbage collector from the real-time set-up to the end of the run (restored on
    # every exit path): disable = gc.collect(), gc.freeze(), gc.disable(): no collection runs
    # in the loop; freeze = gc.collect(), gc.freeze() only: the collector stays enabled and
    # collects objects made after the freeze; none = left alone; one of: disable, freeze, none
    gc: disable
  status_interval_s: 0.5   # [s] period of the live status line; > 0

# --- Limits and safe stop.
supervisor:
  # [N] trip when |F_i| exceeds this (assumption); each > 0
  force_trip: [3500.0, 3500.0, 3500.0, 3500.0]
  # [m, m, rad] pose lower limit; legs 1-2 reach |y| < 0.153 m (assumption)
  position_min: [-0.13, -0.12, -0.5]
  position_max: [0.13, 0.12, 0.5]   # [m, m, rad] pose upper limit (assumption)
  velocity_max: [1.0, 1.0, 5.0]   # [m/s, m/s, rad/s] task-space speed limit (assumption); each > 0
  # [m, m, rad] |q_d - q| limit per axis (assumption); each > 0
  following_error_max: [0.01, 0.01, 0.1]
  # [m] redundant-encoder consistency residual limit (assumption); > 0
  encoder_residual_max: 0.0005
  margin_min: 0.02   # minimum normalised root argument S_i / L_i^2 (assumption); in [0, 1]
  cond_max: 200.0   # maximum condition number of J (assumption); >= 1
  # How the forces are removed on a trip.
  stop:
    mode: zero   # zero at once, or ramp to zero; one of: zero, ramp
    ramp_time_s: 0.02   # [s] ramp length for mode ramp (assumption); >= 0
  # status names that do not trip (rtctl.model.layout.STATUS_NAMES); the trips that guard against
  # corrupt state (nonfinite, encoder_fault, not_converged, singular, bad_input) only with
  # unsafe_ignore
  ignore: []
  # acknowledge that ignore switches off a trip that guards against corrupt state (set by
  # rtctl run --unsafe-ignore; logged and recorded)
  unsafe_ignore: false
  hal_stale_max_cycles: 3   # consecutive stale reads tolerated (assumption); >= 0

# --- The simulated machine (its own model may differ from the controller's).
plant:
  mass_scale: 1.0   # multiplies every mass and inertia; in [0.1, 10]
  payload_kg: 0.0   # [kg] added to m_p; its inertia 1/2 m r1^2 (disc of radius r1) to I_p; >= 0
  inertia_scale: 1.0   # multiplies I_p (after mass_scale); in [0.1, 10]
  leg_rotation: false   # include the legs' rotational inertia (not in the paper)
  gravity: 9.81   # [m/s^2] plant gravity along -Z (paper eq. 20); >= 0
  # Servo motor, ball screw and amplifier of each simulated slider (may differ from
  # machine.drive_train).
  drive_train:
    # [kg m^2] motor rotor inertia J_rotor per slider (Mitsubishi HF-KP73B, with brake, MR-J3
    # catalogue: 1.43e-4 without brake + 0.20e-4 brake, VERIFY); reflected to the slider as
    # J_rotor (2 pi / lead)^2; each >= 0
    rotor_inertia: [1.63e-4, 1.63e-4, 1.63e-4, 1.63e-4]
    # [m] ball-screw lead per slider (assumption: 10 mm, VERIFY); each in [0.0001, 0.1]
    screw_lead: [0.01, 0.01, 0.01, 0.01]
    # ball-screw efficiency eta: slider force = eta * motor torque * 2 pi / lead (assumption:
    # 0.9, VERIFY); each in [0.1, 1]
    screw_efficiency: [0.9, 0.9, 0.9, 0.9]
    # [Hz] torque-loop bandwidth of the amplifier, a first-order lag on the force; .inf = no lag
    # (Mitsubishi MR-J3-70A, catalogue speed frequency response 900 Hz; the torque loop is
    # faster, so this is a lower bound, VERIFY); each >= 1
    amplifier_bandwidth_hz: [900.0, 900.0, 900.0, 900.0]
    # Slider friction F_v v + F_c tanh(v / v_eps) of the simulated machine.
    friction:
      # [N s/m] viscous coefficient (assumption, VERIFY; off here, schema default 20); each >= 0
      viscous: [0.0, 0.0, 0.0, 0.0]
      # [N] Coulomb level (assumption, VERIFY; off here, schema default 5); each >= 0
      coulomb: [0.0, 0.0, 0.0, 0.0]
      smoothing_speed: 0.001   # [m/s] tanh smoothing speed v_eps (assumption); > 0
    # [N] constant force added at the slider (amplifier offset, unbalanced load) (assumption: 0)
    force_offset: [0.0, 0.0, 0.0, 0.0]
  # Task-space disturbance tau_d = bias + amplitude sin(2 pi f t + phase).
  disturbance:
    # [N, N, N m] sine amplitude (assumption; off here, schema default [5, 5, 0.5]); each >= 0
    amplitude: [0.0, 0.0, 0.0]
    frequency: [1.0, 1.0, 2.0]   # [Hz] sine frequency (assumption); each >= 0
    phase: [0.0, 1.5707963267948966, 0.0]   # [rad] sine phase (assumption)
    bias: [0.0, 0.0, 0.0]   # [N, N, N m] constant part (assumption)
  # Slider encoders.
  encoders:
    # [1/m] quantisation; 0 = none (assumption); each >= 0
    counts_per_metre: [13107200.0, 13107200.0, 13107200.0, 13107200.0]
    # noise standard deviation in counts (assumption); each >= 0
    noise_counts: [0.5, 0.5, 0.5, 0.5]
    seed: 1   # noise RNG seed; >= 0
  # [N] actuator force saturation (assumption); each > 0
  force_saturation: [4000.0, 4000.0, 4000.0, 4000.0]
  substep_hz: 10000.0   # [Hz] integrator substep rate (assumption); in [10, 1000000]
  # [m, m, rad] plant pose at t = 0 (paper Sec. 5 starts at [0.02, -0.01, 0])
  initial_pose: [0.0, 0.0, 0.0]

# --- Hardware backends.
hal:
  # The simulated backend.
  sim:
    delay_cycles: 0   # measurement/command delay in cycles; in [0, 10]
    # periods the plant runs on the enable's forces (the hold forces) before the first write,
    # as a card does between the enable and the first command landing; in [0, 1000]
    enable_latency_cycles: 0
    pacing: null   # lockstep or realtime; null follows loop.mode; one of: lockstep, realtime
  # The UMAC backend: its keys and defaults are declared in hal/umac/settings.py; the
  # deployment file config/umac.yaml sets them for the real card.
  umac: {}

# --- Recording of the per-cycle signals.
telemetry:
  path: runs/latest.npz   # output .npz; null = no recording
  # each run writes its own <dir of path>/run-<UTC time>.npz and path links to it (an explicit
  # --record PATH is written as given)
  per_run: true
  csv: false   # also write a CSV next to the .npz
  block_cycles: 4096   # ring-buffer block length in cycles; in [16, 4194304]

# --- Sampled-data stability check of the gains at the loop rate.
gain_check:
  enabled: true   # refuse to run when the check fails
  poses:   # [m, m, rad] poses at which the linearised loop is checked
    - [0.0, 0.0, 0.0]
    - [0.05, 0.0, 0.0]
    - [-0.05, 0.0, 0.0]
    - [0.0, 0.05, 0.0]
    - [0.0, -0.05, 0.0]
  # largest allowed spectral radius of the sampled loop (assumption); in (0, 1)
  max_spectral_radius: 0.999

# --- rtctl probe: the card's reply time to the cycle line (amplifiers off).
probe:
  rates_hz: [250.0, 500.0, 1000.0, 2000.0]   # [Hz] rates probed; each in [1, 20000]
  seconds_per_rate: 5.0   # [s] probe length per rate; in (0, 3600]
  # a rate passes with a smaller fraction of replies past the deadline
  # (hal.umac.exchange_timeout_fraction x period); in (0, 1]
  past_fraction_max: 0.001
  # zero_outputs: the loop's cycle line with 0 DAC written to the output registers; read_only:
  # its read part only; one of: zero_outputs, read_only
  line: zero_outputs

# --- rtctl commission: guided checks before the first powered run.
commission:
  force_share: 0.01   # push per motor, share of allocation.force_max (on the hold); in (0, 0.1]
  push_s: 0.04   # [s] length of each push (one each way per motor); in (0, 2]
  travel_m: 0.004   # [m] stop at once when a slider moves farther than this; in (0, 0.05]
  speed_max_m_s: 0.2   # [m/s] stop at once when a slider moves faster than this; in (0, 2]
  # [m, m, rad] the pose the platform rests at, measured by hand (names an offset per
  # slider); null = the FK residual check only
  rest_pose: null
  rest_tolerance_m: 0.0002   # [m] largest slider error at rest against rest_pose; > 0
  scale_tolerance: 0.005   # largest relative encoder scale error; in (0, 0.5]
  # relative error of the model in each entry of the predicted push response, after each
  # push's gain is fitted (mapping and sign); in (0, 1]
  model_tolerance: 0.25
  # chi2 by which a wiring must explain the pushes better than another to be told from it; a
  # fit explains them at chi2 <= 12 + this (mapping and sign); in [1, 1000]
  match_margin: 25.0
  # largest relative difference between a push's measured and predicted size (drive train,
  # masses, drive scaling); in (0, 1]
  gain_tolerance: 0.3
# --- rtctl tune: gain design for a rate and a delay (docs/tuning.md).
tune:
  # [s] simulated time per candidate and plant; the error is scored after the lead-in + 0.5 s;
  # > 0
  duration_s: 3.0
  # The gains searched: log-spaced grid, then local refinement.
  search:
    # [1/s] [lowest, highest] sliding-surface slope (y axis; the other axes keep their
    # configured ratio to it); each > 0
    Lambda: [10.0, 1000.0]
    # [1/s] [lowest, highest] reaching gain k when controller.law = reaching; each > 0
    k_reaching: [5.0, 500.0]
    # [N s/m] [lowest, highest] reaching gain k when controller.law = printed; each > 0
    k_printed: [40.0, 4000.0]
    # [N/m] [lowest, highest] adaptation rate of tau_hat (y axis; asmc only), searched when
    # gamma_points > 0; each > 0
    gamma: [200.0, 20000.0]
    gamma_points: 0   # grid points of gamma; 0 keeps the configured gamma; in [0, 50]
    points: 7   # grid points per searched gain (log-spaced); in [1, 50]
    # local refinement rounds around the best (each halves the log step); in [0, 10]
    refine_steps: 2
  # The plants every candidate must pass and is scored on: the corners of these ranges (they
  # replace the configured plant keys).
  uncertainty:
    mass_scale: [0.7, 1.3]   # [lowest, highest] plant.mass_scale (+-30 %); each in [0.1, 10]
    # [kg m^2] [lowest, highest] plant.drive_train.rotor_inertia, every slider (HF-KP73 without /
    # with brake, VERIFY); each >= 0
    rotor_inertia: [0.000143, 0.000163]
    # [Hz] [lowest, highest] plant.drive_train.amplifier_bandwidth_hz, every slider (MR-J3-70A:
    # the catalogue's 900 Hz speed response as the upper end, VERIFY); each >= 1
    amplifier_bandwidth: [600.0, 900.0]
    # [N s/m] [lowest, highest] plant.drive_train.friction.viscous, every slider
    # (config/disturbed.yaml: 20); each >= 0
    viscous: [0.0, 20.0]
    # [N] [lowest, highest] plant.drive_train.friction.coulomb, every slider, simulation only
    # (config/disturbed.yaml: 5); each >= 0
    coulomb: [0.0, 5.0]
  # How far inside the stability boundary a candidate must stay.
  margin:
    # largest fast-mode spectral radius of the sampled loop at every corner
    # (gain_check.max_spectral_radius is 0.999); in (0, 1)
    max_spectral_radius: 0.995
    # the check also runs with up to this many more cycles of delay (a UMAC reply deadline of 2
    # periods accepts one more); in [0, 5]
    extra_delay_cycles: 1
# --- Identification of the machine's parameters (rtctl identify, docs/identification.md).
identify:
  # overlay with the identified machine.* keys, written only when every check passes; null = none
  output: runs/identified.yaml
  # folder of the excitation and validation runs' records; null = in memory only
  record_dir: runs/identify
  # parameter groups fitted: rigid (masses, I_p), viscous and coulomb (slider friction), offset
  # (slider force offsets), reflected (rotor inertia reflected to each slider); each one of:
  # rigid, viscous, coulomb, offset, reflected
  parameters: [rigid, viscous, coulomb, offset]
  # [m/s] v_eps of the Coulomb term Fc tanh(v / v_eps) in the fit (assumption); > 0
  coulomb_smoothing_speed: 0.001
  # a parameter whose column of the measured regressor (unit-norm columns, QR in order) keeps
  # less than this share off the earlier ones is grouped with them (not told apart by the
  # excitation); a grouped column's remainder biases the others (0.03 grouped m_l3 and biased
  # I_p by -54 %); in (0, 1)
  rank_tolerance: 0.003
  # Excitation runs: sums of sines per axis (trajectory.kind sines) about the start pose,
  # within the limits; frequencies and phases from a random search for the best-conditioned
  # regressor.
  excitation:
    segments: 4   # runs of the excitation; in [1, 100]
    # [s] window of the sines in each run (trajectory.sines.duration); in [0.5, 600]
    segment_s: 6.0
    # [s] ramp of the window at each end (trajectory.sines.ramp), <= segment_s / 2; > 0
    ramp_s: 0.8
    candidates: 12   # random segment sets compared; in [1, 10000]
    seed: 0   # seed of the random search; >= 0
    # [m, m, rad] largest peak of each axis' sum of sines about the start pose (shrunk per run
    # until the limits hold); each >= 0
    amplitude: [0.03, 0.03, 0.3]
    # [Hz] range [min, max] the sines' frequencies are drawn from; each > 0
    frequency: [0.2, 2.0]
    # share of the force bounds / trips the nominal forces may use; in (0, 1]
    force_fraction: 0.8
    position_margin: 0.005   # [m, rad] distance kept from the supervisor's position limits; >= 0
    # [Hz] sampling of the reference for the limit checks and the design; in [1, 10000]
    sample_hz: 50.0
  # The second, different trajectory the fit is checked on.
  validation:
    segments: 2   # runs of the validation; in [1, 100]
    seed: 1   # seed of its random design (differs from the excitation's); >= 0
  # Signal processing of the recorded runs.
  filter:
    # [Hz] cutoff of the zero-phase Butterworth low pass on pose and forces; > 0
    cutoff_hz: 25.0
    order: 4   # order of the low pass (run forwards and backwards); in [1, 10]
    trim_s: 0.15   # [s] dropped at both ends of each run (filter transients); >= 0
    sample_hz: 200.0   # [Hz] rate the samples are decimated to; >= 1
  # The overlay is written only when the fit passes all of these.
  checks:
    # condition number of the measured base regressor (columns scaled to unit norm); >= 1
    max_condition: 2000.0
    # fit residual, rms over rms of the task forces' variation; > 0
    max_residual: 0.05
    # validation force prediction error, rms over rms of the task forces' variation; > 0
    max_validation_error: 0.1
