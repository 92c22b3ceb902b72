# Simulated wearer of the controller/human pairs (issue 7; atp_warp.sweep). One source of truth for every pair
# parameter that is not a controller gain (configs/controller.yaml), a tank parameter (configs/tanks.yaml) or a
# refiner weight (configs/refiner.yaml). A sweep names any of them by its dotted path (wearer.delay_s,
# cuff.stiffness_nm_rad[3], ...). Per-joint lists are J1..J5 in exo coordinates; a scalar is broadcast.
#
# Model (atp_warp/sweep/wearer.py): a rigid arm (upper arm, forearm, hand) scaled from body mass and height by
# de Leva's (1996) segment parameters, on the exo's joint axes (the exo is fitted to the wearer). Its intention
# is a library clip mapped to exo coordinates (q_m = f(q_h)); its muscles supply the arm's own inverse dynamics
# along the intention (less the assistance it has learnt to expect) plus a delayed impedance around it. The cuffs
# couple it to the exo: tau_e = K_c (q_w - q) + D_c (qdot_w - qdot) is the interaction torque on the robot.

wearer:
  body_mass_kg: 75.0             # segment masses scale with it (de Leva: upper arm 2.71 %, forearm 1.62 %, hand 0.61 %)
  height_m: 1.75                 # segment lengths, com distances and radii of gyration scale with it
  stiffness_nm_rad: [25.0, 25.0, 8.0, 12.0, 1.5]   # K_h: stiffness about the intention (reflex + voluntary)
  damping_nms_rad: [2.0, 2.0, 0.6, 0.9, 0.08]      # D_h: intrinsic muscle damping (acts at once)
  stiffness_scale: 1.0           # multiplies stiffness_nm_rad (randomised populations)
  damping_scale: 1.0             # multiplies damping_nms_rad
  delay_s: 0.04                  # reaction delay of the stiffness (reflex) part of the impedance (40-100 ms)
  reliance: 1.0                  # share of the expected assistance the wearer leaves to the robot (1: adapted)
  # Model constants (not sweepable): joint-space regularisation of the reference arm (kg m^2, scales with the
  # arm like every inertia): shoulder girdle and soft tissue. Without it the arm's mass matrix in exo
  # coordinates is singular at J2 = +-pi/2 (J1 and J3 axes aligned).
  armature_kgm2: [0.01, 0.01, 0.004, 0.002, 0.0005]

cuff:                            # straps + soft tissue between the arm and the exo links (rotational equivalent)
  stiffness_nm_rad: [300.0, 300.0, 80.0, 80.0, 8.0]
  damping_nms_rad: [6.0, 6.0, 1.5, 1.5, 0.1]
  stiffness_scale: 1.0           # multiplies stiffness_nm_rad
  damping_scale: 1.0             # multiplies damping_nms_rad

assist:
  level: 0.3                     # paper (EMG study): 30 % of the anatomical torque for a 70 kg participant ...
  reference_mass_kg: 70.0        # ... scaled in proportion to body mass (model constant, not sweepable)
  reference_height_m: 1.75       # tau_r = inverse dynamics of this reference arm (model constant, not sweepable)
  latency_s: 0.0                 # lag of tau_r behind the intention the predictor does not remove (0: ideal)
  ramp_s: 0.5                    # the assistance is faded in over this time (smoothstep) from the start

plant:
  friction_scale: 1.0            # true SEA friction = scale x the controller's model tau_hat_f (configs/exo.yaml)

disturbance:                     # time_s: null = off
  collision:                     # the arm hits something: a half-sine torque pulse on the wearer's arm
    time_s: null
    duration_s: 0.03
    torque_nm: [8.0, 8.0, 3.0, 5.0, 0.5]
  reversal:                      # the wearer suddenly reverses: the intention's clip time runs backwards
    time_s: null
  fight:                         # the wearer fights the robot: shakes the arm about the intention
    time_s: null
    amplitude_rad: [0.15, 0.15, 0.15, 0.25, 0.0]
    frequency_hz: 2.0

motion:
  spec: "synthetic:train"        # the clip library of the intentions (a motion spec, CONTRACTS section 1)
  clip: null                     # a clip name or index of the spec; null: pair i takes clip i mod (number of clips)
  max_speed_rad_s: 5.0           # windows where f flips J1/J3 (exo singularity J2 = +-pi/2) are skipped
