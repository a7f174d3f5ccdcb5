# VariBAD hyper-parameters in rl-baselines3-zoo format: one entry per env id of the suite.
# Reference: the official VariBAD code (github.com/lmzintgraf/varibad, commit 57e1795), its per-env config files
# config/pointrobot/args_pointrobot_varibad.py for both navigation envs and config/mujoco/args_{cheetah_vel,
# cheetah_dir,ant_dir}_varibad.py; n_timesteps are the paper's meta-training budgets (its Table 3). n_envs and
# env_kwargs build the envs (episodes_per_trial, split, pad_to are gym.make options of the meta-envs); the rest go to
# VariBAD(...). batch_size is the minibatch size in steps: n_envs * n_steps / the reference's number of minibatches.
# The value loss is the reference's (Huber, clipped by the PPO clip range, halved); advantages are normalised over
# the rollout; GAE is cut at every inner episode's time limit (bootstrap_time_limits, on by default). The policy is
# initialised as the reference's (its policy_initialisation 'normc' in every config: init='normc'). On MuJoCo the
# env gets the Gaussian's samples as drawn, as the reference's do (clip_actions: false): the simulator clamps them
# and the control cost charges them whole (on ant they are clipped, a deliberate difference: its entry says why).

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
  policy_kwargs: "dict(init='normc', net_arch=dict(pi=[128, 128, 128], vf=[128, 128, 128]))"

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
  policy_kwargs: "dict(init='normc', net_arch=dict(pi=[128, 128, 128], vf=[128, 128, 128]))"

sb3_meta/HalfCheetahVel-v0:
  n_timesteps: !!float 1e7
  policy: MlpVariBADPolicy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 2}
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
  decode_steps: 50
  vae_bptt_steps: 50
  vae_max_grad_norm: 1.0
  n_steps: 400
  batch_size: 800
  n_epochs: 2
  policy_kwargs: "dict(init='normc', net_arch=dict(pi=[128, 128], vf=[128, 128]), vae_kwargs=dict(reward_decoder_prev_obs=True, reward_decoder_action=True))"
  clip_actions: false

sb3_meta/HalfCheetahDir-v0:
  n_timesteps: !!float 1e7
  policy: MlpVariBADPolicy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 2}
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
  decode_steps: 50
  vae_bptt_steps: 50
  vae_max_grad_norm: 1.0
  n_steps: 800
  batch_size: 3200
  n_epochs: 16
  # The reference's norm_actions_pre_sampling: tanh on the action mean.
  policy_kwargs: "dict(init='normc', net_arch=dict(pi=[128, 128], vf=[128, 128]), vae_kwargs=dict(reward_decoder_prev_obs=True, reward_decoder_action=True), tanh_action_mean=True)"
  clip_actions: false

sb3_meta/AntDir-v1:
  n_timesteps: !!float 2e7
  policy: MlpVariBADPolicy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 2}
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
  decode_steps: 50
  vae_bptt_steps: 50
  vae_max_grad_norm: 1.0
  n_steps: 200
  # A deliberate difference: 4 minibatches per epoch (8 policy updates per 3,200-frame rollout, as RL²'s ant preset),
  # where the reference's args_ant_dir_varibad.py takes one (2 updates). With one, VariBAD stood still for all of 5e6
  # frames here; with 4, and nothing else changed, it walked (docs/results/reproduction.md).
  batch_size: 800
  n_epochs: 2
  policy_kwargs: "dict(init='normc', net_arch=dict(pi=[128, 128], vf=[128, 128]), vae_kwargs=dict(reward_decoder_prev_obs=True, reward_decoder_action=True))"
  # A second deliberate difference: the actions are clipped before the env (clip_actions left at True), where the
  # reference sends the samples as drawn. Sent as drawn, ant's control cost (0.5 * sum(a^2) over 8 actuators) charged
  # them whole and VariBAD stood still for all of 5e6 frames; clipped, and nothing else changed, it walked.

# Meta-World (pip install 'sb3-meta[metaworld]'): the official VariBAD code has no Meta-World config. The settings are
# those of the one published VariBAD run on Meta-World we know of, GLiBRL's (github.com/RDLLab/GLiBRL, a fork of
# metaworld-algorithms; examples/meta_learning/varibad_ml10.py at commit 44bfd8d): 20 tasks per update, policy 128 x
# 128 tanh, clip 0.1, 2 epochs of 8 minibatches, 3 VAE updates per update, 2e7 frames on ML10 (2e6 on ML1, as the RL²
# baseline's ML1 budget); the VAE and the rest are the reference's MuJoCo settings (config/mujoco/args_ant_dir_varibad.py
# at 57e1795: lr 7e-4, gamma 0.97, GAE 0.9, entropy 1e-2, KL weight 0.1, ELBO subsampled 50 x 50). Deliberate
# differences: trials of 10 episodes (GLiBRL: 2), as the other Meta-World presets and the benchmark's 10 adaptation
# episodes, with rollouts of 1000 steps (2 episodes, GLiBRL's rollout per task); a VAE buffer of 1,000 trials (a
# Meta-World trial is 5,000 steps: 10,000 would not fit in memory).
sb3_meta/MetaWorldML1-v0:
  n_timesteps: !!float 2e6
  policy: MlpVariBADPolicy
  n_envs: 20
  env_kwargs: {episodes_per_trial: 10}
  learning_rate: !!float 7e-4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  clip_range_vf: 0.1
  ent_coef: !!float 1e-2
  vae_learning_rate: !!float 1e-3
  vae_buffer_size: 1000
  vae_batch_trials: 10
  vae_updates: 3
  vae_precollect_frames: 5000
  kl_weight: 0.1
  elbo_terms: 50
  decode_steps: 50
  vae_bptt_steps: 50
  vae_max_grad_norm: 1.0
  n_steps: 1000
  batch_size: 2500
  n_epochs: 2
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), vae_kwargs=dict(reward_decoder_prev_obs=True, reward_decoder_action=True))"

sb3_meta/MetaWorldML10-v0:
  n_timesteps: !!float 2e7
  policy: MlpVariBADPolicy
  n_envs: 20
  env_kwargs: {episodes_per_trial: 10}
  learning_rate: !!float 7e-4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  clip_range_vf: 0.1
  ent_coef: !!float 1e-2
  vae_learning_rate: !!float 1e-3
  vae_buffer_size: 1000
  vae_batch_trials: 10
  vae_updates: 3
  vae_precollect_frames: 5000
  kl_weight: 0.1
  elbo_terms: 50
  decode_steps: 50
  vae_bptt_steps: 50
  vae_max_grad_norm: 1.0
  n_steps: 1000
  batch_size: 2500
  n_epochs: 2
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), vae_kwargs=dict(reward_decoder_prev_obs=True, reward_decoder_action=True))"
