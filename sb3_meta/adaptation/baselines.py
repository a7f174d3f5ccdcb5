"""
The baselines of the consistency metrics (paper section 3.2): the same algorithm and hyper-parameters as the adapted
model, freshly initialised and trained from scratch with the same budget.
"""

from __future__ import annotations

import io
from typing import Any

from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.adaptation.adapt import adapt_ood
from sb3_meta.adaptation.adaptable import Adaptable
from sb3_meta.adaptation.result import AdaptationResult

#: The adaptation mode that trains each baseline: on the single test task, or meta-learning on the test split.
BASELINE_MODES = {"expert": "gradient", "scratch": "cmt"}


def untrained_copy(model: Any, seed: int | None = None) -> Any:
    """
    A freshly initialised model of the same algorithm and hyper-parameters as ``model`` (meta-trained or not), as
    ``load`` would rebuild it, with new weights instead of the saved ones and no env (``adapt_ood`` sets it).

    :param model: the model whose algorithm and hyper-parameters to copy
    :param seed: seed of the new weights (``None``: the model's seed)
    """
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    data, _, _ = load_from_zip_file(buffer, device=model.device)
    assert data is not None, "a saved model always has data"
    fresh = type(model)(policy=data["policy_class"], env=None, device=model.device, _init_setup_model=False)
    fresh.__dict__.update(data)
    if seed is not None:
        fresh.seed = seed
    fresh.reset_training_state()
    fresh._setup_model()
    return fresh


def train_baseline(
    kind: str, untrained: Adaptable, test_env: VecEnv, total_timesteps: int, **kwargs: Any
) -> AdaptationResult:
    """
    Train a baseline: ``adapt_ood`` of a freshly initialised model in the baseline's mode (``BASELINE_MODES``).

    :param kind: ``"expert"`` (single-task) or ``"scratch"`` (multi-task)
    :param untrained: the freshly initialised model, trained in place
    :param test_env: envs pinned to the test task (``"expert"``), or drawing tasks from the test split (``"scratch"``)
    :param total_timesteps: the same budget as the adaptation's
    :param kwargs: ``adapt_ood``'s other arguments (``eval_freq``, ``n_eval_trials``, ``seed``...)
    """
    if kind not in BASELINE_MODES:
        raise ValueError(f"Unknown baseline {kind!r}; accepted: {', '.join(BASELINE_MODES)}")
    return adapt_ood(untrained, test_env, BASELINE_MODES[kind], total_timesteps, **kwargs)


def expert_baseline(model: Any, test_env: VecEnv, total_timesteps: int, **kwargs: Any) -> AdaptationResult:
    """
    The single-task baseline: an untrained copy of ``model`` trained from scratch on the single test task.

    :param model: the adapted model (its algorithm and hyper-parameters are copied, not its weights)
    :param test_env: envs pinned to the test task
    :param total_timesteps: the same budget as the adaptation's
    :param kwargs: ``adapt_ood``'s other arguments (``eval_freq``, ``n_eval_trials``, ``seed``...)
    """
    return train_baseline("expert", untrained_copy(model, kwargs.get("seed")), test_env, total_timesteps, **kwargs)


def scratch_baseline(model: Any, test_env: VecEnv, total_timesteps: int, **kwargs: Any) -> AdaptationResult:
    """
    The multi-task baseline: an untrained copy of ``model`` meta-trained from scratch on the test split.

    :param model: the adapted model (its algorithm and hyper-parameters are copied, not its weights)
    :param test_env: envs drawing tasks from the test split
    :param total_timesteps: the same budget as the continued meta-training's
    :param kwargs: ``adapt_ood``'s other arguments (``eval_freq``, ``n_eval_trials``, ``seed``...)
    """
    return train_baseline("scratch", untrained_copy(model, kwargs.get("seed")), test_env, total_timesteps, **kwargs)


def init_return(baseline: AdaptationResult) -> float:
    """``R_init``: the evaluation return of the untrained policy, the first point of a baseline's curve (frame 0)."""
    return baseline.curve.returns[0]
