# A check that an install runs the whole study pipeline: meta-training, baselines, adaptation in every single-task
# mode, the report (tables, heatmaps, curves). It finishes in about a minute on 2 cores; at budgets this small nothing
# is learnt, so its numbers mean nothing. For a first result see navigation-quick.yml, for the paper's navigation.yml.
name: navigation-smoke
description: Smoke test of the study pipeline on 2D navigation (tiny budgets; the numbers mean nothing).
train: {env: sb3_meta/PointNav-v0, splits: [right]}
test: {env: sb3_meta/PointNav-v0, splits: [up]}
algorithms:
  maml:
    modes: [gradient]
  rl2:
    modes: [in_context, gradient]
  varibad:
    modes: [in_context, gradient]
seeds: [0]
budgets: {meta_train: 2e4, adaptation: 1e4, multi_task: 1e4}
n_evaluations: 2
n_eval_trials: 2
n_test_tasks: 1
hyperparams:
  varibad:
    sb3_meta/PointNav-v0: {elbo_terms: 50, decode_steps: 50}
