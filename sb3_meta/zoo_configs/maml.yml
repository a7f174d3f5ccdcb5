# MAML hyper-parameters in rl-baselines3-zoo format: one entry per env id of the suite.
# Reference: pytorch-maml-rl (github.com/tristandeleu/pytorch-maml-rl, commit 21d4ba1; configs/maml/*.yaml) with the
# paper's batch sizes (meta_batch_size = fast_batch_size = 10); n_timesteps are the paper's meta-training budgets (its
# Table 3). n_envs = meta_batch_size * fast_batch_size: every episode of a meta-batch steps in one vectorised call.
# Test-time adaptation (mode "gradient", and the expert baseline) repeats the inner step on fast_batch_size episodes.
# fast_lr is tuned per domain in {0.1, 0.05, 0.02, 0.01} by the paper; 0.1 is pytorch-maml-rl's value everywhere.
# policy MlpPolicy is sb3_meta.maml.MlpPolicy: initialised as pytorch-maml-rl's (Xavier-uniform weights, zero biases,
# standard deviation 1); on MuJoCo it acts in [-10, 10] (action_scale=10.0, the reference's normalization_scale).

sb3_meta/PointNav-v0:
  n_timesteps: !!float 1e7
  policy: MlpPolicy
  n_envs: 100
  meta_batch_size: 10
  fast_batch_size: 10
  fast_lr: 0.1
  num_inner_steps: 1
  first_order: false
  gamma: 0.99
  gae_lambda: 1.0
  target_kl: 0.01
  cg_max_steps: 10
  cg_damping: !!float 1e-5
  line_search_max_iter: 15
  line_search_shrinking_factor: 0.8
  baseline_reg_coeff: !!float 1e-5
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"

sb3_meta/SparsePointNav-v0:
  n_timesteps: !!float 2e7
  policy: MlpPolicy
  n_envs: 100
  meta_batch_size: 10
  fast_batch_size: 10
  fast_lr: 0.1
  num_inner_steps: 1
  first_order: false
  gamma: 0.99
  gae_lambda: 1.0
  target_kl: 0.01
  cg_max_steps: 10
  cg_damping: !!float 1e-5
  line_search_max_iter: 15
  line_search_shrinking_factor: 0.8
  baseline_reg_coeff: !!float 1e-5
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"

sb3_meta/HalfCheetahVel-v0:
  n_timesteps: !!float 1e7
  policy: MlpPolicy
  n_envs: 100
  meta_batch_size: 10
  fast_batch_size: 10
  fast_lr: 0.1
  num_inner_steps: 1
  first_order: false
  gamma: 0.99
  gae_lambda: 1.0
  target_kl: 0.01
  cg_max_steps: 10
  cg_damping: !!float 1e-5
  line_search_max_iter: 15
  line_search_shrinking_factor: 0.8
  baseline_reg_coeff: !!float 1e-5
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, action_scale=10.0)"

sb3_meta/HalfCheetahDir-v0:
  n_timesteps: !!float 1e7
  policy: MlpPolicy
  n_envs: 100
  meta_batch_size: 10
  fast_batch_size: 10
  fast_lr: 0.1
  num_inner_steps: 1
  first_order: false
  gamma: 0.99
  gae_lambda: 1.0
  target_kl: 0.01
  cg_max_steps: 10
  cg_damping: !!float 1e-5
  line_search_max_iter: 15
  line_search_shrinking_factor: 0.8
  baseline_reg_coeff: !!float 1e-5
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, action_scale=10.0)"

sb3_meta/AntDir-v0:
  n_timesteps: !!float 2e7
  policy: MlpPolicy
  n_envs: 100
  meta_batch_size: 10
  fast_batch_size: 10
  fast_lr: 0.1
  num_inner_steps: 1
  first_order: false
  gamma: 0.99
  gae_lambda: 1.0
  target_kl: 0.01
  cg_max_steps: 10
  cg_damping: !!float 1e-5
  line_search_max_iter: 15
  line_search_shrinking_factor: 0.8
  baseline_reg_coeff: !!float 1e-5
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, action_scale=10.0)"
