"""
``ExplorationReset``: give a meta-trained policy back the exploration that meta-training took away, when gradient
adaptation starts (paper section 6, future work: "agents that, when faced with an OOD task, start exploring more
widely again").

Meta-training shrinks the policy's action noise to what its own tasks need. On an OOD task with sparse rewards that
noise is too small to ever reach the reward, so gradient adaptation gets no signal (the paper's sparse-navigation
failure, its appendix on sparse navigation: MAML's gradients stay zero throughout). The callback, passed to
``adapt_ood(model, env, "gradient", budget, callback=ExplorationReset(...))``, acts when the adaptation's training
starts:

- it resets the policy's log standard deviation (the state-independent ``log_std`` of SB3's diagonal Gaussian) to
  its initial value, the policy's ``log_std_init`` (0 unless ``policy_kwargs`` said otherwise), or to a given value,
  and clears the optimiser's moments of it, so that Adam's momentum from meta-training does not pull it back down;
- for PPO-trained models (RL², VariBAD), it raises the entropy coefficient to ``ent_coef`` for the updates of the
  first ``warmup_timesteps`` frames and then restores the model's own (at the end of training at the latest).

MAML adapts by its REINFORCE inner step, which has no entropy term: only the log-std reset applies to it, and
``ent_coef`` raises an error there rather than doing nothing.

The callback acts at ``_on_training_start``, not at frame 0 of a longer run: passed to a training that starts later
(the gradient phase of an adaptation that switches mode), it acts when that training starts, and counts its warm-up
from there.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

#: ``log_std="initial"``: reset to the policy's own initial value, its ``log_std_init``.
INITIAL_LOG_STD = "initial"


def _is_number(value: Any) -> bool:
    # bool is an int to Python, but True is no log-std or coefficient.
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


class ExplorationReset(BaseCallback):
    """
    At the start of training, reset the policy's log standard deviation and raise the entropy coefficient for a
    warm-up.

    :param log_std: the log standard deviation to reset the policy's to: ``"initial"`` for its initial value
        (``policy.log_std_init``, from the model's ``policy_kwargs``; SB3's default is 0, a standard deviation of 1),
        a number for that value, ``None`` for no reset
    :param ent_coef: the entropy coefficient of the warm-up's updates (PPO-trained models: RL², VariBAD); ``None``
        leaves the model's coefficient as it is
    :param warmup_timesteps: frames, counted from the start of this training, whose rollouts are trained with
        ``ent_coef``; the updates of rollouts that start later use the model's own coefficient again. Required with
        ``ent_coef``, meaningless without it
    :param verbose: 1 prints the reset and the restore
    """

    def __init__(
        self,
        log_std: float | str | None = INITIAL_LOG_STD,
        ent_coef: float | None = None,
        warmup_timesteps: int | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if not (log_std is None or log_std == INITIAL_LOG_STD or (_is_number(log_std) and math.isfinite(log_std))):
            raise ValueError(f"log_std must be {INITIAL_LOG_STD!r}, a finite number or None, got {log_std!r}")
        if ent_coef is not None and not (_is_number(ent_coef) and 0 <= ent_coef < math.inf):
            raise ValueError(f"ent_coef must be a non-negative number or None, got {ent_coef!r}")
        if ent_coef is None and warmup_timesteps is not None:
            raise ValueError(
                f"warmup_timesteps={warmup_timesteps!r} without ent_coef: the warm-up is the entropy coefficient's; "
                "pass ent_coef too, or leave warmup_timesteps None"
            )
        if ent_coef is not None and not (isinstance(warmup_timesteps, int | np.integer) and warmup_timesteps >= 1):
            raise ValueError(f"ent_coef needs warmup_timesteps, a positive number of frames, got {warmup_timesteps!r}")
        if log_std is None and ent_coef is None:
            raise ValueError("ExplorationReset with log_std=None and ent_coef=None would change nothing")
        self.log_std = log_std
        self.ent_coef = None if ent_coef is None else float(ent_coef)
        self.warmup_timesteps = None if warmup_timesteps is None else int(warmup_timesteps)
        #: the model's own entropy coefficient while the warm-up's is in place, else ``None``
        self.saved_ent_coef: float | None = None
        self._start = 0

    def _init_callback(self) -> None:
        # Checked when the model is known, before anything changes: an option that does not apply is an error.
        if self.log_std is not None and not isinstance(getattr(self.model.policy, "log_std", None), th.nn.Parameter):
            raise ValueError(
                f"log_std reset needs a policy with a state-independent log_std parameter (SB3's diagonal Gaussian), "
                f"got {type(self.model.policy).__name__}; pass log_std=None"
            )
        if self.ent_coef is not None and not _is_number(getattr(self.model, "ent_coef", None)):
            raise ValueError(
                f"{type(self.model).__name__} has no entropy coefficient (MAML's inner step is REINFORCE, without an "
                "entropy term): ent_coef applies to PPO-trained models (RL2, VariBAD); pass ent_coef=None"
            )

    def initial_log_std(self) -> float:
        """:return: the value the reset sets: ``log_std`` if a number, else the policy's ``log_std_init``"""
        if _is_number(self.log_std):
            return float(self.log_std)  # type: ignore[arg-type]
        return float(self.model.policy.log_std_init)

    def _on_training_start(self) -> None:
        self._start = self.model.num_timesteps
        if self.log_std is not None:
            self._reset_log_std(self.initial_log_std())
        if self.ent_coef is not None:
            self.saved_ent_coef = float(self.model.ent_coef)
            self.model.ent_coef = self.ent_coef
            if self.verbose >= 1:
                print(
                    f"Entropy coefficient {self.saved_ent_coef} -> {self.ent_coef} for {self.warmup_timesteps} frames"
                )

    def _reset_log_std(self, value: float) -> None:
        parameter = self.model.policy.log_std
        with th.no_grad():
            parameter.fill_(value)
        # Adam's moments of the meta-trained log_std would pull the reset value back towards it; MAML's policy
        # optimiser is never stepped, so clearing it changes nothing there.
        optimizer = getattr(self.model.policy, "optimizer", None)
        if optimizer is not None:
            optimizer.state.pop(parameter, None)
        self.logger.record("exploration/log_std", value)
        if self.verbose >= 1:
            print(f"Policy log_std reset to {value}")

    def _on_rollout_start(self) -> None:
        # Rollouts start after the previous update, so the update of the last rollout begun within the warm-up has
        # run with the raised coefficient when this restores the model's own.
        if self.saved_ent_coef is None:
            return
        assert self.warmup_timesteps is not None, "ent_coef comes with warmup_timesteps"
        if self.model.num_timesteps - self._start >= self.warmup_timesteps:
            self._restore_ent_coef()

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        # A training shorter than the warm-up leaves the model with its own coefficient all the same.
        if self.saved_ent_coef is not None:
            self._restore_ent_coef()

    def _restore_ent_coef(self) -> None:
        assert self.saved_ent_coef is not None
        self.model.ent_coef = self.saved_ent_coef
        if self.verbose >= 1:
            print(f"Entropy coefficient restored to {self.saved_ent_coef}")
        self.saved_ent_coef = None
