# Meta-World ML10 (pip install 'sb3-meta[metaworld]'): meta-train on the ten train families, adapt to the train
# families (in distribution) and to the five held-out test families, with Meta-World's published budgets (the presets':
# 2e7 frames of meta-training for RL² and VariBAD, 1.5e7 for MAML) and 2e6 of adaptation, three seeds. Its price on
# these 2 cores: `sb3-meta study studies/metaworld-ml10.yml --dry-run` (docs/results/metaworld.md).
name: metaworld-ml10
description: >-
  Meta-World ML10: meta-train on its 10 train families, adapt to them and to its 5 held-out families, three seeds.
train: {env: sb3_meta/MetaWorldML10-v0, splits: [train]}
test: {env: sb3_meta/MetaWorldML10-v0, splits: [train, test]}
algorithms:
  maml:
    modes: [gradient]
    budgets: {meta_train: 1.5e7}
  rl2:
    modes: [in_context, gradient]
  varibad:
    modes: [in_context, gradient]
seeds: [0, 1, 2]
budgets: {meta_train: 2e7, adaptation: 2e6, multi_task: 2e7}
n_evaluations: 20
n_eval_trials: 10
n_test_tasks: 5
