# Anomaly score s = f_a(q, qdot, theta, thetadot, tau_e) (paper eq. anomaly_score), issue 6 item 2.
# Read by atp_warp.control.anomaly (data.DataConfig, model.ModelConfig, train). The `data` block is also the
# normal interaction data of the intention predictor (configs/intention.yaml names it, nothing is repeated).

data:
  # generator: pipeline = the ATP pipeline's own closed loop (atp_warp.control.anomaly.loop_data: passivity
  # controller + tanks tracking the refined policy assistance, what the score sees in operation; the shipped model);
  # transparent = the batched stand-in law of atp_warp.control.anomaly.sim (tau_d = 0; the intention predictor's data)
  generator: pipeline
  loop:
    config: pipeline          # configs/pipeline.yaml: tau_h source, controller set, cuffs, IMU rate
    segment_s: 7.0            # one closed-loop run per normal segment
    train_segments_per_clip: 2    # speeds cycle through train_speeds (clip index + segment index)
    heldout_segments_per_clip: 1  # held-out clips: speeds cycle 1.0, 0.5, 1.5
    still_segments: 3         # plus holds at random training poses (and the static_hold clips)
    still_s: 5.0
    batch: 16                 # episodes simulated together (batched exo + controller, one pipeline each)
    collision_episodes: 32    # collision.* below, on the held-out clips
    reversal_episodes: 16     # the same without the obstacle (the pipeline's collision scenario)
    singularity_episodes: 16  # singularity.* below
    pose_fps: 25.0            # pose term: exo poses of the whole training clips at this rate (no closed loop)
  rate_hz: 100.0              # feature sample rate = score rate (the refiner's dt_s = 0.01)
  motions_train: "synthetic:train"
  motions_heldout: "synthetic:heldout"
  max_clip_s: 120.0           # long clips (free_motion 240/300 s) are cut to this many seconds
  max_wearer_speed_rad_s: 5.0 # wearer rates above this (exo singularity J2 = pi/2: f flips J1/J3) are cut out
  train_speeds: [0.5, 1.0, 1.5]   # training clips replayed slower / as is / faster (held-out: as is)
  segment_s: 20.0             # clips are simulated as parallel segments of this length (one world each)
  burn_in_s: 0.5              # samples before this (start-up transient) are never used as window ends
  # Wearer model: the human arm is a motion source (the clip through the kinematic map q_m = f(q_h)),
  # coupled to the exo by the cuffs + soft tissue: tau_e = K_c (q_wearer - q) + D_c (qdot_wearer - qdot).
  cuff_stiffness_nm_rad: [600.0, 600.0, 150.0, 150.0, 10.0]
  cuff_damping_nms_rad: [15.0, 15.0, 2.5, 2.5, 0.15]
  # Transparent mode (tau_d = 0): exo gravity compensation on J1/J2, spring-torque PD on the SEAs J3..J5 to
  # g(q) - c_f tau_hat_f(qdot) (a fraction c_f of the friction model is compensated: estimation error).
  friction_compensation: 0.8
  sea_kp_nm_rad: [300.0, 300.0, 100.0]
  sea_kd_nms_rad: [13.0, 13.0, 5.0]
  # Sensor noise (std, added after simulation, seeded): encoders, rates, cuff torque sensors.
  noise: {q_rad: 1.0e-4, qd_rad_s: 5.0e-3, theta_rad: 1.0e-4, theta_d_rad_s: 5.0e-3, tau_e_nm: 0.05}
  seed: 0
  collision:                  # obstacle on the moving exo joint + the wearer's delayed abrupt reversal
    episodes: 96
    min_speed_rad_s: 0.5      # the obstacle appears while the joint moves at least this fast
    wall_stiffness_nm_rad: 3000.0
    wall_damping_nms_rad: 30.0
    reaction_s: [0.10, 0.25]  # wearer keeps pushing for this long after contact, then reverses
    reversal_s: [0.06, 0.12]  # time of the velocity reversal (v -> -rho v)
    reversal_gain: [1.0, 2.0] # rho: retreat speed relative to the approach speed
    retreat_s: [0.3, 0.6]     # retreat duration before the wearer holds still
    before_s: 1.0             # episode starts this long before contact
    after_s: 1.5
    label_start_s: 0.03       # anomalous windows end in [contact + label_start_s, reversal end + label_end_s]
    label_end_s: 0.10
  singularity:                # wearer moves the arm down towards J1 = J2 = 0 and wanders there
    episodes: 64
    elevation_rad: [0.0, 0.05]      # shoulder_elv reached (MyoArm's singularity at 0)
    plane_sweep_rad: [0.5, 1.5]     # elv_angle swept while near the singular pose
    descent_s: [1.0, 2.0]
    dwell_s: [1.5, 3.0]
    threshold: 0.1            # anomalous windows end where sigma_min(E_h) < threshold (= kinmap damping_threshold)

