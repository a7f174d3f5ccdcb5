"""ExplorationReset: the log-std reset on each algorithm, the entropy warm-up and its restore, bad values."""

from __future__ import annotations

import re

import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_meta import MAML, RL2, VariBAD
from sb3_meta.adaptation.exploration import ExplorationReset
from sb3_meta.envs import make_meta_vec_env

NAV = "sb3_meta/SparsePointNav-v0"
TRIAL_KWARGS = dict(n_steps=100, batch_size=200, n_epochs=1)
SMALL = {
    "rl2": (RL2, "MlpRL2Policy", {**TRIAL_KWARGS, "policy_kwargs": dict(net_arch=[16], hidden_size=16)}),
    "varibad": (
        VariBAD,
        "MlpVariBADPolicy",
        {
            **TRIAL_KWARGS,
            "vae_batch_trials": 2,
            "vae_updates": 1,
            "vae_precollect_frames": 0,
            "policy_kwargs": dict(net_arch=[16], vae_kwargs=dict(encoder_hidden_size=8)),
        },
    ),
    "maml": (MAML, "MlpPolicy", {"meta_batch_size": 2, "fast_batch_size": 2}),
}
#: Frames of one rollout of the small PPO models: 100 steps of 4 envs.
ROLLOUT = 400


def nav_env(algorithm: str, **kwargs):
    trials = {} if algorithm == "maml" else {"episodes_per_trial": 1}
    return make_meta_vec_env(NAV, n_envs=4, seed=0, **trials, **kwargs)


def small_model(algorithm: str, log_std_init: float | None = None):
    cls, policy, kwargs = SMALL[algorithm]
    kwargs = dict(kwargs)
    if log_std_init is not None:
        kwargs["policy_kwargs"] = {**kwargs.get("policy_kwargs", {}), "log_std_init": log_std_init}
    model = cls(policy, nav_env(algorithm, split="right"), seed=0, **kwargs)
    # What meta-training does to the action noise: shrink it well below its initial value.
    with th.no_grad():
        model.policy.log_std.fill_(-2.0)
    return model


class Probe(BaseCallback):
    """Records the policy's log-std when training starts and the entropy coefficient at each rollout's end."""

    def __init__(self) -> None:
        super().__init__()
        self.log_std_at_start: th.Tensor | None = None
        self.optimizer_state_at_start: bool | None = None
        self.ent_coefs: list[float | None] = []

    def _on_training_start(self) -> None:
        self.log_std_at_start = self.model.policy.log_std.detach().clone()
        optimizer = self.model.policy.optimizer
        self.optimizer_state_at_start = bool(optimizer.state.get(self.model.policy.log_std))

    def _on_rollout_end(self) -> None:
        # The update of this rollout runs next, with this coefficient (MAML has none).
        self.ent_coefs.append(getattr(self.model, "ent_coef", None))

    def _on_step(self) -> bool:
        return True


def gradient_adaptation(model, algorithm: str, callbacks: list[BaseCallback], budget: int) -> None:
    model.adapt_ood(
        nav_env(algorithm, task=[-1.0, 0.0]),
        "gradient",
        budget,
        eval_freq=budget,
        n_eval_trials=1,
        callback=callbacks,
        seed=0,
    )


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
@pytest.mark.parametrize("log_std_init", [None, -0.5])
def test_reset_sets_log_std_to_the_policys_initial_value(algorithm, log_std_init):
    model = small_model(algorithm, log_std_init)
    probe = Probe()
    gradient_adaptation(model, algorithm, [ExplorationReset(), probe], ROLLOUT)
    expected = 0.0 if log_std_init is None else log_std_init  # SB3's default log_std_init is 0
    assert probe.log_std_at_start is not None
    th.testing.assert_close(probe.log_std_at_start, th.full_like(probe.log_std_at_start, expected))


