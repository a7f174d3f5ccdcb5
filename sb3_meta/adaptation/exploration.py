"""
Exploration given back to a meta-trained policy for gradient adaptation: ``ExplorationReset`` (action noise,
entropy, the action layer) and ``NoveltyBonus`` (a random-network-distillation bonus).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from sb3_meta.envs.vec_env import runs_trials
from sb3_meta.envs.wrappers import TrialObsLayout, flat_box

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
    :param action_net: re-initialise the policy's action layer (``policy.action_net``) as the policy initialises it:
        RL²'s and VariBAD's by their ``init`` scheme (``reset_action_net``); otherwise with ``ortho_init`` (the
        default) its ``init_weights`` at gain 0.01 (SB3's orthogonal initialisation; MAML's policy: Xavier weights and
        zero biases), else torch's default; the optimiser's moments of it are cleared
    :param verbose: 1 prints the reset and the restore
    """

    def __init__(
        self,
        log_std: float | str | None = INITIAL_LOG_STD,
        ent_coef: float | None = None,
        warmup_timesteps: int | None = None,
        action_net: bool = False,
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
        if not isinstance(action_net, bool):
            raise ValueError(f"action_net must be True or False, got {action_net!r}")
        if log_std is None and ent_coef is None and not action_net:
            raise ValueError(
                "ExplorationReset with log_std=None, ent_coef=None and action_net=False would change nothing"
            )
        self.log_std = log_std
        self.action_net = action_net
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
        if self.action_net and not isinstance(getattr(self.model.policy, "action_net", None), th.nn.Linear):
            raise ValueError(
                f"action_net reset needs a policy whose action layer is a Linear action_net (SB3's actor-critic "
                f"policies), got {type(self.model.policy).__name__}; pass action_net=False"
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
        if self.action_net:
            self._reset_action_net()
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

    def _reset_action_net(self) -> None:
        policy = self.model.policy
        layer = policy.action_net
        with th.no_grad():
            if hasattr(policy, "reset_action_net"):
                policy.reset_action_net()  # RL²'s and VariBAD's: by the policy's own initialisation scheme
            elif policy.ortho_init:
                # As ActorCriticPolicy._build: the policy's init_weights (MAML's overrides it), gain 0.01 here.
                policy.init_weights(layer, gain=0.01)
            else:
                layer.reset_parameters()
        optimizer = getattr(policy, "optimizer", None)
        if optimizer is not None:
            for parameter in layer.parameters():
                optimizer.state.pop(parameter, None)
        if self.verbose >= 1:
            print("Policy action_net re-initialised")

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


class NoveltyBonus(VecEnvWrapper):
    """
    Add an exploration bonus to the rewards of a VecEnv: random network distillation (RND, Burda et al. 2019). A fixed
    random network embeds each observation reached; a predictor network, trained online on every step's observations,
    learns to match it. A step's bonus is the predictor's squared error on the observation it reached (before the
    predictor learns from it), over the running standard deviation of those errors, times ``coef``: places visited
    often are predicted well and earn little, new ones more.

    - The observations are standardised by their running mean and standard deviation (clipped to +-5) before both
      networks, as RND does.
    - A trial env (RL², VariBAD) is read through its layout: only the env's own observation is embedded, not the
      previous action, reward and done flag that the trial appends, and the policy's input keeps the task's reward;
      the bonus goes only into the reward the algorithm trains on.
    - At the end of an episode the observation reached is the terminal one (``info["terminal_observation"]``, or
      ``info["inner_terminal_observation"]`` at the end of an inner episode of a trial), not the next reset's.
    - Each step's ``info`` records ``"extrinsic_reward"`` (the task's) and ``"novelty_bonus"``.

    For gradient adaptation: ``model.adapt_ood(NoveltyBonus(test_env), mode="gradient", ...)``. The evaluations of
    ``adapt_ood`` run on envs made from the test env's description, without the wrapper, so the adaptation curve is the
    task's return alone. MAML collects each inner step on ``fast_batch_size`` envs: wrap that many.

    :param venv: the env whose rewards get the bonus
    :param coef: weight of the bonus, in reward units per standard deviation of the predictor's error
    :param hidden_size: width of the two hidden layers of both networks
    :param embedding_size: size of the random embedding
    :param learning_rate: Adam's learning rate for the predictor
    :param seed: seed of both networks' initial weights
    """

    def __init__(
        self,
        venv: VecEnv,
        coef: float = 0.1,
        hidden_size: int = 64,
        embedding_size: int = 32,
        learning_rate: float = 1e-3,
        seed: int = 0,
    ) -> None:
        if not (_is_number(coef) and 0 < coef < math.inf):
            raise ValueError(f"coef must be a positive number, got {coef!r}")
        for name, value in (("hidden_size", hidden_size), ("embedding_size", embedding_size)):
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not (_is_number(learning_rate) and 0 < learning_rate < math.inf):
            raise ValueError(f"learning_rate must be a positive number, got {learning_rate!r}")
        super().__init__(venv)
        observation_size = flat_box(venv.observation_space, "observation").shape[0]
        #: the part of an observation that is embedded: the env's own observation in a trial env, else all of it
        self.state_slice = (
            TrialObsLayout.from_spaces(venv.observation_space, venv.action_space).obs
            if runs_trials(venv)
            else slice(0, observation_size)
        )
        state_size = len(range(observation_size)[self.state_slice])
        self.coef = float(coef)
        with th.random.fork_rng(devices=[]):
            th.manual_seed(seed)
            self.target, self.predictor = (self._network(state_size, hidden_size, embedding_size) for _ in range(2))
        self.target.requires_grad_(False)
        self.optimizer = th.optim.Adam(self.predictor.parameters(), lr=learning_rate)
        self.obs_rms = RunningMeanStd(shape=(state_size,))
        self.error_rms = RunningMeanStd(shape=())

    @staticmethod
    def _network(input_size: int, hidden_size: int, output_size: int) -> th.nn.Module:
        return th.nn.Sequential(
            th.nn.Linear(input_size, hidden_size),
            th.nn.ReLU(),
            th.nn.Linear(hidden_size, hidden_size),
            th.nn.ReLU(),
            th.nn.Linear(hidden_size, output_size),
        )

    def reset(self) -> np.ndarray:
        return self.venv.reset()

    def reached_states(self, observations: np.ndarray, dones: np.ndarray, infos: list[dict]) -> np.ndarray:
        """:return: ``(n_envs, state_size)`` the states the step reached (terminal ones where an episode ended)"""
        reached = np.array(observations, dtype=np.float64)
        for index, info in enumerate(infos):
            ended = info.get("terminal_observation") if dones[index] else info.get("inner_terminal_observation")
            if ended is not None:
                reached[index] = ended
        return reached[:, self.state_slice]

    def _errors(self, states: np.ndarray) -> th.Tensor:
        normalised = np.clip((states - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + 1e-8), -5.0, 5.0)
        inputs = th.as_tensor(normalised, dtype=th.float32)
        return (self.predictor(inputs) - self.target(inputs)).pow(2).mean(dim=1)

    def novelty(self, states: np.ndarray) -> np.ndarray:
        """
        :param states: ``(n, state_size)`` states
        :return: ``(n,)`` the predictor's squared errors on them as they stand; nothing learns or updates
        """
        with th.no_grad():
            return self._errors(np.asarray(states, dtype=np.float64)).numpy().astype(np.float64)

    def bonus(self, states: np.ndarray) -> np.ndarray:
        """
        The bonus of reaching ``states`` (``(n, state_size)``), then one predictor update on them; updates the
        running statistics.
        """
        self.obs_rms.update(states)
        errors = self._errors(states)
        self.optimizer.zero_grad()
        errors.mean().backward()
        self.optimizer.step()
        values = errors.detach().numpy().astype(np.float64)
        self.error_rms.update(values)
        return self.coef * values / np.sqrt(self.error_rms.var + 1e-8)

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        bonus = self.bonus(self.reached_states(observations, dones, infos))
        for info, reward, value in zip(infos, rewards, bonus, strict=True):
            info["extrinsic_reward"], info["novelty_bonus"] = float(reward), float(value)
        return observations, (rewards + bonus).astype(rewards.dtype), dones, infos
