# The default simulation with an uncertain plant: every mass and inertia of the simulated
# machine +20 % (the controller keeps the nominal model of paper Sec. 5), a sinusoidal
# task-space disturbance tau_d and slider friction. All values of the uncertainty are
# assumptions (the paper does not state its disturbance).
#
# Keys not stated here take the schema defaults (rtctl/config/schema.py).

plant:
  mass_scale: 1.2                    # +20 % on every mass and on I_p of the plant
  drive_train:
    friction:
      viscous: [20.0, 20.0, 20.0, 20.0]   # [N s/m] F_v v
      coulomb: [5.0, 5.0, 5.0, 5.0]       # [N] F_c tanh(v / v_eps)
      smoothing_speed: 1.0e-3             # [m/s] v_eps
  disturbance:                       # tau_d = bias + amplitude sin(2 pi f t + phase)
    amplitude: [5.0, 5.0, 0.5]          # [N, N, N m]
    frequency: [1.0, 1.0, 2.0]          # [Hz]
    phase: [0.0, 1.5707963267948966, 0.0]   # [rad]
    bias: [0.0, 0.0, 0.0]               # [N, N, N m]
