# The ATP pipeline scenarios (issue 6 item 4): atp_warp.control.scenarios reads this file; the hardware loop
# (atp_warp.hw, configs/hw.yaml) runs the same ATPPipeline and takes predict_points from here.
# Pipeline: q_m -> f^-1 -> MyoArm + policy -> tau_h -> tau_r = J^-T tau_h -> predicted tau_r (70 ms)
#           -> SafeRefiner (configs/refiner.yaml, grad_sign -1: the scorer's gradient is robot side) -> tau_d
#           -> passivity controller (configs/controller.yaml set `exo`) tracking -tau_d -> simulated exo + wearer.

source: policy              # tau_h: policy (assets/policy/policy.pt) | gravity | zero
controller_set: exo         # gain set of configs/controller.yaml
imu_hz: 200.0               # tau_h / tau_r update rate (paper: IMU 200 Hz); the refiner runs at 1/dt_s of refiner.yaml
imu_noise_rad: 0.0          # simulated IMU pose noise (std, rad, white) on the q_h the EMG study's exo and open-loop
                            # conditions pass to the pipeline (SimulatedImu; rounded to the IMU codec's quantum of
                            # configs/hw.yaml when > 0); 0: the exact pose. The scenarios use f^-1(q_m), no IMU
qd_window_s: 0.0           # TorqueReference's q_h-dot: least-squares slope over the IMU samples of this window [s]
                            # (0: backward difference of the last two: the simulated pose is exact; the hardware's
                            # noisy IMU uses configs/hw.yaml imu_qd_window_s; docs/benchmarks.md "q̇_h estimator")
predict_points: 3           # horizon points where tau_r is evaluated at the predicted pose (linear in between)
cuff_stiffness_nm_rad: [600.0, 600.0, 150.0, 150.0, 10.0]   # wearer cuffs (as configs/anomaly.yaml)
cuff_damping_nms_rad: [15.0, 15.0, 2.5, 2.5, 0.15]
model_friction: true        # joint friction of configs/exo.yaml in the plant

collision:                  # fig:anom_coli: the wearer raises the arm and abruptly reverses against the cuff
  start_qh: [0.4, 0.5, 0.2, 1.0]   # elv_angle, shoulder_elv, shoulder_rot, elbow_flexion [rad]
  end_qh: [0.4, 1.4, 0.2, 1.0]
  raise_s: 2.0              # min-jerk raise of the path; clip time s(t) warped by the reversal
  reversal_at_s: 1.2        # the wearer reverses at this time ...
  reversal_dur_s: 0.08      # ... within this time (velocity v -> -rho v)
  reversal_gain: 2.0        # rho
  retreat_s: 0.4
  obstacle_at_s: 1.36       # the retreating arm hits an obstacle (reversal_at_s + 2 reversal_dur_s) on the exo joint
                            # moving fastest then; wall of configs/anomaly.yaml data.collision; null: reversal only
  window_s: 0.6             # metrics over [reversal_at_s, reversal_at_s + window_s]
singularity:                # fig:anom_sing: arm down towards J1 = J2 = 0 (shoulder_elv -> 0) and up again
  start_qh: [0.5, 0.8, 0.2, 1.0]
  low_elevation_rad: 0.02
  plane_sweep_rad: 0.6
  descent_s: 1.5
  dwell_s: 1.5
  threshold: 0.1            # singular region: sigma_min(E_h) below this (kinmap damping_threshold)
refinement:                 # fig:refinement: raw tau_r vs gravity compensation vs tau_d on a compound movement
  motion: synthetic/compound_00
  joints: [0, 1, 3]         # J1, J2, J4 (the paper's three predicted joints)
  hf_cutoff_hz: 10.0
