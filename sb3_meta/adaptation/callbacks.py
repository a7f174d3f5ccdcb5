"""
Callbacks that evaluate a meta-RL model while it trains: the adapter that records an adaptation's learning curve,
and the meta-training callback that keeps the best checkpoint (the paper adapts the best model, appendix A).

Both evaluate through the algorithm's ``evaluate_return`` (``MetaAlgorithmMixin``) on an env of their own, with the
weights frozen for the evaluation: no update runs inside it, and training resumes where it was.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv


class _EvaluationCallback(BaseCallback):
    """
    Evaluate at the start, every ``eval_freq`` frames and at the end of training; subclasses use the results.

    Evaluations happen when a rollout starts: the weights change only between rollouts, so an evaluation inside one
    would repeat the last. A curve point is therefore at the first rollout boundary ``eval_freq`` frames or more after
    the previous point.
    """

    def __init__(self, eval_env: VecEnv, eval_freq: int, n_eval_trials: int, meta_test: bool, verbose: int) -> None:
        super().__init__(verbose)
        if eval_freq < 1:
            raise ValueError(f"eval_freq must be a positive number of frames, got {eval_freq!r}")
        if n_eval_trials < 1:
            raise ValueError(f"n_eval_trials must be a positive integer, got {n_eval_trials!r}")
        self.eval_env, self.eval_freq, self.n_eval_trials, self.meta_test = (
            eval_env,
            eval_freq,
            n_eval_trials,
            meta_test,
        )
        self.frames: list[int] = []
        self.returns: list[float] = []
        self.episode_returns: list[list[float]] = []
        self._start = 0

    def _on_training_start(self) -> None:
        self._start = self.num_timesteps
        self._evaluate()

    def _on_rollout_start(self) -> None:
        # num_timesteps is refreshed on steps only; a rollout starts after the last step of the previous one.
        self.num_timesteps = self.model.num_timesteps
        if self.num_timesteps - self._start - self.frames[-1] >= self.eval_freq:
            self._evaluate()

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.num_timesteps = self.model.num_timesteps
        if self.num_timesteps - self._start > self.frames[-1]:
            self._evaluate()

    def _evaluate(self) -> None:
        # Every sb3-meta algorithm has evaluate_return (MetaAlgorithmMixin).
        evaluate = self.model.evaluate_return  # type: ignore[attr-defined]
        value, per_episode = evaluate(self.eval_env, self.n_eval_trials, meta_test=self.meta_test)
        self.frames.append(self.num_timesteps - self._start)
        self.returns.append(float(value))
        self.episode_returns.append([float(item) for item in per_episode])
        self.logger.record("eval/mean_return", float(value))
        for index, item in enumerate(per_episode):
            self.logger.record(f"eval/episode_{index}_return", float(item))
        if self.verbose >= 1:
            print(f"Eval at {self.frames[-1]} frames: return {value:.2f}")
        self._on_evaluation(float(value))

    def _on_evaluation(self, value: float) -> None:
        """Called after each evaluation."""


class AdaptationCallback(_EvaluationCallback):
    """
    Record the learning curve of an adaptation: the evaluation return at frame 0 (before any update), every
    ``eval_freq`` frames, and at the end of the budget.

    :param eval_env: env of the test task(s) to evaluate on, apart from the training env
    :param eval_freq: frames between evaluations
    :param n_eval_trials: trials (episodes for MAML) per evaluation
    :param meta_test: evaluate with the algorithm's meta-test procedure on each evaluation task (MAML's inner steps;
        context-based methods adapt in context either way); ``False`` evaluates the current policy as it is
    :param verbose: 1 prints each evaluation
    """

    def __init__(
        self, eval_env: VecEnv, eval_freq: int, n_eval_trials: int = 10, meta_test: bool = True, verbose: int = 0
    ) -> None:
        super().__init__(eval_env, eval_freq, n_eval_trials, meta_test, verbose)


class BestModelCallback(_EvaluationCallback):
    """
    During meta-training, evaluate every ``eval_freq`` frames and keep the checkpoint with the highest return as
    ``best_model.zip`` in ``save_path``, and the evaluations in ``evaluations.npz`` (rl-zoo's layout: ``timesteps``,
    ``results``). Both are written atomically, so an interrupted run never leaves a broken file.

    :param eval_env: env of the meta-training tasks to evaluate on, apart from the training env
    :param eval_freq: frames between evaluations
    :param save_path: folder of ``best_model.zip`` and ``evaluations.npz``
    :param n_eval_trials: trials (episodes for MAML) per evaluation
    :param verbose: 1 prints each evaluation and each new best model
    """

    def __init__(
        self, eval_env: VecEnv, eval_freq: int, save_path: str | pathlib.Path, n_eval_trials: int = 10, verbose: int = 0
    ) -> None:
        super().__init__(eval_env, eval_freq, n_eval_trials, True, verbose)
        self.save_path = pathlib.Path(save_path)
        self.best_return = -np.inf

    def _on_evaluation(self, value: float) -> None:
        self.save_path.mkdir(parents=True, exist_ok=True)
        timesteps = np.array(self.frames) + self._start
        temporary = self.save_path / ".evaluations.tmp.npz"
        np.savez(temporary, timesteps=timesteps, results=np.array(self.returns)[:, None])
        os.replace(temporary, self.save_path / "evaluations.npz")
        if value > self.best_return:
            self.best_return = value
            temporary = self.save_path / ".best_model.tmp.zip"
            self.model.save(temporary)
            os.replace(temporary, self.save_path / "best_model.zip")
            if self.verbose >= 1:
                print(f"New best model: return {value:.2f}")
