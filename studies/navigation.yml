# 2D navigation, 4 x 4 goal-direction splits (paper section 4.1), with the paper's budgets (its Table 3) and 3 seeds.
# Every key of a study spec is used here; see docs/study.md.
name: navigation
description: 2D navigation with dense rewards; train and test on the four goal-direction quarters of the circle.
# Conditions: {env, splits} groups (or a list of them). test defaults to train.
train: {env: sb3_meta/PointNav-v0, splits: [right, up, left, bottom]}
test: {env: sb3_meta/PointNav-v0, splits: [right, up, left, bottom]}
# Algorithms and their modes (in_context, gradient: single-task setting; cmt: multi-task setting); per-algorithm
# budgets override the study's.
algorithms:
  maml:
    modes: [in_context, gradient, cmt]
    budgets: {meta_train: 1e7, multi_task: 1e7}
  rl2:
    modes: [in_context, gradient, cmt]
  varibad:
    modes: [in_context, gradient, cmt]
seeds: [0, 1, 2]
# Frames: meta-training; single-task adaptation (and the expert baseline); multi-task adaptation (and the scratch
# baseline).
budgets: {meta_train: 5e6, adaptation: 2e6, multi_task: 5e6}
# Evaluations along each curve after the one at frame 0, and trials per evaluation.
n_evaluations: 20
n_eval_trials: 20
# Single test tasks drawn per test split (with task_seed) for the single-task setting.
n_test_tasks: 1
task_seed: 0
# Hyper-parameters: zoo_config/{algorithm}.yml entries of each env id, then these overrides.
zoo_config: ../zoo_configs
hyperparams: {}
