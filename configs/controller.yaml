# Passivity-based interaction controller (paper "Interactive control", equ:desire_th .. equ:Hdot_final).
# One source of truth for the controller gains; atp_warp.control.passivity.gains.load_gains(<set>) reads it.
#
# Joint layout (paper Table dynamic_table): J1, J2 direct drive (S1 = diag(1,1,0,0,0)); J3, J4, J5 cable SEAs
# (S2 = [0, I3]). Gain sizes per joint group:
#   joint space, one value per joint J1..J5 (diagonal 5x5):   K_p, K_d, K_v, K_q
#   cable SEAs,  one value per SEA  J3..J5 (diagonal 3x3):    K_s, K_theta, K_e  (and the plant's K, B)
#   scalars (the paper's "constants"):                          alpha_theta, beta_e, beta_q, k_g, zeta
#   implementation (ours, docs/passivity.md):                    sgn_eps, tau_dot_cutoff_hz, theta_d_filter_hz,
#                                                                u_abort_nm (optional, per joint; default off)
# A scalar given for a vector gain is broadcast. Joints not in `active` get zero command (safe torque off).
# K (SEA stiffness) and B (motor inertia) are plant parameters: `plant: exo` reads them from configs/exo.yaml;
# the single-joint study gives its own (the paper's K = 2.0 Nm/rad; B is not stated in the paper).
# Every set is checked against equ:con1..equ:con3 and k_g > zeta before it is used (conditions.py).

control_dt_s: 0.001            # the paper's 1 kHz microcontroller loop

sets:
  paper_single_joint:
    # The paper's single-joint SEA simulation (Results, "Passivity-based Controller"), run on J4 (the elbow SEA).
    active: [J4]
    plant: {K: 2.0, B: 0.05}   # K = 2.0 Nm/rad (paper); B in kg m^2 (our choice)
    K_p: 0.5                   # [-]     torque-error gain in F_f
    K_d: 0.05                  # [s]     torque-error-rate gain in F_f
    K_v: 5.0                   # [Nm s/rad] damping on the observer velocity error
    K_s: 2.0                   # [Nm s/rad] sliding gain (equ:u_sea)
    K_theta: 1.0               # [Nm/rad]   motor position-error gain (equ:u_sea)
    alpha_theta: 5.0           # [1/s]      slope of the sliding surface
    K_e: 4.0                   # [Nm/rad]   desired-input observer gain (equ:joint_des_ob)
    beta_e: 30.0               # [1/s]      desired-input observer innovation gain
    beta_q: 40.0               # [1/s]      joint observer innovation gain (equ:joint_ob)
    K_q: 20.0                  # [Nm/rad]   joint observer stiffness (about M beta_q^2 / 4: critically damped)
    k_g: 0.05                  # [Nm]       robust sgn gain, must exceed zeta
    zeta: 0.02                 # [Nm]       bound of the friction-estimate error |tau_f - tau_hat_f|
    sgn_eps: 0.01              # [rad/s]    smooth sign tanh(x/eps); 0 = exact sign (chatters at 1 kHz)
    tau_dot_cutoff_hz: 20.0    # [Hz] dirty derivative of the torque error; 0 = backward difference
    theta_d_filter_hz: 20.0    # [Hz] 2nd-order prefilter of theta_d feeding the desired-input observer

  exo:
    # The 5-DoF exoskeleton (J1, J2 direct drive, J3..J5 SEAs with K, B from configs/exo.yaml).
    active: [J1, J2, J3, J4, J5]
    plant: exo
    K_p: [0.5, 0.5, 0.5, 0.5, 0.5]
    K_d: [0.01, 0.01, 0.01, 0.01, 0.01]
    K_v: [8.0, 8.0, 10.0, 10.0, 6.0]
    K_s: [20.0, 20.0, 10.0]
    K_theta: [200.0, 200.0, 100.0]
    alpha_theta: 20.0
    K_e: [2000.0, 2000.0, 1000.0]   # stiff SEAs (K = 300/300/100) need a large K_e, beta_e for equ:con3
    beta_e: 200.0
    beta_q: 40.0
    K_q: [200.0, 180.0, 10.0, 25.0, 1.0]  # about M beta_q^2 / 4 at the rest pose
    k_g: 0.3
    zeta: 0.2
    sgn_eps: 0.02
    tau_dot_cutoff_hz: 30.0
    theta_d_filter_hz: 20.0
    u_abort_nm: [600.0, 600.0, 5000.0, 5000.0, 5000.0]  # 10x the direct drives' limit (configs/exo.yaml): beyond it
    # the direct-drive loop diverges (docs/passivity.md): u = 0, flags 4. The SEA motor command peaks at a few
    # hundred N m in ordinary transients (B x the prefilter's acceleration), so its bound only catches overflow.
