"""
Callbacks that evaluate a model while it trains: the adapter that records an adaptation's learning curve, and the
meta-training callback that keeps the best checkpoint (the paper adapts the best model, its appendix A).
"""

from __future__ import annotations

import os
import pathlib

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.adaptation.diagnostics import ActionSaturation, action_saturation
from sb3_meta.metrics import LearningCurve, within_noise

#: The default evaluation seed of a model of seed ``s`` is ``s + EVAL_SEED_OFFSET``: its tasks are not training's.
EVAL_SEED_OFFSET = 10_000
#: Trials of each measure of the actions' saturation (``AdaptationCallback(saturation=True)``).
SATURATION_TRIALS = 4


def default_eval_seed(model_seed: int | None) -> int:
    """
    :return: the evaluation seed of a curve given none: ``model_seed + EVAL_SEED_OFFSET``, so that a seeded run is
        repeatable, or a fresh one for an unseeded model (its curve still evaluates on one set of tasks)
    """
    if model_seed is not None:
        return int(model_seed) + EVAL_SEED_OFFSET
    return int(np.random.default_rng().integers(2**31))


class _EvaluationCallback(BaseCallback):
    """
    Evaluate at the start, every ``eval_freq`` frames and at the end of training; subclasses use the results.

    Evaluations happen when a rollout starts: the weights change only between rollouts, so an evaluation inside one
    would repeat the last. A curve point is therefore at the first rollout boundary ``eval_freq`` frames or more after
    the previous point.
    """

    def __init__(
        self,
        eval_env: VecEnv,
        eval_freq: int,
        n_eval_trials: int,
        meta_test: bool,
        verbose: int,
        eval_seed: int | None = None,
    ) -> None:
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
        self.eval_seed = None if eval_seed is None else int(eval_seed)
        self.frames: list[int] = []
        self.returns: list[float] = []
        self.stderrs: list[float] = []
        self.episode_returns: list[list[float]] = []
        #: the success rate of each evaluation, on envs that report success (``None`` entries on others)
        self.successes: list[float | None] = []
        self._start = 0

    @property
    def curve(self) -> LearningCurve:
        """The evaluations so far as a learning curve, with their standard errors."""
        return LearningCurve(self.frames, self.returns, self.stderrs)

    @property
    def success_curve(self) -> LearningCurve | None:
        """The success rate at each evaluation as a learning curve, or ``None`` if the env reports no success."""
        if not self.successes or any(success is None for success in self.successes):
            return None
        return LearningCurve(self.frames, self.successes)  # type: ignore[arg-type]

    def _on_training_start(self) -> None:
        self._start = self.num_timesteps
        if self.eval_seed is None:
            self.eval_seed = default_eval_seed(self.model.seed)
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
        assert self.eval_seed is not None, "set at training start"
        evaluation = evaluate(self.eval_env, self.n_eval_trials, meta_test=self.meta_test, seed=self.eval_seed)
        value, stderr = float(evaluation.value), float(evaluation.stderr)
        self.frames.append(self.num_timesteps - self._start)
        self.returns.append(value)
        self.stderrs.append(stderr)
        self.episode_returns.append([float(item) for item in evaluation.per_episode])
        self.successes.append(evaluation.success)
        self.logger.record("eval/mean_return", value)
        self.logger.record("eval/return_stderr", stderr)
        for index, item in enumerate(evaluation.per_episode):
            self.logger.record(f"eval/episode_{index}_return", float(item))
        if evaluation.success is not None:
            self.logger.record("eval/success_rate", evaluation.success)
        if self.verbose >= 1:
            success = "" if evaluation.success is None else f", success rate {evaluation.success:.2f}"
            print(f"Eval at {self.frames[-1]} frames: return {value:.2f} +/- {stderr:.2f}{success}")
        self._on_evaluation(value)

    def _on_evaluation(self, value: float) -> None:
        """Called after each evaluation."""


