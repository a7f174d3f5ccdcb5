# The quick navigation study, the README's main job: on two neighbouring quarters of the circle (right and up; their
# OOD pairs are right -> up and up -> right), RL² and VariBAD in context and with gradient adaptation, and MAML with
# its inner-loop steps, one seed, in about 7 minutes on 2 cores. Budgets are small (6% of the paper's meta-training
# for RL² and VariBAD, 3% for MAML, 10% of its adaptation) but each agent first learns its own split: in context on
# its own quarter RL² returns -29 and -67 per episode and VariBAD -20 and -75, MAML about -10 after its inner step
# (the oracle: -4; standing still: -100; the untrained policies, initialised as the reference's, drift to -185 to
# -549). At that size it shows the paper's single-task finding: the context methods score lower in context on OOD
# tasks than after gradient adaptation, and MAML adapts. For the paper's numbers run studies/navigation.yml.
name: navigation-quick
description: >-
  Quick 2D navigation study: meta-train on the right and up quarters, adapt to the other (and the same) quarter, one
  seed, small budgets.
train: {env: sb3_meta/PointNav-v0, splits: [right, up]}
algorithms:
  maml:
    modes: [gradient]
  rl2:
    modes: [in_context, gradient]
  varibad:
    modes: [in_context, gradient]
seeds: [0]
budgets: {meta_train: 3e5, adaptation: 2e5, multi_task: 2e5}
n_evaluations: 10
n_eval_trials: 10
n_test_tasks: 1
hyperparams:
  # The reference's MuJoCo-style ELBO (50 terms of 50 decoded steps per trial): 3 to 4 times faster than the full ELBO
  # of the pointrobot preset.
  varibad:
    sb3_meta/PointNav-v0: {elbo_terms: 50, decode_steps: 50}
