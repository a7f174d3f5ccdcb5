# The quick navigation study: every algorithm and mode on a 2 x 2 grid (right and left: the two OOD pairs are the
# opposite directions) with small budgets and smaller batches, one seed; it runs on 2 cores in about 3 minutes. Its
# numbers show the pipeline, not the paper's results: for those run studies/navigation.yml.
name: navigation-quick
description: Quick 2D navigation study (small budgets, 2 x 2 grid, one seed) to check the whole pipeline.
train: {env: sb3_meta/PointNav-v0, splits: [right, left]}
algorithms:
  maml:
    modes: [in_context, gradient, cmt]
  rl2:
    modes: [in_context, gradient, cmt]
  varibad:
    modes: [in_context, gradient, cmt]
seeds: [0]
budgets: {meta_train: 8e4, adaptation: 4e4, multi_task: 4e4}
n_evaluations: 5
n_eval_trials: 4
n_test_tasks: 1
hyperparams:
  rl2:
    sb3_meta/PointNav-v0: {n_envs: 4, env_kwargs: {episodes_per_trial: 2}, n_steps: 400, batch_size: 400}
  varibad:
    sb3_meta/PointNav-v0:
      {n_envs: 4, env_kwargs: {episodes_per_trial: 2}, n_steps: 200, batch_size: 200, vae_batch_trials: 4,
       vae_updates: 1, elbo_terms: 20, decode_steps: 20, vae_precollect_frames: 1000}
  maml:
    sb3_meta/PointNav-v0: {n_envs: 20, meta_batch_size: 4, fast_batch_size: 5}
