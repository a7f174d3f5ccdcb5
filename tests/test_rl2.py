"""RL2: trial semantics of the recurrent state and of the advantages, SB3 API, logging and learning."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_meta.common import evaluate_meta
from sb3_meta.envs import make_meta_vec_env
from sb3_meta.rl2 import RL2

NAV = "sb3_meta/PointNav-v0"
TRIAL_STEPS = 200  # 2 episodes of 100 steps


def _model(rnn_type: str = "gru", n_steps: int = 450, seed: int = 0, **kwargs) -> RL2:
    env = make_meta_vec_env(NAV, n_envs=2, seed=seed, episodes_per_trial=2)
    return RL2(
        "MlpRL2Policy", env, n_steps=n_steps, batch_size=300, policy_kwargs=dict(rnn_type=rnn_type), seed=seed, **kwargs
    )


def _collect(model: RL2) -> None:
    """One rollout without a PPO update, so that the buffer holds what the current policy did."""
    model.train = lambda: None  # type: ignore[method-assign]
    model.learn(model.n_steps * model.n_envs)


def _replay_values(model: RL2, reset_at: np.ndarray) -> np.ndarray:
    """Values of the buffer's observations, stepping the policy one step at a time and zeroing the state at reset_at."""
    buffer = model.rollout_buffer
    state = model.policy.initial_state(model.n_envs)
    values = []
    with th.no_grad():
        for step in range(buffer.buffer_size):
            starts = th.as_tensor(reset_at[step], dtype=th.float32)
            _, value, _, state = model.policy(th.as_tensor(buffer.observations[step]), state, starts)
            values.append(value.flatten().numpy())
    return np.stack(values)


@pytest.mark.parametrize("rnn_type", ["lstm", "gru"])
def test_state_kept_at_inner_episode_ends_and_reset_at_trial_ends(rnn_type):
    model = _model(rnn_type)
    _collect(model)
    buffer = model.rollout_buffer
    steps = np.arange(buffer.buffer_size)
    # SB3 episode starts are the trial starts only, not the inner episode starts (done flag in the observation).
    assert np.array_equal(np.flatnonzero(buffer.episode_starts[:, 0]), [0, 200, 400])
    inner_starts = np.flatnonzero(buffer.observations[:, 0, -1])
    assert np.array_equal(inner_starts, [100, 300])  # a new trial's first observation has done 0
    # The state fed at each step is the state after the previous step: at an inner episode start it is carried over.
    hidden = buffer.states[0]  # (n_steps, num_layers, n_envs, hidden)
    assert np.abs(hidden[100]).max() > 1e-3 and np.abs(hidden[200]).max() > 1e-3
    # Values recorded during collection are those of a policy whose state is zeroed at trial starts only ...
    trial_starts = buffer.episode_starts.astype(bool)
    np.testing.assert_allclose(buffer.values, _replay_values(model, trial_starts), atol=1e-5)
    # ... and not those of one reset at every inner episode start too.
    every_episode = trial_starts | (steps[:, None] % 100 == 0)
    assert np.abs(buffer.values[100:200] - _replay_values(model, every_episode)[100:200]).max() > 1e-4


@pytest.mark.parametrize("rnn_type", ["lstm", "gru"])
@pytest.mark.parametrize("sequence_length", [None, 64])
def test_training_sequences_reproduce_collection(rnn_type, sequence_length):
    model = _model(rnn_type, sequence_length=sequence_length)
    _collect(model)
    lengths = []
    for batch in model.rollout_buffer.get(model.batch_size):
        # With autograd, as in training (the GRU's own training path), and without.
        for grad in (True, False):
            with th.set_grad_enabled(grad):
                values, log_prob, _ = model.policy.evaluate_actions(
                    batch.observations, batch.actions, batch.states, batch.episode_starts
                )
            # The sequence evaluation sees the same states as collection did: the PPO ratio starts at exactly 1.
            th.testing.assert_close(log_prob[batch.mask].detach(), batch.old_log_prob, atol=1e-4, rtol=1e-4)
            th.testing.assert_close(values.flatten()[batch.mask].detach(), batch.old_values, atol=1e-5, rtol=1e-4)
        lengths += batch.mask.view(batch.observations.shape[:2]).sum(dim=1).tolist()
    # Whole trial segments of the rollout: 0-199, 200-399, 400-449 per env, or pieces of at most 64 steps.
    assert sum(lengths) == 900 and max(lengths) == (200 if sequence_length is None else 64)
    if sequence_length is None:
        assert sorted(lengths) == [50, 50, 200, 200, 200, 200]


def test_advantages_run_over_the_whole_trial_without_time_limit_cuts():
    model = _model(gamma=1.0, gae_lambda=1.0, normalize_reward=False, bootstrap_time_limits=False)
    _collect(model)
    buffer = model.rollout_buffer
    # gamma = lambda = 1: the return of a step is the reward still to come in its trial, whatever the inner episodes.
    rewards = buffer.rewards[:TRIAL_STEPS]
    np.testing.assert_allclose(buffer.returns[:TRIAL_STEPS], np.cumsum(rewards[::-1], axis=0)[::-1], rtol=1e-4)
    assert buffer.returns[99, 0] < rewards[99, 0] - 1.0  # the inner episode end at step 99 is no terminal ...
    np.testing.assert_allclose(buffer.returns[199], rewards[199], rtol=1e-6)  # ... the trial end is


