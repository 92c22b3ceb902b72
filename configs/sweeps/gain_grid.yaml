# A gain grid around the 5-DoF set `exo` (configs/controller.yaml): the torque-error gain K_p, the slope of the
# SEA sliding surface alpha_theta and the bandwidth of the theta_d prefilter (docs/passivity.md, item 1), on two
# clips. alpha_theta = 10 breaks equ:con1 (and P_r > 0) with the exo's stiff SEAs: those 18 grid points are
# rejected before the run and listed in summary.json.
#   python sweep.py --config configs/sweeps/gain_grid.yaml --out out/gain_grid
name: gain_grid
seconds: 4.0
seed: 0
chunk: 4096
tolerance_j: 0.05
motions: "synthetic:train"
base:
  controller.set: exo
grid:
  controller.K_p: [0.2, 0.5, 1.0]
  controller.alpha_theta: [10.0, 20.0, 40.0]
  controller.theta_d_filter_hz: [10.0, 20.0, 40.0]
  motion.clip: [elbow_flexion_00, reach_02]
