# Online torque refinement QP (paper eq. `opt_all`), the one source of truth for the single (proxsuite) and
# the batched (Warp) refiner. Loaded by atp_warp.control.refiner.RefinerConfig.load().
#
#   min  sum_{i=t}^{t+N_p} ||tau_d^i - tau_r^i||_Q^2 + ||u_d^i||_R^2 + w_s (s^i)^2
#   s.t. tau_d^{i+1} = tau_d^i + u_d^i dt,   s^{i+1} = s^i + (df_a/dtau_e)^T u_d^i dt,
#        tau_min <= tau_d <= tau_max,  u_min <= u_d <= u_max
#
# tau_d is the assistive torque on the WEARER side; the robot-side desired interaction torque handed to the
# passivity controller is -tau_d (paper, end of "Online Torque Refinement").

n_joints: 5                 # exoskeleton joints J1..J5
dt_s: 0.01                  # Δt: refiner period and horizon step [s]
horizon_s: 0.07             # prediction horizon; N_p = round(horizon_s / dt_s) = 7 (intention predictor: 70 ms)
lookahead_s: 0.01           # the applied torque is tau_d at i = t + lookahead_s/dt_s (paper: 10 ms look-ahead)

# Diagonal SPD weights, one entry per joint (a scalar is broadcast).
Q: [1.0, 1.0, 1.0, 1.0, 1.0]                 # torque tracking [1/(N m)^2]
R: [4.0e-4, 4.0e-4, 4.0e-4, 4.0e-4, 4.0e-4]  # torque rate [1/(N m/s)^2]; sqrt(R/Q) = 20 ms smoothing scale
w_s: 1.0                    # weight of the anomaly score s^2 (the paper's weight is 1)
# Sign of the anomaly sensitivity as passed in: +1 when df_a/dtau_e is taken w.r.t. the wearer-side torque
# (the paper's eq., where s grows along +u_d), -1 when the anomaly model's tau_e is the robot-side measurement
# (tau_e ~ -tau_d under tracking).
grad_sign: 1.0

# Feasible sets T and U (boxes), one entry per joint. J1-J2 direct drive, J3-J5 cable SEAs.
tau_min_nm: [-20.0, -20.0, -12.0, -12.0, -4.0]
tau_max_nm: [20.0, 20.0, 12.0, 12.0, 4.0]
u_min_nm_s: [-200.0, -200.0, -150.0, -150.0, -60.0]
u_max_nm_s: [200.0, 200.0, 150.0, 150.0, 60.0]

prox:                       # single instance (proxsuite dense, warm-started)
  formulation: condensed    # condensed (u_d only) | full (tau_d, u_d, s with the dynamics as equalities)
  eps_abs: 1.0e-9           # proxsuite absolute residual tolerance; 1e-7 left 1e-4 N m errors, same ~2 iterations;
                            # 1e-11 with T active costs iterations and cold re-inits (prox.quantise, docs/benchmarks.md)
  eps_rel: 0.0
  max_iter: 100             # then a cold re-init (rare: warm starts take ~2 iterations in closed loop)

warp:                       # batched Warp ADMM (OSQP-style) on the condensed QP, fixed iterations
  dtype: float32            # float32 | float64 (float32 agrees with proxsuite to ~2e-6 relative)
  iterations: 100           # covers |g| up to ~1.5 per joint to 1e-5; the default weights converge in ~30
  adapt_every: 10           # per-world OSQP rho adaptation period (0: fixed rho)
  rho_tau: 0.2              # ADMM penalty on the T rows, times rho (rho starts at mean diag of H0); tuned below
  rho_u: 1.2                # ADMM penalty on the U rows, times rho
  sigma: 1.0e-6             # proximal regularisation, times mean diag of H0
  alpha: 1.6                # over-relaxation
# Tuning (float64 kernel vs proxsuite eps 1e-10, worst relative u_d error at 100 iterations, 256-512 random
# instances with active T and U each): default weights 1.3e-5; |g| x3 3.1e-5; Q=10,R=1e-3 6.0e-6; R=1e-4 7.9e-9;
# w_s=10,R=4e-3 4.4e-8 (rho_tau 0.1 left 1.0e-4 / 4.4e-4 in the first and third).

safety:                     # input guards of SafeRefiner (the path hw and the pipeline use)
  fallback_decay_s: 0.2     # a non-finite input: hold the last safe tau_d and decay it to 0 with this time constant
  tau_r_factor: 2.0         # tau_r clipped into 2 x T before the QP (a target beyond T only pushes tau_d to T)
  grad_max: 1000.0          # |df_a/dtau_e| entries clipped to this
  s_max: 1000.0             # |s| clipped to this
