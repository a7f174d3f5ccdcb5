# MAML on cheetah direction for 4e7 frames, four times the paper's 1e7 (1,000 meta-iterations of the paper's batches:
# 10 tasks of 10 episodes of 200 steps), at the same presets: where MAML's curve ends, which the paper's budget does
# not show. pytorch-maml-rl's own halfcheetah-dir config runs 8e7 frames (500 iterations of 40 tasks of 20 episodes
# of 100 steps). Beside `sb3-meta study studies/reproduction-cheetah-direction.yml --algorithms maml`.
#   sb3-meta study studies/reproduction-cheetah-direction-maml-long.yml -o results/reproduction-cheetah-direction-maml-long
#   python benchmarks/experiments/reproduce.py results/reproduction-cheetah-direction-maml-long
name: reproduction-cheetah-direction-maml-long
description: >-
  MAML on cheetah direction for four times the paper's budget: where its curve ends.
train: {env: sb3_meta/HalfCheetahDir-v0, splits: [both]}
kinds: [meta_train]
algorithms:
  maml: {budgets: {meta_train: 4e7}}
seeds: [0]
budgets: {meta_train: 4e7, adaptation: 2e6, multi_task: 4e7}
n_evaluations: 50
n_eval_trials: 20
