"""ExplorationReset (the log-std reset, the entropy warm-up and its restore) and NoveltyBonus, with bad values."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_meta import MAML, RL2, VariBAD
from sb3_meta.adaptation.exploration import ExplorationReset, NoveltyBonus
from sb3_meta.envs import describe_meta_vec_env, make_meta_vec_env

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


class ActionNetProbe(BaseCallback):
    """The action layer's weight and bias, and whether Adam held moments of it, when training starts."""

    def _on_training_start(self) -> None:
        layer = self.model.policy.action_net
        self.weight, self.bias = layer.weight.detach().clone(), layer.bias.detach().clone()
        self.log_std = self.model.policy.log_std.detach().clone()
        self.moments = any(self.model.policy.optimizer.state.get(p) for p in layer.parameters())

    def _on_step(self) -> bool:
        return True


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_action_net_reset_reinitialises_the_action_layer_as_the_policy_does(algorithm):
    model = small_model(algorithm)
    if algorithm != "maml":
        model.learn(ROLLOUT)  # Adam now has moments of the action layer
    with th.no_grad():
        model.policy.action_net.weight.fill_(3.0), model.policy.action_net.bias.fill_(3.0)
    log_std = model.policy.log_std.detach().clone()
    probe = ActionNetProbe()
    gradient_adaptation(model, algorithm, [ExplorationReset(log_std=None, action_net=True), probe], ROLLOUT)
    if algorithm == "maml":
        # pytorch-maml-rl's initialisation: Xavier-uniform weights within sqrt(6 / (fan_in + fan_out)), zero bias.
        bound = math.sqrt(6 / sum(probe.weight.shape))
        assert probe.weight.abs().max() <= bound and probe.weight.std() > bound / 4 and not probe.bias.any()
    else:
        # SB3's orthogonal initialisation with gain 0.01: orthonormal rows scaled by 0.01, zero bias.
        gram = probe.weight @ probe.weight.T
        th.testing.assert_close(gram, 1e-4 * th.eye(gram.shape[0]), atol=1e-7, rtol=0)
        assert not probe.bias.any() and not probe.moments
    # The log-std was left alone (log_std=None); a model without the option keeps its action layer.
    th.testing.assert_close(probe.log_std, log_std, atol=0, rtol=0)
    model, probe = small_model(algorithm), ActionNetProbe()
    with th.no_grad():
        model.policy.action_net.weight.fill_(3.0)
    gradient_adaptation(model, algorithm, [probe], ROLLOUT)
    assert (probe.weight == 3.0).all()


def test_action_net_reset_is_seeded_by_the_adaptation():
    weights = []
    for _ in range(2):
        probe = ActionNetProbe()
        gradient_adaptation(small_model("rl2"), "rl2", [ExplorationReset(action_net=True), probe], ROLLOUT)
        weights.append(probe.weight)
    th.testing.assert_close(weights[0], weights[1], atol=0, rtol=0)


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
        ({"action_net": 1}, "action_net must be True or False, got 1"),
    ],
)
def test_bad_values_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        ExplorationReset(**kwargs)


def walk_right(env, steps: int, seed: int = 0) -> list[dict]:
    """Step ``env`` with actions drifting right (as a policy meta-trained on the right quarter); the step infos."""
    rng, infos = np.random.default_rng(seed), []
    env.reset()
    for _ in range(steps):
        actions = np.array([0.5, 0.0]) + 0.3 * rng.standard_normal((env.num_envs, 2))
        infos.extend(env.step(actions.astype(np.float32))[3])
    return infos


