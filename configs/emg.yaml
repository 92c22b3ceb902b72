# The EMG study in simulation (issue 9; paper fig:EMG and the "Experiments" text around it).
# python -m atp_warp.studies.emg --out DIR reads this file; docs/emg.md explains every choice.
#
# Wearer: MyoArm-24 on mujoco C (one core) driven by a fixed muscle controller, wearer_policy below (the human
# model; --wearer-policy), that tracks the task; the exoskeleton's torque acts on its joints as qfrc_applied
# (atp_warp/studies/wearer.py). The policy under study (assets/policy unless --policy) is the pipeline's tau_h source.
# Joint order of every pose: elv_angle, shoulder_elv, shoulder_rot, elbow_flexion [rad] (CONTRACTS §1).

# The simulated wearer's muscle controller, fixed so that the study rates the torque source and not the human model
# (the paper's participants do not change with the policy; docs/emg.md "The wearer"): the H100 PPO policy of
# 2026-12-13 (assets/wearer/README.md). Relative paths are from the repository root.
wearer_policy: assets/wearer/policy.pt

conditions: [no_exo, gravity, open_loop, atp]
# no_exo    : nothing attached, no torque on the arm.
# gravity   : the paper's baseline: MyoArm gravity compensation as the pipeline's tau_h source
#             (hw.stack.GravityAssist) -> refiner -> passivity controller -> simulated exo -> cuffs -> arm.
# open_loop : the pipeline's raw tau_r (policy tau_h through J^-T, no refinement) delivered to the arm directly,
#             without the interaction controller (ideal torque source, no exo dynamics).
# atp       : the pipeline's refined tau_d (policy source) -> passivity controller -> simulated exo -> cuffs -> arm.

assistance:                   # paper: "a participant weighing 70 kg was assigned 30 % of tau_d, others proportionally"
  fraction_at_reference: 0.3  # at configs/wearer.yaml's assist.reference_mass_kg (the one reference arm)
  wearer_mass_kg: 70.0        # MyoArm-24's arm: humerus 2.0 kg, forearm + hand 1.7 kg (de Leva: ~70 kg adult)
  applies_to: [gravity, open_loop, atp]   # the same fraction scales every assisted condition

protocol:
  seeds: [0, 1]               # independent draws of the whole protocol (poses, amplitudes, timing)
  repetitions: 2              # trials per task, condition and seed (the paper: 3 per participant)
  static_settle_s: 2.0        # static trials start at the pose (zero activation); EMG after this ...
  static_hold_s: 2.0          # ... over this long (the exo conditions settle within ~2 s: docs/emg.md)
  pose_jitter_rad: 0.04       # uniform +- per joint and trial (static poses, dynamic end points)
  sway_rad: 0.004             # physiological sway during holds (sum of slow sines, per joint)
  timing_jitter: 0.1          # dynamic tasks: durations scaled by U(1 - x, 1 + x) per trial
  dynamic_lead_s: 1.5         # dynamic trials: hold the start pose this long before the first movement

emg:
  groups:                     # MyoArm-24 actuator names (atp_warp.sim.myoarm.MUSCLES)
    BB: [BIClong, BICshort]
    TB: [TRIlong, TRIlat, TRImed]
    DELT: [DELT1, DELT2, DELT3]
  signal: act                 # act: muscle activation state (MuJoCo act, ~ rectified low-passed EMG) | ctrl: excitation
  weighting: equal            # group signal: equal-weight mean of its muscles | fmax: weighted by peak isometric force
  mvc: 1.0                    # activation of a maximal voluntary contraction (Hill muscle: full activation) -> %MVC
  baseline_floor_mvc_pct: 1.0 # a no-exo group level below this %MVC gives no % change (reported as null)

tasks:
  task1:
    label: forearm horizontal (static)
    kind: static
    primary: [BB]
    pose: [1.4, 0.25, 0.2, 1.57]     # upper arm hanging (sagittal plane), elbow at 90 deg
  task2:
    label: arm held elevated (static)
    kind: static
    primary: [TB]
    pose: [0.6, 2.0, 0.6, 1.3]       # upper arm raised above the shoulder in the scapular plane, forearm past
                                     # vertical (elbow load in flexion: TB holds); exo J1..J3 = 2.1, 0.6, -0.4,
                                     # well inside the exo's ranges (the sagittal 2.2 rad pose sits at J1's edge)
  task3:
    label: arm raised laterally (static)
    kind: static
    primary: [DELT]
    pose: [0.0, 1.5, 0.2, 0.3]       # abduction in the frontal plane, elbow nearly straight
  task4:
    label: elbow flexion (dynamic)
    kind: dynamic
    primary: [BB]
    low: [1.4, 0.25, 0.2, 0.3]
    high: [1.4, 0.25, 0.2, 1.9]
    cycles: 2
    move_s: 1.0                      # each flexion / extension (minimum jerk)
    hold_s: 0.2                      # at the top and at the bottom
  task5:
    label: coordinated three-joint movement (dynamic)
    kind: dynamic
    primary: [BB, DELT]
    low: [0.6, 0.35, 0.3, 0.4]       # elv_angle, shoulder_elv and elbow move together
    high: [1.0, 1.2, 0.3, 1.4]
    cycles: 2
    move_s: 1.2
    hold_s: 0.2

paper_atp_pct:                # paper, ATP vs no exoskeleton (fig:EMG text)
  task1: {BB: -64}
  task2: {TB: -45}
  task3: {DELT: -59}
  task4: {BB: -33}
  task5: {BB: -48, DELT: -47}

exo:                          # coupling of the simulated exoskeleton to the arm (gravity and atp conditions)
  pipeline_config: pipeline   # cuff stiffness/damping, controller set, IMU rate, predict points, friction
                              # are read from configs/<pipeline_config>.yaml (one source of truth)
  guidance: true              # anomaly-score guidance of the refiner (the pipeline's default)
