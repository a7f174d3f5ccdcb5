# VariBAD hyper-parameters in rl-baselines3-zoo format: one entry per env id of the suite.
# Reference: the official VariBAD code's per-env config files, as VARIBAD_PRESETS ("pointrobot" for both navigation
# envs, "cheetah-vel", "cheetah-dir", "ant-dir"); n_timesteps are the paper's meta-training budgets (its Table 3).
# n_envs and env_kwargs build the envs (episodes_per_trial, split, pad_to are gym.make options of the meta-envs); the
# rest go to VariBAD(...). batch_size is the minibatch size in steps: n_envs * n_steps / number of minibatches. The value loss is the reference's: Huber, clipped
# by the PPO clip range (clip_range_vf), halved; advantages are normalised over the rollout.

sb3_meta/PointNav-v0:
  n_timesteps: !!float 5e6
  policy: MlpVariBADPolicy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 3}
  n_steps: 200
  batch_size: 400
  n_epochs: 2
  learning_rate: !!float 7e-4
  gamma: 0.99
  gae_lambda: 0.9
  clip_range: 0.1
  clip_range_vf: 0.1
  ent_coef: !!float 1e-3
  vae_learning_rate: !!float 1e-3
  vae_buffer_size: 10000
  vae_batch_trials: 15
  vae_updates: 3
  vae_precollect_frames: 5000
  kl_weight: 1.0
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128, 128], vf=[128, 128, 128]))"

sb3_meta/SparsePointNav-v0:
  n_timesteps: !!float 2e7
  policy: MlpVariBADPolicy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 3}
  n_steps: 200
  batch_size: 400
  n_epochs: 2
  learning_rate: !!float 7e-4
  gamma: 0.99
  gae_lambda: 0.9
  clip_range: 0.1
  clip_range_vf: 0.1
  ent_coef: !!float 1e-3
  vae_learning_rate: !!float 1e-3
  vae_buffer_size: 10000
  vae_batch_trials: 15
  vae_updates: 3
  vae_precollect_frames: 5000
  kl_weight: 1.0
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128, 128], vf=[128, 128, 128]))"

sb3_meta/HalfCheetahVel-v0:
  n_timesteps: !!float 1e7
  policy: MlpVariBADPolicy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 2}
  n_steps: 200
  batch_size: 800
  n_epochs: 2
  learning_rate: !!float 7e-4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  clip_range_vf: 0.1
  ent_coef: !!float 1e-2
  vae_learning_rate: !!float 1e-3
  vae_buffer_size: 10000
  vae_batch_trials: 10
  vae_updates: 1
  vae_precollect_frames: 0
  kl_weight: 1.0
  elbo_terms: 50
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), vae_kwargs=dict(reward_decoder_prev_obs=True, reward_decoder_action=True))"

sb3_meta/HalfCheetahDir-v0:
  n_timesteps: !!float 1e7
  policy: MlpVariBADPolicy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 2}
  n_steps: 200
  batch_size: 800
  n_epochs: 2
  learning_rate: !!float 7e-4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  clip_range_vf: 0.1
  ent_coef: !!float 1e-2
  vae_learning_rate: !!float 1e-3
  vae_buffer_size: 10000
  vae_batch_trials: 10
  vae_updates: 1
  vae_precollect_frames: 5000
  kl_weight: 0.1
  elbo_terms: 50
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), vae_kwargs=dict(reward_decoder_prev_obs=True, reward_decoder_action=True))"

sb3_meta/AntDir-v0:
  n_timesteps: !!float 2e7
  policy: MlpVariBADPolicy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 2}
  n_steps: 200
  batch_size: 800
  n_epochs: 2
  learning_rate: !!float 7e-4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.05
  clip_range_vf: 0.05
  ent_coef: !!float 1e-2
  vae_learning_rate: !!float 1e-3
  vae_buffer_size: 10000
  vae_batch_trials: 10
  vae_updates: 1
  vae_precollect_frames: 0
  kl_weight: 1.0
  elbo_terms: 50
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), vae_kwargs=dict(reward_decoder_prev_obs=True, reward_decoder_action=True))"
