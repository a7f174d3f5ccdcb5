"""RL² (Duan et al. 2016; Wang et al. 2016): a recurrent policy trained by PPO on trials, adapting in context."""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_meta.common.meta_algorithm import MetaAlgorithmMixin
from sb3_meta.common.trial_ppo import TrialRecurrentPPO
from sb3_meta.rl2.policies import MlpRL2Policy, RL2Policy

SelfRL2 = TypeVar("SelfRL2", bound="RL2")


class RL2(MetaAlgorithmMixin, TrialRecurrentPPO):
    """
    RL²: the recurrent state of the policy carries what it learnt about the task across the episodes of a trial and
    is reset only when a new task is drawn; the RL loss over whole trials trains the recurrent net. ``adapt_ood``
    (``MetaAlgorithmMixin``) adapts a trained model in context, by gradient or by continued meta-training.

    Defaults are the RL² settings of the VariBAD reference code for the point robot (DESIGN.md section 4): 16 envs of
    600 steps per update, 2 epochs of 8 minibatches (``batch_size=1200``), clip 0.1, lr 7e-4, gamma 0.99, GAE lambda
    0.9, entropy coefficient 1e-3, reward normalisation. For MuJoCo the reference uses ``n_steps=800``, 4 minibatches
    and ``gamma=0.97``.

    :param policy: ``"MlpRL2Policy"`` or a ``RecurrentTrialPolicy`` class
    :param env: an env id of the suite (built by ``make_meta_vec_env`` with ``episodes_per_trial``, ``n_envs``,
        ``seed`` and ``env_kwargs``), a trial env, or a gymnasium meta-env (wrapped in trials); ``None`` when loading
    :param learning_rate: learning rate, constant or a schedule of the remaining progress
    :param n_steps: steps per env per update
    :param batch_size: steps per minibatch; a minibatch holds whole sequences totalling about that many
    :param n_epochs: epochs per update
    :param gamma: discount factor
    :param gae_lambda: GAE lambda
    :param clip_range: PPO clipping parameter, constant or a schedule
    :param clip_range_vf: value clipping parameter (``None``: no value clipping)
    :param normalize_advantage: normalise advantages per minibatch
    :param ent_coef: entropy coefficient
    :param vf_coef: value loss coefficient
    :param max_grad_norm: maximum gradient norm
    :param target_kl: stop an update early past this approximate KL (``None``: no limit)
    :param normalize_reward: scale the rewards of the RL loss by the running deviation of the discounted return
    :param value_loss: ``"mse"`` or ``"huber"`` (the reference code's, with its clipped value loss: ``clip_range_vf``)
    :param sequence_length: cut sequences for backpropagation through time at most this long; ``None``: whole trial
        segments of the rollout, as the reference code
    :param episodes_per_trial: inner episodes per trial for an env id (default 3 for navigation, 2 for MuJoCo) or an
        env without trials; must match a trial env's if given
    :param n_envs: envs built from an env id
    :param env_kwargs: keyword arguments of ``make_meta_vec_env`` for an env id (``split``, ``task``...)
    :param stats_window_size: trials averaged in the rollout logs
    :param tensorboard_log: tensorboard log folder (``None``: none)
    :param policy_kwargs: keyword arguments of the policy (``rnn_type="gru"`` for the reference cell, see
        ``RL2Policy``)
    :param verbose: 0 silent, 1 info, 2 debug
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: build the networks at once
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpRL2Policy": MlpRL2Policy}
    policy: RL2Policy

    def __init__(
        self,
        policy: str | type[RL2Policy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 7e-4,
        n_steps: int = 600,
        batch_size: int | None = 1200,
        n_epochs: int = 2,
        gamma: float = 0.99,
        gae_lambda: float = 0.9,
        clip_range: float | Schedule = 0.1,
        clip_range_vf: float | Schedule | None = None,
        normalize_advantage: bool = True,
        ent_coef: float = 1e-3,
        vf_coef: float = 0.5,
        max_grad_norm: float = 0.5,
        target_kl: float | None = None,
        normalize_reward: bool = True,
        value_loss: str = "mse",
        sequence_length: int | None = None,
        episodes_per_trial: int | None = None,
        n_envs: int = 16,
        env_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            clip_range_vf=clip_range_vf,
            normalize_advantage=normalize_advantage,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            target_kl=target_kl,
            normalize_reward=normalize_reward,
            value_loss=value_loss,
            sequence_length=sequence_length,
            episodes_per_trial=episodes_per_trial,
            n_envs=n_envs,
            env_kwargs=env_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    def learn(
        self: SelfRL2,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "RL2",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfRL2:
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)


__all__ = ["RL2", "RL2Policy"]