class AdaptationCallback(_EvaluationCallback):
    """
    Record the learning curve of an adaptation: the evaluation return at frame 0 (before any update), every
    ``eval_freq`` frames, and at the end of the budget; with ``saturation``, at each evaluation also how saturated the
    policy's actions are (``sb3_meta.adaptation.diagnostics.action_saturation``), which shows why a gradient
    adaptation's curve stays flat when its samples are clipped.

    :param eval_env: env of the test task(s) to evaluate on, apart from the training env
    :param eval_freq: frames between evaluations
    :param n_eval_trials: trials (episodes for MAML) per evaluation
    :param meta_test: evaluate with the algorithm's meta-test procedure on each evaluation task (MAML's inner steps;
        context-based methods adapt in context either way); ``False`` evaluates the current policy as it is
    :param verbose: 1 prints each evaluation
    :param eval_seed: seed of the evaluation tasks, start states and noise, the same at every evaluation (``None``:
        ``default_eval_seed`` of the model's seed); it reseeds ``eval_env`` at each evaluation
    :param saturation: measure the actions' saturation at each evaluation, on ``SATURATION_TRIALS`` trials of the
        evaluation tasks (``saturation`` holds the records; the logger's ``adaptation/clipped_fraction`` and
        ``adaptation/mean_margin``)
    """

    def __init__(
        self,
        eval_env: VecEnv,
        eval_freq: int,
        n_eval_trials: int = 10,
        meta_test: bool = True,
        verbose: int = 0,
        eval_seed: int | None = None,
        saturation: bool = False,
    ) -> None:
        super().__init__(eval_env, eval_freq, n_eval_trials, meta_test, verbose, eval_seed)
        self.measure_saturation = saturation
        #: at each evaluation, when measured: the expected fraction of clipped samples and the mean's margin
        self.saturation: list[ActionSaturation] = []

    def _on_evaluation(self, value: float) -> None:
        if not self.measure_saturation:
            return
        measured = action_saturation(
            self.model, self.eval_env, min(SATURATION_TRIALS, self.n_eval_trials), self.eval_seed
        )
        self.saturation.append(measured)
        self.logger.record("adaptation/clipped_fraction", measured.clipped_fraction)
        self.logger.record("adaptation/mean_margin", measured.mean_margin)


class BestModelCallback(_EvaluationCallback):
    """
    During meta-training, evaluate every ``eval_freq`` frames and keep the checkpoint with the highest return as
    ``best_model.zip`` in ``save_path``, and the evaluations in ``evaluations.npz`` (rl-zoo's layout: ``timesteps``,
    ``results``, ``successes`` on envs that report success, and sb3-meta's ``stderrs``). Both are written atomically,
    so an interrupted run never leaves a broken file.

    A meta-training whose best evaluation is its untrained start, or within the evaluation noise of it
    (``learnt_nothing``), meta-learnt nothing: what adapts from its checkpoint adapts an untrained model.

    :param eval_env: env of the meta-training tasks to evaluate on, apart from the training env
    :param eval_freq: frames between evaluations
    :param save_path: folder of ``best_model.zip`` and ``evaluations.npz``
    :param n_eval_trials: trials (episodes for MAML) per evaluation
    :param verbose: 1 prints each evaluation and each new best model
    :param eval_seed: seed of the evaluation tasks, start states and noise, the same at every evaluation (``None``:
        ``default_eval_seed`` of the model's seed); it reseeds ``eval_env`` at each evaluation
    """

    def __init__(
        self,
        eval_env: VecEnv,
        eval_freq: int,
        save_path: str | pathlib.Path,
        n_eval_trials: int = 10,
        verbose: int = 0,
        eval_seed: int | None = None,
    ) -> None:
        super().__init__(eval_env, eval_freq, n_eval_trials, True, verbose, eval_seed)
        self.save_path = pathlib.Path(save_path)
        self.best_return = -np.inf
        self.best_frame = 0

    @property
    def learnt_nothing(self) -> bool:
        """
        Whether the best evaluation is no better than the first (frame 0) beyond the evaluation noise
        (``sb3_meta.metrics.curves.within_noise``: the first evaluation's standard error, or a relative tolerance).
        """
        if not self.returns:
            raise RuntimeError("BestModelCallback has not evaluated yet")
        return within_noise(self.best_return - self.returns[0], self.returns[0], self.best_return, self.stderrs[0])

    def _on_evaluation(self, value: float) -> None:
        self.save_path.mkdir(parents=True, exist_ok=True)
        timesteps = np.array(self.frames) + self._start
        temporary = self.save_path / ".evaluations.tmp.npz"
        arrays = {"timesteps": timesteps, "results": np.array(self.returns)[:, None], "stderrs": np.array(self.stderrs)}
        if self.success_curve is not None:
            arrays["successes"] = np.array(self.successes)[:, None]
        np.savez(temporary, **arrays)
        os.replace(temporary, self.save_path / "evaluations.npz")
        if value > self.best_return:
            self.best_return, self.best_frame = value, self.frames[-1]
            temporary = self.save_path / ".best_model.tmp.zip"
            self.model.save(temporary)
            os.replace(temporary, self.save_path / "best_model.zip")
            if self.verbose >= 1:
                print(f"New best model: return {value:.2f}")
