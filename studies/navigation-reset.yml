# Gradient adaptation that escapes saturated actions: GA against GA with the policy's action layer re-initialised
# first (mode gradient_reset), on dense navigation meta-trained on two opposite quarters (up, bottom) and adapted to
# all four, one seed, at budgets of about an hour on 2 cores. Every GA curve records the saturation of the actions
# (the expected fraction of clipped samples and the mean's margin to the bound) at each evaluation.
name: navigation-reset
description: >-
  GA and GA+reset on dense navigation: meta-train on up and bottom, adapt to every quarter, one seed, small budgets.
train: {env: sb3_meta/PointNav-v0, splits: [up, bottom]}
test: {env: sb3_meta/PointNav-v0, splits: [right, up, left, bottom]}
algorithms:
  maml:
    modes: [gradient, gradient_reset]
    budgets: {meta_train: 1e6}
  rl2:
    modes: [in_context, gradient, gradient_reset]
  varibad:
    modes: [in_context, gradient, gradient_reset]
seeds: [0]
budgets: {meta_train: 5e5, adaptation: 2e5, multi_task: 2e5}
n_evaluations: 10
n_eval_trials: 10
n_test_tasks: 1
hyperparams:
  # The reference's MuJoCo-style ELBO (50 terms of 50 decoded steps per trial), for speed at these budgets.
  varibad:
    sb3_meta/PointNav-v0: {elbo_terms: 50, decode_steps: 50}
