# A random wearer population of 10 000 pairs with the `exo` gains and the configured tanks: body mass and
# height (de Leva scaling), impedance, reaction delay, reliance on the assistance, cuff stiffness and damping,
# the assistance level, and occasional collisions and fights. The impedance ranges keep every wearer's own
# delayed reflex loop stable (docs/sweep.md). Pair i takes clip i mod (number of clips) of the
# training library. One H100 runs it in one batch; on a CPU use --limit for a smoke run.
#   python sweep.py --config configs/sweeps/population.yaml --out out/population --device cuda:0
#   python sweep.py --config configs/sweeps/population.yaml --out out/population_smoke --limit 64 --seconds 2
name: population
seconds: 5.0
seed: 0
chunk: 16384
tolerance_j: 0.05
motions: "synthetic:train"
base:
  controller.set: exo
random:
  n: 10000
  params:
    wearer.body_mass_kg: {uniform: [50.0, 110.0]}
    wearer.height_m: {uniform: [1.55, 1.95]}
    wearer.stiffness_scale: {loguniform: [0.6, 1.6]}
    wearer.damping_scale: {loguniform: [1.0, 2.0]}   # with stiffness x delay beyond ~2x the intrinsic damping
    wearer.delay_s: {uniform: [0.02, 0.05]}          # the arm's own reflex loop oscillates (not the robot's doing)
    wearer.reliance: {uniform: [0.5, 1.0]}
    cuff.stiffness_scale: {loguniform: [0.5, 2.0]}
    cuff.damping_scale: {loguniform: [0.5, 2.0]}
    assist.level: {uniform: [0.1, 0.5]}
    disturbance.collision.time_s: {choice: [null, null, null, 2.5]}
    disturbance.fight.time_s: {choice: [null, null, null, 3.0]}
