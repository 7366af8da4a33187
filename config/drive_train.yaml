# The default simulation with a simulated drive train that differs from the controller's model
# in each of its terms (an overlay: --config config/default.yaml --config config/drive_train.yaml).
# The controller keeps machine.drive_train (rotor 1.63e-4 kg m^2 per slider, 10 mm lead,
# eta 0.9, 900 Hz amplifiers, no friction compensation). The plant:
#
#   rotor_inertia +20 %, screw_efficiency 0.85, amplifier_bandwidth_hz 600, viscous 20 N s/m,
#   Coulomb 5 N, force_offset [10, -10, 10, -10] N, and the legs' rotational inertia.
#
# All values are assumptions chosen to show what each difference costs (docs/control.md,
# "Drive train"); switch them one at a time with --set.

plant:
  leg_rotation: true                            # legs' rotational inertia (not in the model)
  drive_train:
    rotor_inertia: [1.956e-4, 1.956e-4, 1.956e-4, 1.956e-4]   # [kg m^2] +20 %
    screw_efficiency: [0.85, 0.85, 0.85, 0.85]   # the model assumes 0.9
    amplifier_bandwidth_hz: [600.0, 600.0, 600.0, 600.0]   # [Hz] the model assumes 900
    friction:
      viscous: [20.0, 20.0, 20.0, 20.0]          # [N s/m] not compensated
      coulomb: [5.0, 5.0, 5.0, 5.0]              # [N] not compensated
      smoothing_speed: 1.0e-3                    # [m/s]
    force_offset: [10.0, -10.0, 10.0, -10.0]     # [N] not compensated
