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

sb3_meta/AntDir-v1:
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

# Meta-World (pip install 'sb3-meta[metaworld]'): garage's MAML-TRPO on Meta-World (github.com/rlworkgroup/garage,
# src/garage/examples/torch/maml_trpo_metaworld_ml1_push.py and maml_trpo_metaworld_ml10.py at commit 2d59480): 20
# tasks per meta-batch, 10 episodes of 500 steps per task and inner step, one inner step of lr 0.1, policy 100 x 100
# tanh, gamma 0.99, GAE lambda 1.0, TRPO's KL 0.01, and the linear feature baseline garage fits for its inner steps;
# budgets: Meta-World's own MAML baselines' (metaworld-algorithms, maml_trpo_ml1.py and maml_trpo_ml10.py: 2e6 frames on
# ML1, 1.5e7 on ML10), where garage's examples run 300 iterations.
sb3_meta/MetaWorldML1-v0:
  n_timesteps: !!float 2e6
  policy: MlpPolicy
  n_envs: 200
  meta_batch_size: 20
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
  policy_kwargs: "dict(net_arch=[100, 100], activation_fn=nn.Tanh)"

sb3_meta/MetaWorldML10-v0:
  n_timesteps: !!float 1.5e7
  policy: MlpPolicy
  n_envs: 200
  meta_batch_size: 20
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
  policy_kwargs: "dict(net_arch=[100, 100], activation_fn=nn.Tanh)"