@pytest.mark.parametrize("algorithm", ["rl2", "maml"])
def test_reset_to_a_given_value_and_without_it_the_log_std_stays(algorithm):
    model = small_model(algorithm)
    probe = Probe()
    gradient_adaptation(model, algorithm, [ExplorationReset(log_std=0.5), probe], ROLLOUT)
    th.testing.assert_close(probe.log_std_at_start, th.full_like(probe.log_std_at_start, 0.5))
    model, probe = small_model(algorithm), Probe()
    gradient_adaptation(model, algorithm, [probe], ROLLOUT)
    th.testing.assert_close(probe.log_std_at_start, th.full_like(probe.log_std_at_start, -2.0))


def test_reset_clears_the_optimizers_moments_of_log_std():
    model = small_model("rl2")
    model.learn(ROLLOUT)  # one update: Adam now has moments of log_std
    assert model.policy.optimizer.state.get(model.policy.log_std)
    probe = Probe()
    gradient_adaptation(model, "rl2", [ExplorationReset(), probe], ROLLOUT)
    assert probe.optimizer_state_at_start is False


@pytest.mark.parametrize("algorithm", ["rl2", "varibad"])
def test_entropy_coefficient_raised_for_the_warm_up_and_restored_after(algorithm):
    model = small_model(algorithm)
    own = model.ent_coef
    probe = Probe()
    reset = ExplorationReset(ent_coef=0.1, warmup_timesteps=2 * ROLLOUT)
    gradient_adaptation(model, algorithm, [reset, probe], 4 * ROLLOUT)
    # The updates of the first two rollouts (frames 0 to 800) use the warm-up's coefficient, the others the model's.
    assert probe.ent_coefs == [0.1, 0.1, own, own]
    assert model.ent_coef == own and reset.saved_ent_coef is None


def test_training_shorter_than_the_warm_up_restores_the_coefficient_at_its_end():
    model = small_model("rl2")
    own = model.ent_coef
    probe = Probe()
    gradient_adaptation(model, "rl2", [ExplorationReset(ent_coef=0.1, warmup_timesteps=100 * ROLLOUT), probe], ROLLOUT)
    assert probe.ent_coefs == [0.1]
    assert model.ent_coef == own


def test_warm_up_counts_from_the_start_of_its_training_not_frame_0():
    # As when a later phase of an adaptation (the gradient phase after a switch) passes the callback on.
    model = small_model("rl2")
    model.learn(2 * ROLLOUT)
    own = model.ent_coef
    probe = Probe()
    reset = ExplorationReset(ent_coef=0.1, warmup_timesteps=ROLLOUT)
    model.learn(2 * ROLLOUT, callback=[reset, probe], reset_num_timesteps=False)
    assert probe.ent_coefs == [0.1, own]
    th.testing.assert_close(probe.log_std_at_start, th.zeros_like(probe.log_std_at_start))


def test_maml_refuses_an_entropy_coefficient():
    model = small_model("maml")
    with pytest.raises(ValueError, match=r"MAML has no entropy coefficient.*ent_coef=None"):
        gradient_adaptation(model, "maml", [ExplorationReset(ent_coef=0.1, warmup_timesteps=ROLLOUT)], ROLLOUT)
    th.testing.assert_close(model.policy.log_std.detach(), th.full((2,), -2.0))  # refused before any change


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"log_std": "max"}, "log_std must be 'initial', a finite number or None, got 'max'"),
        ({"log_std": True}, "log_std must be 'initial', a finite number or None, got True"),
        ({"log_std": float("nan")}, "log_std must be 'initial', a finite number or None, got nan"),
        ({"ent_coef": -0.1, "warmup_timesteps": 10}, "ent_coef must be a non-negative number or None, got -0.1"),
        ({"ent_coef": 0.1}, "ent_coef needs warmup_timesteps, a positive number of frames, got None"),
        (
            {"ent_coef": 0.1, "warmup_timesteps": 0},
            "ent_coef needs warmup_timesteps, a positive number of frames, got 0",
        ),
        ({"warmup_timesteps": 10}, "warmup_timesteps=10 without ent_coef"),
        ({"log_std": None}, "would change nothing"),
    ],
)
def test_bad_values_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        ExplorationReset(**kwargs)
