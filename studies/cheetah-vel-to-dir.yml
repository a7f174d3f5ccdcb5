# Cheetah velocity -> cheetah direction: a different reward structure, with the paper's budgets (its Table 3).
# Rows: the six velocity intervals meta-trained on. The test split is both directions: the multi-task setting (CMT and
# its scratch baseline) runs in both directions, as the paper's multi-task test; the single-task setting draws its two
# test tasks from it, running forward and running backward, one expert and one adaptation per direction (the pair's
# value is the mean over the two).
name: cheetah-vel-to-dir
description: Meta-train HalfCheetah on goal velocities, adapt to running forward and backward as fast as possible.
train: {env: sb3_meta/HalfCheetahVel-v0, splits: ["[-3,-2]", "[-2,-1]", "[-1,0]", "[0,1]", "[1,2]", "[2,3]"]}
test: {env: sb3_meta/HalfCheetahDir-v0, splits: [both]}
algorithms: [maml, rl2, varibad]
seeds: [0, 1, 2]
budgets: {meta_train: 1e7, adaptation: 5e6, multi_task: 1e7}
n_evaluations: 20
n_eval_trials: 20
n_test_tasks: 2
