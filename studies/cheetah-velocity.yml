# Cheetah velocity, 6 x 6 goal-velocity intervals, with the paper's budgets (its Table 3) and 3 seeds.
name: cheetah-velocity
description: HalfCheetah running at a goal velocity; train and test on six one-unit velocity intervals.
train: {env: sb3_meta/HalfCheetahVel-v0, splits: ["[-3,-2]", "[-2,-1]", "[-1,0]", "[0,1]", "[1,2]", "[2,3]"]}
algorithms: [maml, rl2, varibad]
seeds: [0, 1, 2]
budgets: {meta_train: 1e7, adaptation: 2e6, multi_task: 1e7}
n_evaluations: 20
n_eval_trials: 20
n_test_tasks: 1
