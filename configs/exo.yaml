# Exoskeleton parameters (paper Preliminaries, eq. jointsys / seasys, Table dynamic_table).
# One source of truth: atp_warp.sim.exo.model.load_exo() reads this file and assets/<description>.
# Link masses, inertias, lengths and the J1/J2 rotor armature are in the description file.

description: exo5.xml          # under assets/ (or an absolute path)
joints: [J1, J2, J3, J4, J5]   # J1, J2 direct drive (S1); J3..J5 cable SEAs (S2 = [0, I3])

sea:                            # J3, J4, J5 in this order
  stiffness_nm_per_rad: [300.0, 300.0, 100.0]   # K, cable + spring stiffness at the joint
  motor_inertia_kgm2: [0.15, 0.15, 0.08]        # B, AK80-64 rotor reflected through its 64:1 reduction

# Joint-side friction of the SEA joints (the disturbance tau_f of eq. jointsys; its estimate tau_hat_f
# is the controller's polynomial fit). tau_hat_f(v) = -tanh(v / smoothing) * (c0 + c1|v| + c2 v^2 + c3 |v|^3),
# v in rad/s, torque in N m. Backdrivability < 0.7 N m at 10 deg/s (paper, Experiments).
friction:
  poly_coeffs: [[0.30, 1.20, 0.10, 0.0],
                [0.35, 1.00, 0.10, 0.0],
                [0.20, 0.60, 0.05, 0.0]]
  smoothing_rad_s: 0.02

torque_limit_nm: [60.0, 60.0, 50.0, 50.0, 50.0]   # >= 48 N m assistance on every joint (paper)

integrator:
  dt_s: 0.001          # >= 1 kHz (the paper's control rate)
  method: rk4          # rk4 | semi_implicit (cheaper, first-order energy error: see docs/design.md)

# Kinematic map MyoArm q_h <-> exo q_m (atp_warp.sim.exo.kinmap): damped tau_r = J^-T tau_h near the
# arm-down singularity (J1 = J2 = 0). Damping acts when sigma_min(E_h) < damping_threshold.
kinmap:
  damping_max: 0.05
  damping_threshold: 0.1