def test_predict_with_states():
    model = _model("lstm")  # an LSTM state is a pair
    obs = make_meta_vec_env(NAV, n_envs=2, seed=0, episodes_per_trial=2).reset()
    action, state = model.predict(obs, deterministic=True)
    assert action.shape == (2, 2) and len(state) == 2 and state[0].shape == (1, 2, 128)
    nonzero = tuple(np.ones_like(tensor) for tensor in state)
    reset_action, _ = model.predict(obs, state=nonzero, episode_start=np.ones(2, dtype=bool), deterministic=True)
    np.testing.assert_array_equal(reset_action, action)  # an episode start zeroes the state
    kept_action, _ = model.predict(obs, state=nonzero, episode_start=np.zeros(2, dtype=bool), deterministic=True)
    assert not np.allclose(kept_action, action)
    single_action, single_state = model.predict(obs[0], deterministic=True)
    assert single_action.shape == (2,) and single_state[0].shape == (1, 1, 128)
    np.testing.assert_allclose(single_action, action[0], atol=1e-6)


def test_env_id_and_errors():
    model = RL2("MlpRL2Policy", NAV, n_envs=3, episodes_per_trial=2, env_kwargs={"split": "left"}, seed=0)
    assert model.n_envs == 3 and model.get_env().get_attr("episodes_per_trial") == [2, 2, 2]
    assert model.get_env().get_attr("split")[0] == "left"
    single = RL2("MlpRL2Policy", gym.make(NAV), n_steps=100, batch_size=100)  # a gymnasium meta-env: put in trials
    assert single.get_env().get_attr("episodes_per_trial") == [3]
    with pytest.raises(ValueError, match="does not run trials"):
        RL2("MlpRL2Policy", make_meta_vec_env(NAV, n_envs=2))
    with pytest.raises(ValueError, match="Unknown rnn_type 'rnn'"):
        RL2("MlpRL2Policy", NAV, n_envs=1, policy_kwargs=dict(rnn_type="rnn"))


@pytest.mark.parametrize("value_loss", ["mse", "huber"])
def test_value_losses(value_loss):
    model = _model(n_steps=100, value_loss=value_loss, clip_range_vf=0.2)
    model.learn(200)
    assert np.isfinite(model.logger.name_to_value["train/value_loss"])
    with pytest.raises(ValueError, match="Unknown value_loss 'l1'; accepted: mse, huber"):
        _model(value_loss="l1")


def test_logs_trial_and_per_episode_returns(tmp_path):
    model = _model(n_steps=200)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(1600)
    with open(tmp_path / "progress.csv") as file:
        header = file.readline().strip().split(",")
        last = dict(zip(header, file.readlines()[-1].strip().split(","), strict=True))
    for key in ("rollout/trial_return_mean", "rollout/episode_0_return_mean", "rollout/episode_1_return_mean"):
        assert key in header
    per_episode = float(last["rollout/episode_0_return_mean"]) + float(last["rollout/episode_1_return_mean"])
    assert per_episode == pytest.approx(float(last["rollout/trial_return_mean"]), rel=1e-6)
    assert float(last["rollout/trial_return_mean"]) == pytest.approx(float(last["rollout/ep_rew_mean"]), rel=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_learns_dense_navigation(seed):
    env = make_meta_vec_env(NAV, split="all", n_envs=16, seed=seed, episodes_per_trial=2)
    # More passes over smaller rollouts than the reference defaults, which are tuned for 5e7 frames, not 6e5. At half
    # this budget some seeds (or rounding-level changes, such as a fused optimiser) had not learnt yet.
    model = RL2(
        "MlpRL2Policy", env, n_steps=200, batch_size=400, n_epochs=8, learning_rate=5e-4, ent_coef=0.0, seed=seed
    )
    eval_env = make_meta_vec_env(NAV, split="all", n_envs=8, seed=100 + seed, episodes_per_trial=2)
    before, _ = evaluate_meta(model, eval_env, n_trials=32)
    model.learn(640_000)
    after, _ = evaluate_meta(model, eval_env, n_trials=32)
    # The untrained policy stays near the origin (about -100 per episode), which is also the best a policy that
    # ignores the rewards can do on the full circle: beating it by a clear margin needs adaptation within the trial.
    assert after.mean() > before.mean() + 25, (before, after)


def test_padded_actions_count_meaningful_dimensions_only():
    env = make_meta_vec_env(NAV, n_envs=2, seed=0, episodes_per_trial=2, pad_to=(3, 4))
    model = RL2("MlpRL2Policy", env, n_steps=250, batch_size=250, seed=0)
    np.testing.assert_array_equal(model.policy.action_mask.numpy(), [1, 1, 0, 0])
    _collect(model)
    batch = next(iter(model.rollout_buffer.get(None)))
    other_actions = batch.actions.clone()
    other_actions[..., 2:] += 5.0  # dimensions that reach no simulator
    with th.no_grad():
        _, log_prob, entropy = model.policy.evaluate_actions(
            batch.observations, batch.actions, batch.states, batch.episode_starts
        )
        _, other_log_prob, _ = model.policy.evaluate_actions(
            batch.observations, other_actions, batch.states, batch.episode_starts
        )
    th.testing.assert_close(log_prob, other_log_prob)
    th.testing.assert_close(log_prob[batch.mask], batch.old_log_prob, atol=1e-4, rtol=1e-4)
    log_std = model.policy.log_std[:2]
    th.testing.assert_close(entropy, (0.5 + 0.5 * np.log(2 * np.pi) + log_std).sum().expand_as(entropy))
