# GA with the policy's action layer re-initialised first (mode gradient_reset) on the paper's navigation study: the
# Table 1 study's RL², VariBAD and MAML checkpoints meta-trained on the bottom quarter, adapted to every quarter at the
# paper's budgets.
# Its meta-training and experts are the same jobs as studies/navigation.yml's (same settings, same keys): copy them
# from that study's folder (results/meta_train, results/expert, checkpoints) into this one's to reuse them.
name: navigation-table1-reset
description: >-
  RL²-GA+reset, VariBAD-GA+reset and MAML-GA+reset on the navigation study's checkpoints meta-trained on bottom,
  adapted to every quarter, paper budgets.
train: {env: sb3_meta/PointNav-v0, splits: [bottom]}
test: {env: sb3_meta/PointNav-v0, splits: [right, up, left, bottom]}
algorithms:
  rl2:
    modes: [gradient_reset]
  varibad:
    modes: [gradient_reset]
  maml:
    modes: [gradient_reset]
    budgets: {meta_train: 1e7, multi_task: 1e7}
seeds: [0]
budgets: {meta_train: 5e6, adaptation: 2e6, multi_task: 5e6}
n_evaluations: 20
n_eval_trials: 20
n_test_tasks: 1
task_seed: 0
zoo_config: ../zoo_configs
hyperparams: {}