@pytest.mark.parametrize("trials", [False, True])
def test_novelty_bonus_rewards_what_the_policy_has_not_seen(trials):
    kwargs = {"episodes_per_trial": 2} if trials else {}
    env = NoveltyBonus(make_meta_vec_env(NAV, n_envs=4, seed=0, task=[-1.0, 0.0], **kwargs), coef=0.5)
    plain = make_meta_vec_env(NAV, n_envs=4, seed=0, task=[-1.0, 0.0], **kwargs)
    # In a trial env only the position is embedded, not the previous action, reward and done flag.
    assert env.state_slice == slice(0, 2) and env.observation_space == plain.observation_space
    assert env.reset().tolist() == plain.reset().tolist()
    actions = np.full((4, 2), 0.5, dtype=np.float32)
    (obs, rewards, _, infos), (plain_obs, plain_rewards, _, _) = env.step(actions), plain.step(actions)
    # The policy's input is the env's (the trial's previous reward is the task's); the reward gets the bonus.
    np.testing.assert_array_equal(obs, plain_obs)
    bonus = np.array([info["novelty_bonus"] for info in infos])
    assert np.all(bonus > 0) and [info["extrinsic_reward"] for info in infos] == plain_rewards.tolist()
    np.testing.assert_allclose(rewards, plain_rewards + bonus, rtol=1e-6)
    infos = walk_right(env, 300)
    early = np.mean([info["novelty_bonus"] for info in infos[:40]])
    late = np.mean([info["novelty_bonus"] for info in infos[-200:]])
    assert late < early / 5  # the places it keeps visiting earn less and less
    # The left of the plane, never visited, is predicted several times worse than the right, visited all along.
    left, right = env.novelty([[-0.8, 0.0], [-0.6, 0.4], [-0.6, -0.4]]), env.novelty([[0.8, 0.0], [0.6, 0.1], [0.4, 0]])
    assert left.min() > 2 * right.max()


def test_novelty_bonus_embeds_the_terminal_observation_and_is_seeded():
    env = NoveltyBonus(make_meta_vec_env(NAV, n_envs=2, seed=0, task=[-1.0, 0.0], episodes_per_trial=1))
    observations = np.zeros((2, 6))
    terminal = np.array([0.3, -0.2, 0.0, 0.0, 0.0, 1.0])
    reached = env.reached_states(observations, np.array([True, False]), [{"terminal_observation": terminal}, {}])
    np.testing.assert_array_equal(reached, [[0.3, -0.2], [0.0, 0.0]])
    inner = {"inner_terminal_observation": terminal}
    np.testing.assert_array_equal(
        env.reached_states(observations, np.array([False, False]), [{}, inner])[1], [0.3, -0.2]
    )
    bonuses = [
        [
            info["novelty_bonus"]
            for info in walk_right(NoveltyBonus(make_meta_vec_env(NAV, n_envs=2, seed=0), seed=s), 5)
        ]
        for s in (3, 3, 4)
    ]
    assert bonuses[0] == bonuses[1] != bonuses[2]


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_gradient_adaptation_trains_on_the_bonus_and_evaluates_the_task(algorithm):
    model = small_model(algorithm)
    n_envs = SMALL["maml"][2]["fast_batch_size"] if algorithm == "maml" else 4
    trials = {} if algorithm == "maml" else {"episodes_per_trial": 1}
    env = NoveltyBonus(make_meta_vec_env(NAV, n_envs=n_envs, seed=0, task=[-1.0, 0.0], **trials))
    assert describe_meta_vec_env(env) == describe_meta_vec_env(env.venv)
    seen = Seen()
    result = model.adapt_ood(env, "gradient", 2 * ROLLOUT, eval_freq=ROLLOUT, n_eval_trials=2, callback=seen, seed=0)
    assert seen.bonuses and all(bonus > 0 for bonus in seen.bonuses)
    # Sparse navigation from the origin to a goal 1 away: the evaluations (without the wrapper) see no reward.
    assert all(value == 0 for value in result.curve.returns)


class Seen(BaseCallback):
    """The bonuses of the training steps (MAML's and the PPO loops' ``infos``)."""

    def __init__(self) -> None:
        super().__init__()
        self.bonuses: list[float] = []

    def _on_step(self) -> bool:
        self.bonuses.extend(info["novelty_bonus"] for info in self.locals["infos"])
        return True


def test_maml_refuses_a_wrapped_env_of_another_size():
    model = small_model("maml")
    env = NoveltyBonus(make_meta_vec_env(NAV, n_envs=4, seed=0, task=[-1.0, 0.0]))
    with pytest.raises(ValueError, match=r"fast_batch_size=2 envs .* drop the NoveltyBonus wrapping these 4: wrap 2"):
        model.adapt_ood(env, "gradient", ROLLOUT, seed=0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"coef": 0}, "coef must be a positive number, got 0"),
        ({"coef": float("nan")}, "coef must be a positive number, got nan"),
        ({"hidden_size": 0}, "hidden_size must be a positive integer, got 0"),
        ({"embedding_size": 2.5}, "embedding_size must be a positive integer, got 2.5"),
        ({"learning_rate": -1.0}, "learning_rate must be a positive number, got -1.0"),
    ],
)
def test_novelty_bonus_refuses_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        NoveltyBonus(make_meta_vec_env(NAV, n_envs=2, seed=0), **kwargs)
