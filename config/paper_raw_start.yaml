# The paper's simulation (Sec. 5) as printed: raw start from the initial pose (20 mm, -10 mm, 0)
# onto the circle y = 0.05 cos(2 pi t), z = 0.05 sin(2 pi t), beta = 0, with the minimum-norm
# force allocation of eq. (24) and an ideal plant (no disturbance, friction, quantisation or
# noise). Limits are generous so that the transient (peak slider force ~8.4 kN with the printed
# law) is not cut by the supervisor or by actuator saturation.
#
# Keys not stated here take the schema defaults (rtctl/config/schema.py); the machine, gains,
# trajectory and loop are the defaults, i.e. the paper's values.

trajectory:
  kind: circle
  center: [0.0, 0.0]        # [m] paper Sec. 5
  radius: 0.05              # [m] paper Sec. 5
  frequency: 1.0            # [Hz] paper Sec. 5 (2 pi t)
  lead_in:
    enabled: false          # raw start: the error at t = 0 is e(0) = (30 mm, 10 mm, 0)

allocation:
  kind: min_norm            # eq. (24): F = J (J^T J)^-1 tau, no force bounds

plant:
  initial_pose: [0.02, -0.01, 0.0]   # [m, m, rad] paper Sec. 5
  drive_train:                       # the paper's ideal actuators: no rotor, loss or lag
    rotor_inertia: [0.0, 0.0, 0.0, 0.0]          # [kg m^2] none
    screw_efficiency: [1.0, 1.0, 1.0, 1.0]       # lossless
    amplifier_bandwidth_hz: [.inf, .inf, .inf, .inf]   # [Hz] no lag
    friction:
      viscous: [0.0, 0.0, 0.0, 0.0]    # [N s/m] none
      coulomb: [0.0, 0.0, 0.0, 0.0]    # [N] none
  disturbance:
    amplitude: [0.0, 0.0, 0.0]       # [N, N, N m] none
    bias: [0.0, 0.0, 0.0]            # [N, N, N m] none
  encoders:
    counts_per_metre: [0.0, 0.0, 0.0, 0.0]   # [1/m] 0 = no quantisation
    noise_counts: [0.0, 0.0, 0.0, 0.0]       # no noise
  force_saturation: [1.0e7, 1.0e7, 1.0e7, 1.0e7]   # [N] effectively none

supervisor:
  force_trip: [1.0e6, 1.0e6, 1.0e6, 1.0e6]   # [N] generous
  following_error_max: [0.1, 0.1, 0.1]       # [m, m, rad] generous
  velocity_max: [10.0, 10.0, 50.0]           # [m/s, m/s, rad/s] generous

machine:
  drive_train:                       # the paper's ideal actuators: no rotor, loss or lag
    rotor_inertia: [0.0, 0.0, 0.0, 0.0]          # [kg m^2] none
    screw_efficiency: [1.0, 1.0, 1.0, 1.0]       # lossless
    amplifier_bandwidth_hz: [.inf, .inf, .inf, .inf]   # [Hz] no lag
