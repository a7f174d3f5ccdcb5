# Distribution shift on navigation (docs/study.md, "Distribution shift"): three quarters of the circle (right, up,
# left) give each method 6 OOD pairs, 4 between neighbouring quarters and 2 between opposite ones, for the report's
# rank correlations of score and rate with the shift. The quick study's budgets (adaptation halved), one test task per
# pair, one seed: 63 jobs, which took 67 minutes here on 2 cores shared with three other long runs.
name: navigation-shift
description: >-
  2D navigation: meta-train on the right, up and left quarters, adapt to each quarter, one seed, small budgets.
train: {env: sb3_meta/PointNav-v0, splits: [right, up, left]}
algorithms:
  maml:
    modes: [gradient]
  rl2:
    modes: [in_context, gradient]
  varibad:
    modes: [in_context, gradient]
seeds: [0]
budgets: {meta_train: 3e5, adaptation: 1e5, multi_task: 1e5}
n_evaluations: 10
n_eval_trials: 10
n_test_tasks: 1
hyperparams:
  # The reference's MuJoCo-style ELBO (50 terms of 50 decoded steps per trial): 3 to 4 times faster than the full ELBO
  # of the pointrobot preset.
  varibad:
    sb3_meta/PointNav-v0: {elbo_terms: 50, decode_steps: 50}
