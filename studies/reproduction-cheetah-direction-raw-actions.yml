# RL² on cheetah direction with the policy's actions sent to the env as sampled (clip_actions: false), as the
# reference's RL² does: the control cost then sees the whole Gaussian sample, and a rising action deviation costs
# reward. The run that differs only there from the RL² of `results/reproduction-cheetah-direction/` (meta-trained
# with the actions clipped before the env, the presets' setting until this test): with clipped actions RL² closed 48%
# of the gap and its action deviation rose to 2.2, with raw ones 88% and 0.24, so the MuJoCo presets now send the
# samples as drawn (VariBAD's on ant excepted) and this spec's override is theirs.
#   sb3-meta study studies/reproduction-cheetah-direction-raw-actions.yml -o results/reproduction-cheetah-direction-raw-actions
#   python benchmarks/experiments/reproduce.py results/reproduction-cheetah-direction results/reproduction-cheetah-direction-raw-actions
name: reproduction-cheetah-direction-raw-actions
description: >-
  RL² on cheetah direction at the paper's budget, its actions sent to the env unclipped as the reference's are.
train: {env: sb3_meta/HalfCheetahDir-v0, splits: [both]}
kinds: [meta_train]
algorithms:
  rl2: {budgets: {meta_train: 1e7}}
hyperparams:
  rl2: {sb3_meta/HalfCheetahDir-v0: {clip_actions: false}}
seeds: [0]
budgets: {meta_train: 1e7, adaptation: 2e6, multi_task: 1e7}
n_evaluations: 25
n_eval_trials: 20
