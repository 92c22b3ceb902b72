# The paper's single-joint SEA study (Results, "Passivity-based Controller"): one cable-driven SEA joint (run as
# J4 of the 5-joint layout) against a moving contact surface with unilateral contact. The controller gains are
# configs/controller.yaml sets.paper_single_joint (K = 2.0 Nm/rad, B there too); the tanks configs/tanks.yaml,
# patched per scenario below. `python -m atp_warp.control.passivity.sea1d --out DIR` runs every scenario.

gains: paper_single_joint
duration_s: 20.0

link:
  M_kgm2: 0.05                 # joint-side inertia M
  mgl_nm: 0.0                  # gravity torque amplitude: g(q) = mgl sin(q) (0: horizontal joint)

friction:                      # joint-side friction tau_f(v) = -(c_v v + c_c tanh(v / v_s)), v = q dot
  c_v: 0.02                    # viscous [Nm s/rad]
  c_c: 0.01                    # Coulomb [Nm]
  v_s: 0.05                    # [rad/s]
  fit_range_rad_s: 3.0         # tau_hat_f: odd cubic least-squares fit of tau_f on [-range, range]

contact:                       # Hunt-Crossley unilateral contact: tau_e = -(k p + b p p_dot) for p = q - q_s > 0, <= 0
  k_nm_per_rad: 2.0            # soft, damped (a forearm strap on soft tissue); stiffer undamped contacts
  b_s_per_rad: 10.0            # excite the torque loop (docs/passivity.md, "stability")
  surface: {offset_rad: 0.0, amp_rad: 0.15, freq_hz: 0.5}   # q_s(t) = offset + amp sin(2 pi f t)

# Study-level patch of configs/tanks.yaml (the scenarios patch it further): the single joint's observer port
# carries well under 0.3 W, so a 20 mJ reserve satisfies the tank condition L > P_max_w tau_s (docs/passivity.md);
# the exo's default (L = 1.5 J for 20 W) would leave every scenario's observer tank in its reserve. The single
# joint keeps the first-order lambda_o lag: with order 2 and this small reserve one of the 12 random worlds of
# tests/test_passivity.py leaks 12 mJ (tolerance 10 mJ; order 1: <= 5 mJ); its SEA has no transients to smooth.
tanks:
  observer: {U: 1.0, L: 0.02, P_max_w: 0.3, order: 1}

# tau_d(t) = bias + amp1 cos(2 pi f t + phase) (f = the surface frequency, phase in rad). With phase = pi the
# command pushes harder while the surface recedes: the joint does net work on the surface every cycle (the
# energy-releasing case the tanks must stop). tanks: per-tank patches of configs/tanks.yaml; surface: patches
# of contact.surface for this scenario.
scenarios:
  tracking:                    # fig:good_force_tracking: tanks never active, the torque error -> 0
    tau_d: {bias: -0.5, amp1: 0.2, phase: 0.0}
    surface: {amp_rad: 0.05, freq_hz: 0.2}
    tanks: {torque: {H0: 0.8}, observer: {H0: 0.8}}
  torque_tank:                 # fig:tank_track (a)-(b): the torque tank runs empty and is refilled
    tau_d: {bias: -0.5, amp1: 0.3, phase: 3.14159}
    tanks: {torque: {H0: 0.3}, observer: {H0: 1.0}}
  observer_tank:               # fig:tank_track (c)-(d): the observer tank starts nearly empty; in phase the
    tau_d: {bias: -0.5, amp1: 0.3, phase: 0.0}          # torque port stays passive (torque tank never acts)
    tanks: {torque: {H0: 1.0}, observer: {H0: 0.01}}
  ablation:                    # fig:simu_ablation: periodic commands with and without tanks, net work per cycle
    tau_d: {bias: -0.5, amp1: 0.3, phase: 3.14159}
    tanks: {torque: {H0: 0.1}, observer: {H0: 0.1}}
