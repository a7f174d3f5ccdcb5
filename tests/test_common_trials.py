"""The shared trial machinery: recurrent sequences, the trial rollout buffer, env rule, scaling, evaluation, logging."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_meta.common import (
    ReturnScaler,
    TrialEmbedding,
    TrialRolloutBuffer,
    episodes_per_trial_of,
    evaluate_meta,
    initial_state,
    make_rnn,
    make_trial_env,
    process_sequences,
)
from sb3_meta.envs import TrialWrapper, make_meta_env, make_meta_vec_env
from sb3_meta.rl2 import RL2

NAV = "sb3_meta/PointNav-v0"


def _stepwise(rnn, features, state, episode_starts):
    """The reference: one module call per step, the state zeroed where an episode starts (sb3-contrib's loop)."""
    outputs = []
    for step in range(features.shape[1]):
        keep = (1.0 - episode_starts[:, step]).view(1, -1, 1)
        state = tuple(tensor * keep for tensor in state)
        output, new = rnn(features[:, step : step + 1], state if len(state) == 2 else state[0])
        state = new if isinstance(new, tuple) else (new,)
        outputs.append(output)
    return th.cat(outputs, dim=1), state


@pytest.mark.parametrize("rnn_type", ["gru", "lstm"])
@pytest.mark.parametrize("num_layers", [1, 2])
def test_process_sequences_equals_stepwise(rnn_type, num_layers):
    th.manual_seed(0)
    rnn = make_rnn(rnn_type, 5, 8, num_layers)
    features = th.randn(3, 7, 5)
    state = tuple(th.randn_like(tensor) for tensor in initial_state(rnn, 3))
    episode_starts = th.zeros(3, 7)
    episode_starts[0, 0] = episode_starts[2, 0] = 1.0
    output, final = process_sequences(rnn, features, state, episode_starts)
    expected_output, expected_final = _stepwise(rnn, features, state, episode_starts)
    th.testing.assert_close(output, expected_output)
    for tensor, expected in zip(final, expected_final, strict=True):
        th.testing.assert_close(tensor, expected)
    # The one-step path (collection) is the same computation.
    step_output, _ = process_sequences(rnn, features[:, :1], state, episode_starts[:, :1])
    th.testing.assert_close(step_output, expected_output[:, :1])


def test_process_sequences_rejects_inner_episode_start():
    rnn = make_rnn("gru", 2, 4)
    episode_starts = th.zeros(1, 5)
    episode_starts[0, 3] = 1.0
    with pytest.raises(ValueError, match="inside a sequence"):
        process_sequences(rnn, th.zeros(1, 5, 2), initial_state(rnn, 1), episode_starts)


def test_make_rnn_rejects_unknown_type():
    with pytest.raises(ValueError, match=r"'rnn'; accepted: gru, lstm"):
        make_rnn("rnn", 2, 4)


def _filled_buffer(
    episode_starts: np.ndarray,
    sequence_length: int | None = None,
    gamma: float = 1.0,
    value: float = 0.0,
    time_limit_ends: np.ndarray | None = None,
):
    n_steps, n_envs = episode_starts.shape
    buffer = TrialRolloutBuffer(
        n_steps,
        spaces.Box(-1, 1, (3,)),
        spaces.Box(-1, 1, (2,)),
        state_shapes=[(1, 4)],
        device="cpu",
        gae_lambda=1.0,
        gamma=gamma,
        n_envs=n_envs,
        sequence_length=sequence_length,
        bootstrap_time_limits=time_limit_ends is not None,
    )
    buffer.reset()
    for step in range(n_steps):
        obs = np.full((n_envs, 3), step, dtype=np.float32)  # the step index, to check the order of sequences
        buffer.add(
            obs,
            np.zeros((n_envs, 2), dtype=np.float32),
            np.ones(n_envs, dtype=np.float32),
            episode_starts[step],
            th.full((n_envs,), value),
            th.zeros(n_envs),
            states=(th.full((1, n_envs, 4), float(step)),),
            time_limit_ends=None if time_limit_ends is None else time_limit_ends[step],
        )
    buffer.compute_returns_and_advantage(last_values=th.full((n_envs,), value), dones=np.zeros(n_envs))
    return buffer


@pytest.mark.parametrize("sequence_length", [None, 2])
def test_buffer_sequences_cut_at_trial_starts(sequence_length):
    episode_starts = np.zeros((9, 2), dtype=np.float32)
    episode_starts[[0, 4], 0] = 1.0
    episode_starts[[3, 8], 1] = 1.0
    buffer = _filled_buffer(episode_starts, sequence_length)
    seen = []
    for batch in buffer.get(batch_size=6):
        assert not batch.episode_starts[:, 1:].any()
        steps = batch.observations[..., 0]  # (n_seq, seq_len): consecutive steps of one env
        valid = batch.mask.view(steps.shape)
        for row, row_valid, state in zip(steps, valid, batch.states[0][0], strict=True):
            real = row[row_valid]
            assert th.equal(real, th.arange(real[0], real[0] + len(real)))
            assert th.all(state == real[0])  # the stored state of the sequence's first step
            if sequence_length is not None:
                assert len(real) <= sequence_length
        seen.append(len(batch.returns))
    assert sum(seen) == 18  # every step once
    lengths = sorted(buffer._seq_lengths.tolist())
    assert lengths == ([1, 1, 1, 1] + [2] * 7 if sequence_length else [1, 3, 4, 5, 5])


def test_advantages_cut_at_trial_ends_only():
    # One env, trial starts at steps 0 and 4; an inner episode end (no SB3 done) between steps 1 and 2 changes nothing.
    episode_starts = np.zeros((6, 1), dtype=np.float32)
    episode_starts[[0, 4], 0] = 1.0
    buffer = _filled_buffer(episode_starts)
    # gamma = lambda = 1, values 0, rewards 1: the reward-to-go until the trial end (the last trial bootstraps 0).
    np.testing.assert_allclose(buffer.advantages[:, 0], [4, 3, 2, 1, 2, 1])
    np.testing.assert_allclose(buffer.returns[:, 0], [4, 3, 2, 1, 2, 1])


def test_advantages_cut_at_time_limit_ends():
    # The trials of the test above, with the inner episode and the first trial ending by their time limit at steps 1
    # and 3, values 0.5: the reference's GAE gives those steps no advantage (their return is their value) and starts
    # afresh before them, bootstrapping from their value.
    episode_starts = np.zeros((6, 1), dtype=np.float32)
    episode_starts[[0, 4], 0] = 1.0
    time_limit_ends = np.zeros((6, 1), dtype=bool)
    time_limit_ends[[1, 3], 0] = True
    buffer = _filled_buffer(episode_starts, value=0.5, time_limit_ends=time_limit_ends)
    np.testing.assert_allclose(buffer.advantages[:, 0], [1, 0, 1, 0, 2, 1])
    np.testing.assert_allclose(buffer.returns[:, 0], [1.5, 0.5, 1.5, 0.5, 2.5, 1.5])
    # Without the option the same rollout runs GAE over the whole trial, as SB3's buffer.
    plain = _filled_buffer(episode_starts, value=0.5)
    np.testing.assert_allclose(plain.advantages[:, 0], [3.5, 2.5, 1.5, 0.5, 2, 1])


def test_rollouts_mark_the_time_limit_ends_of_inner_episodes():
    # PointNav's episodes all end at their 100-step limit: every inner end and trial end is a cut, nothing else.
    env = make_meta_vec_env("sb3_meta/PointNav-v0", n_envs=2, seed=0, episodes_per_trial=2)
    model = RL2("MlpRL2Policy", env, n_steps=250, batch_size=500, n_epochs=1, seed=0, normalize_advantage=False)
    model.learn(500)
    ends = model.rollout_buffer.time_limit_ends
    assert ends[:, 0].nonzero()[0].tolist() == [99, 199] and (ends[:, 0] == ends[:, 1]).all()
    assert model.rollout_buffer.advantages[[99, 199]].tolist() == [[0.0, 0.0], [0.0, 0.0]]
    assert not RL2("MlpRL2Policy", env, bootstrap_time_limits=False, n_steps=8).rollout_buffer.bootstrap_time_limits


def test_return_scaler_matches_running_deviation():
    scaler = ReturnScaler(gamma=0.5)
    rewards = [np.array([1.0, 2.0]), np.array([1.0, 0.0])]
    returns = [np.array([1.0, 2.0]), np.array([1.5, 1.0])]  # discounted returns, no done
    for reward in rewards:
        scaled = scaler(reward, np.array([False, False]))
    expected_var = np.var(np.concatenate(returns))  # of every discounted return seen so far
    assert scaler.count == 4 and scaler.var == pytest.approx(expected_var)
    np.testing.assert_allclose(scaled, rewards[-1] / np.sqrt(expected_var), rtol=1e-6)
    assert scaled.dtype == np.float32


def test_make_trial_env_rule():
    venv = make_trial_env(NAV, episodes_per_trial=2, n_envs=3, seed=0, env_kwargs={"split": "left"})
    assert venv.num_envs == 3 and episodes_per_trial_of(venv) == 2
    assert make_trial_env(venv) is venv  # never wrapped twice
    assert episodes_per_trial_of(make_trial_env(NAV, n_envs=1)) == 3  # the reference default for navigation
    with pytest.raises(ValueError, match="already runs trials of 2 episodes"):
        make_trial_env(venv, episodes_per_trial=3)
    plain = make_meta_vec_env(NAV, n_envs=2, vec_env_cls=DummyVecEnv)
    with pytest.raises(ValueError, match=r"make_meta_vec_env\(env_id, episodes_per_trial=...\)"):
        make_trial_env(plain)
    wrapped = make_trial_env(make_meta_env(NAV, monitor=False), episodes_per_trial=4)
    assert isinstance(wrapped.env, TrialWrapper) and episodes_per_trial_of(wrapped) == 4
    trial_env = make_meta_env(NAV, episodes_per_trial=2)
    assert make_trial_env(trial_env) is trial_env
    with pytest.raises(ValueError, match="only apply when env is an env id"):
        make_trial_env(venv, env_kwargs={"split": "left"})


class _StandStill:
    """A model that never moves: on dense navigation every step costs the distance 1 from the origin to the goal."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 2), dtype=np.float32), state


@pytest.mark.parametrize("native", [True, False])
def test_evaluate_meta_per_episode_returns(native):
    env = make_meta_vec_env(NAV, n_envs=2, seed=0, episodes_per_trial=3, vec_env_cls=None if native else DummyVecEnv)
    mean, std = evaluate_meta(_StandStill(), env, n_trials=3)
    np.testing.assert_allclose(mean, [-100.0] * 3, rtol=1e-6)
    np.testing.assert_allclose(std, [0.0] * 3, atol=1e-6)
    assert evaluate_meta(_StandStill(), env, n_trials=5, return_trial_returns=True).shape == (5, 3)
    with pytest.raises(ValueError, match="n_trials must be a positive integer, got 0"):
        evaluate_meta(_StandStill(), env, n_trials=0)
    with pytest.raises(ValueError, match="needs an env of trials"):
        evaluate_meta(_StandStill(), make_meta_vec_env(NAV, n_envs=1), n_trials=1)


def test_trial_embedding_keeps_the_parts_apart():
    th.manual_seed(0)
    embedding = TrialEmbedding(spaces.Box(-np.inf, np.inf, (3 + 2 + 2,)), action_dim=2)
    obs = th.randn(5, 7)
    base = embedding(obs)
    assert base.shape == (5, 32 + 16 + 16 + 1)
    parts = {"obs": (slice(0, 3), slice(0, 32)), "action": (slice(3, 5), slice(32, 48)), "reward": (5, slice(48, 64))}
    for inputs, outputs in parts.values():
        changed = obs.clone()
        changed[:, inputs] += 1.0
        moved = (embedding(changed) - base).abs().amax(dim=0) > 0
        assert moved[outputs].any() and moved.sum() == moved[outputs].sum()  # only that part's embedding moves
    th.testing.assert_close(base[:, -1], obs[:, -1])  # the done flag passes through
