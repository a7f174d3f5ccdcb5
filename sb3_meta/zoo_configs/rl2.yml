# RL² hyper-parameters in rl-baselines3-zoo format: one entry per env id of the suite.
# Reference: the official VariBAD code's RL² settings (github.com/lmzintgraf/varibad, commit 57e1795:
# config/pointrobot/args_pointrobot_rl2.py, config/mujoco/args_{cheetah_vel,cheetah_dir,ant_dir}_rl2.py); n_timesteps
# are the paper's meta-training budgets (its Table 3). n_envs and env_kwargs build the envs (episodes_per_trial, split,
# pad_to are gym.make options of the meta-envs); the rest go to RL2(...). batch_size is the minibatch size in steps:
# n_envs * n_steps / the reference's number of minibatches. The policy keeps RL2Policy's defaults, the reference's:
# GRU 128, latent layer 2 x 128 with ReLU, MLP 128; it is initialised as the reference's (its policy_initialisation
# 'normc' in every config: init='normc'). The value loss is the reference's (Huber, clipped by the PPO clip
# range, halved); advantages are normalised over the rollout; GAE is cut at every inner episode's time limit
# (TrialRecurrentPPO's defaults). On MuJoCo the env gets the Gaussian's samples as drawn, as the reference's do
# (clip_actions: false): the simulator clamps them and the control cost charges them whole.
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
  policy_kwargs: "dict(init='normc')"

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
  policy_kwargs: "dict(init='normc')"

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
  policy_kwargs: "dict(init='normc')"
  clip_actions: false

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
  policy_kwargs: "dict(init='normc')"
  clip_actions: false

sb3_meta/AntDir-v1:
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
  policy_kwargs: "dict(init='normc')"
  clip_actions: false

# Meta-World (pip install 'sb3-meta[metaworld]'): Meta-World's own RL² baselines, metaworld-algorithms
# (github.com/rainx0r/metaworld-algorithms, examples/meta_learning/rl2_ml1.py and rl2_ml10.py at commit 37ccb24): 10
# (ML1) or 20 (ML10) tasks per update, each a trial of 10 episodes of 500 steps collected whole (n_steps 5000), 10
# epochs, clip 0.2, lr 5e-4, gradient norm clipped at 1, gamma 0.99, GAE lambda 0.95, entropy 5e-3, GRU 256,
# backpropagation through chunks of 250 steps (their chunk_len; their chunks overlap by 50, ours do not) in 20
# minibatches per epoch (theirs: one step per chunk), advantages not normalised on ML1 (normalised on ML10), and
# their budgets (2e6 frames on ML1, 2e7 on ML10). What stays sb3-meta's: the learned value head of RL2Policy where they
# fit a linear feature baseline, and its trial embeddings before the GRU where they put a 2 x 256 tanh MLP.
# ML1's family is the split's ("reach-v3:train") or env_kwargs' env_name (reach-v3 by default).
sb3_meta/MetaWorldML1-v0:
  n_timesteps: !!float 2e6
  policy: MlpRL2Policy
  n_envs: 10
  env_kwargs: {episodes_per_trial: 10}
  n_steps: 5000
  batch_size: 2500
  sequence_length: 250
  n_epochs: 10
  learning_rate: !!float 5e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  clip_range_vf: 0.2
  ent_coef: !!float 5e-3
  max_grad_norm: 1.0
  normalize_advantage: false
  policy_kwargs: "dict(hidden_size=256, latent_dim=256, net_arch=[256])"

sb3_meta/MetaWorldML10-v0:
  n_timesteps: !!float 2e7
  policy: MlpRL2Policy
  n_envs: 20
  env_kwargs: {episodes_per_trial: 10}
  n_steps: 5000
  batch_size: 5000
  sequence_length: 250
  n_epochs: 10
  learning_rate: !!float 5e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  clip_range_vf: 0.2
  ent_coef: !!float 5e-3
  max_grad_norm: 1.0
  policy_kwargs: "dict(hidden_size=256, latent_dim=256, net_arch=[256])"
