# Cheetah direction <-> ant direction: different bodies, with the paper's budgets (its Table 3) and 3 seeds.
# Observations and actions are padded to the ant's sizes; the cheetah's extra action dimensions are masked out.
name: cheetah-ant-dir
description: Meta-train on HalfCheetah or Ant running in both directions, adapt to the other body.
train:
  - {env: sb3_meta/HalfCheetahDir-v0, splits: [both]}
  - {env: sb3_meta/AntDir-v1, splits: [both]}
pad_to: sb3_meta/AntDir-v1
algorithms: [maml, rl2, varibad]
seeds: [0, 1, 2]
budgets: {meta_train: 2e7, adaptation: 1e7, multi_task: 2e7}
n_evaluations: 20
n_eval_trials: 20
n_test_tasks: 2
