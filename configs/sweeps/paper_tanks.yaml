# The paper's tank design (configs/tanks.yaml: H = t^2/2, beta from U, cosine alpha on [L, L + delta]) with
# the 5-DoF gain set `exo` of configs/controller.yaml (the paper states gains only for its single-joint SEA
# study; `exo` keeps its K_p and is tuned for the exo's stiff SEAs, docs/passivity.md), sweeping the tank
# limits U and L of both tanks. Every pair carries an energy-releasing interaction so that the tanks matter:
# the wearer shakes the arm (fight) from 1 s on while the anatomical torque lags the motion by 30 ms
# (assist.latency_s: a predictor that does not hide the pipeline delay turns the inertial assistance into
# negative damping). Three clips per tank setting. Both tanks start just above their transition band at most
# (torque 0.1 J, observer 1.6 J). The observer limit L = 0.1 J breaks the tank condition L > P_max_w tau_s
# (= 20 W x 50 ms = 1 J, docs/passivity.md): those 54 pairs are rejected before the run (summary.json
# "rejected", margin -0.9 J); L = 1.5 J passes.
#   python sweep.py --config configs/sweeps/paper_tanks.yaml --out out/paper_tanks
name: paper_tanks
seconds: 4.0
seed: 0
chunk: 4096
tolerance_j: 0.05
motions: "synthetic:train"
base:
  controller.set: exo
  assist.latency_s: 0.03
  disturbance.fight.time_s: 1.0
  tanks.torque.H0: 0.1
  tanks.observer.H0: 1.6
grid:
  tanks.torque.U: [0.2, 1.0, 5.0]
  tanks.torque.L: [0.005, 0.1]
  tanks.observer.U: [2.0, 5.0, 10.0]
  tanks.observer.L: [0.1, 1.5]
  motion.clip: [elbow_flexion_00, reach_02, lateral_raise_02]
