# MAML's inner step size on dense navigation, tuned as the paper did over {0.1, 0.05, 0.02, 0.01}: this spec is
# studies/navigation.yml's MAML (its budgets, seeds, evaluations and test tasks) at fast_lr 0.05; 0.1, the preset's,
# is navigation.yml itself. The value is chosen on the meta-trainings' own evaluation (their in-distribution return
# after the inner step), never on the OOD pairs; docs/results/navigation.md reports every value.
name: navigation-maml-lr0.05
description: Dense navigation, MAML at inner step size 0.05 (navigation.yml otherwise).
train: {env: sb3_meta/PointNav-v0, splits: [right, up, left, bottom]}
test: {env: sb3_meta/PointNav-v0, splits: [right, up, left, bottom]}
algorithms:
  maml:
    modes: [in_context, gradient, cmt]
    budgets: {meta_train: 1e7, multi_task: 1e7}
seeds: [0, 1, 2]
budgets: {meta_train: 5e6, adaptation: 2e6, multi_task: 5e6}
n_evaluations: 20
n_eval_trials: 20
n_test_tasks: 1
task_seed: 0
hyperparams:
  maml:
    sb3_meta/PointNav-v0: {fast_lr: 0.05}
