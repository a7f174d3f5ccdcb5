# RL² hyper-parameters in rl-baselines3-zoo format: one entry per env id of the suite.
# Reference: the official VariBAD code's RL² settings (github.com/lmzintgraf/varibad, commit 57e1795:
# config/pointrobot/args_pointrobot_rl2.py, config/mujoco/args_{cheetah_vel,cheetah_dir,ant_dir}_rl2.py); n_timesteps
# are the paper's meta-training budgets (its Table 3). n_envs and env_kwargs build the envs (episodes_per_trial, split,
# pad_to are gym.make options of the meta-envs); the rest go to RL2(...). batch_size is the minibatch size in steps:
# n_envs * n_steps / the reference's number of minibatches. The policy keeps RL2Policy's defaults, the reference's:
# GRU 128, latent layer 2 x 128 with ReLU, MLP 128. The value loss is the reference's (Huber, clipped by the PPO clip
# range, halved); advantages are normalised over the rollout; GAE is cut at every inner episode's time limit
# (TrialRecurrentPPO's defaults).
sb3_meta/PointNav-v0:
  n_timesteps: !!float 5e6
  policy: MlpRL2Policy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 3}
  n_steps: 600
  batch_size: 1200
  n_epochs: 2
  learning_rate: !!float 7e-4
  gamma: 0.99
  gae_lambda: 0.9
  clip_range: 0.1
  clip_range_vf: 0.1
  ent_coef: !!float 1e-3
  max_grad_norm: 0.5

sb3_meta/SparsePointNav-v0:
  n_timesteps: !!float 2e7
  policy: MlpRL2Policy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 3}
  n_steps: 600
  batch_size: 1200
  n_epochs: 2
  learning_rate: !!float 7e-4
  gamma: 0.99
  gae_lambda: 0.9
  clip_range: 0.1
  clip_range_vf: 0.1
  ent_coef: !!float 1e-3
  max_grad_norm: 0.5

sb3_meta/HalfCheetahVel-v0:
  n_timesteps: !!float 1e7
  policy: MlpRL2Policy
  n_envs: 16
  env_kwargs: {episodes_per_trial: 2}
  n_steps: 800
  batch_size: 3200
  n_epochs: 2
  learning_rate: !!float 7e-4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  clip_range_vf: 0.1
  ent_coef: !!float 1e-2
  max_grad_norm: 0.5

sb3_meta/HalfCheetahDir-v0:
  n_timesteps: !!float 1e7
  policy: MlpRL2Policy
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
  max_grad_norm: 0.5

sb3_meta/AntDir-v0:
  n_timesteps: !!float 2e7
  policy: MlpRL2Policy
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
  max_grad_norm: 0.5
