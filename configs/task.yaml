# Imitation MDP of the muscle controller (paper: eqn:RLstate, reward after it, table:rl_params).
# One source of truth: train.py, play.py, the tests and the benchmarks read this file.
control_dt: 0.01          # s, policy period (100 Hz) ...
physics_dt: 0.002         # s, ... over 5 MuJoCo steps of 2 ms (the model's own timestep)
max_episode_s: 10.0       # time-out (bootstrapped) after this long, or at the clip's end
terminate_err_rad: 0.5    # early termination: max |q_h - q_h_ref| over the 4 coordinates passes this bound
rsi_clip_weight: uniform  # RSI picks a clip uniformly (the paper) or by duration (every frame equally likely)
rsi_noise_rad: 0.0        # episode starts at q_h_ref + U(±this) per coordinate (0: on the reference, the paper's RSI)
reward:
  sigma_p0: 0.3           # initial σ_p  (rad²: compared with mean(e_p²))
  sigma_v0: 30.0          # initial σ_ṗ  ((rad/s)²)
  sigma_p_min: 0.0        # floor on σ_p (0 = the paper: σ only shrinks, to ~0.002 rad² on the H100 run, where
  sigma_v_min: 0.0        # floor on σ_ṗ  a 0.2 rad error already earns ~0 reward; see docs/design.md)
  lambda_a: 1.5           # λ_a, energy weight
  alpha_p: 0.001          # α_p, memory of ē_p
  alpha_v: 0.001          # α_ṗ, memory of ē_ṗ
  energy_norm: rms        # ‖a‖ as rms (‖a‖₂/√24, in [0, 1]) or l2 (‖a‖₂, up to √24 ≈ 4.9); see docs/design.md
obs_scale:                # fixed observation scaling (rsl-rl's empirical normaliser runs on top, configs/ppo.yaml)
  qvel: 0.1               # rad/s -> O(1)
  ten_length: 5.0         # m (tendon lengths ~0.1-0.4 m)
  ten_velocity: 2.0       # m/s
  force: 1.0              # actuator force divided by each muscle's peak isometric force F_max
action:                   # squashing of the policy's Gaussian sample x: a = clip(offset + scale * x, 0, 1);
  offset: 0.5             # x in [-1, 1] spans a in [0, 1] (MyoSuite's convention); x = 0 is half activation
  scale: 0.5