model:
  window: 16                  # samples per window (150 ms at 100 Hz)
  hidden: 128                 # window denoiser: residual MLP over the flattened window (16 x 21 = 336)
  blocks: 2
  pose_hidden: 96             # pose denoiser: residual MLP over the newest sample's q (5)
  pose_blocks: 3
  time_embedding: 32
  diffusion_steps: 100        # DDPM, cosine schedule (both denoisers)
  skip: true                  # eps_hat = sqrt(1 - abar_t) z_t + MLP: the Gaussian denoiser plus a learned residual,
                              # so the error keeps growing off the normal data (a bounded MLP alone saturates there)
score:
  window_levels: [2, 5, 10, 20]   # DDPM steps t_k of the window denoising error (fixed)
  window_draws: 2                 # fixed noise draws eps per window level
  pose_levels: [35, 40, 45]      # pose term: q (J1..J4) in units of pose_scale_rad, so t = 40 is ~0.058 rad
  pose_draws: 16
  pose_scale_rad: 0.1             # the size of the singular region (the normal data stay >= 0.16 rad from it)
  seed: 1234                  # the fixed draws are torch.randn with this seed, stored in the model
  reference_quantile: 0.99    # each error is divided by its quantile on the normal training windows: e
  # The score the refiner sees (opt_all weighs s^2 like ||tau_d - tau_r||^2 [N m^2]): s = G softplus(b (e - 1)) / b,
  # ~0 on normal windows (e <= 1), G per unit of excess error above the normal 99 % level (docs/anomaly.md).
  gain_nm: 30.0               # G [N m]
  sharpness: 20.0             # b: width of the knee at e = 1 (s = 0.11 N m at the normal 90 % level e ~ 0.87)
  # df_a/dtau_e for the refiner: sum over the newest grad_rows samples (a torque change held over the refiner
  # horizon N_p = 7) of ds/dtau_e - C_h ds/dq, C_h = pose_response: the pose the wearer's arm reaches under
  # 1 N m over the horizon, T^2 / (2 I) with T = 70 ms, I ~ 0.2 kg m^2 (arm about the shoulder), ~0.07 (forearm).
  grad_rows: 7
  pose_response_rad_nm: [0.012, 0.012, 0.012, 0.035, 0.0]
  sensitivity_joints: [1, 1, 1, 1, 0]   # J5 (forearm rotation, no MyoArm coordinate, tau_r = 0) gets no guidance
train:
  steps: 4000
  batch: 256                  # window term
  pose_batch: 2048            # pose term (4-D, cheap: a larger batch for a sharper pose density)
  pose_jitter_rad: 0.02       # pose term: Gaussian jitter of the library poses (cuff deflection exo vs wearer)
  lr: 2.0e-3
  weight_decay: 1.0e-5
  seed: 0
  eval_stride: 5              # held-out normal windows every eval_stride samples (50 ms)
