# 2D sparse navigation, 4 x 4 goal-direction splits, with the paper's budgets (its Table 3) and 3 seeds.
name: sparse-navigation
description: 2D navigation with sparse rewards (paid only within 0.2 of the goal); four goal-direction quarters.
train: {env: sb3_meta/SparsePointNav-v0, splits: [right, up, left, bottom]}
algorithms: [maml, rl2, varibad]
seeds: [0, 1, 2]
budgets: {meta_train: 2e7, adaptation: 5e6, multi_task: 2e7}
n_evaluations: 20
n_eval_trials: 20
n_test_tasks: 1
