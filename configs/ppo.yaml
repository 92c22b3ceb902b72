# rsl-rl 5.5 PPO, the paper's table:rl_params. The runner dict is passed to rsl_rl's OnPolicyRunner as is.
num_steps_per_env: 24
save_interval: 50
obs_groups: {actor: [policy], critic: [policy]}
actor:
  class_name: rsl_rl.models.MLPModel
  hidden_dims: [512, 256, 128]
  activation: elu
  obs_normalization: true
  distribution_cfg: {class_name: rsl_rl.modules.GaussianDistribution, init_std: 1.0, learn_std: true}
critic:
  class_name: rsl_rl.models.MLPModel
  hidden_dims: [512, 256, 128]
  activation: elu
  obs_normalization: true
algorithm:
  class_name: rsl_rl.algorithms.PPO
  learning_rate: 3.0e-4
  schedule: adaptive
  desired_kl: 0.01
  num_learning_epochs: 5
  num_mini_batches: 4
  gamma: 0.99
  lam: 0.95
  clip_param: 0.2
  use_clipped_value_loss: true   # value clip 0.2 (rsl-rl clips the value with clip_param)
  max_grad_norm: 1.0
  entropy_coef: 0.001
  value_loss_coef: 1.0
