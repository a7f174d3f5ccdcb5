"""The meta-env suite: rewards, splits, seeding, trials, padding, errors, and native == per-env vectorisation."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import is_wrapped, make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_meta.envs import (
    DIRECTION_SPLITS,
    META_ENVS,
    NAVIGATION_SPLITS,
    VELOCITY_SPLITS,
    Arc,
    DiscreteChoice,
    Interval,
    PadObservationAction,
    PointNavEnv,
    PointNavVecEnv,
    TrialObsLayout,
    TrialWrapper,
    describe_meta_vec_env,
    get_action_mask,
    make_meta_env,
    make_meta_vec_env,
    pinned_task,
    unwrapped_meta_env,
)
from sb3_meta.envs.navigation import AGENT_COLOUR, ARC_COLOUR, GOAL_COLOUR, PATH_COLOUR, REWARD_ZONE_COLOUR
from sb3_meta.envs.rendering import FRAME_SIZE, Canvas
from tests.helpers import assert_same, without_wall_time

NAVIGATION_IDS = ["sb3_meta/PointNav-v0", "sb3_meta/SparsePointNav-v0"]
MUJOCO_IDS = ["sb3_meta/HalfCheetahVel-v0", "sb3_meta/HalfCheetahDir-v0", "sb3_meta/AntDir-v1"]


# --- task spaces and splits -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "splits, env_id",
    [
        (NAVIGATION_SPLITS, "sb3_meta/PointNav-v0"),
        (VELOCITY_SPLITS, "sb3_meta/HalfCheetahVel-v0"),
        (DIRECTION_SPLITS, "sb3_meta/HalfCheetahDir-v0"),
        (DIRECTION_SPLITS, "sb3_meta/AntDir-v1"),
    ],
)
def test_every_sampled_task_lies_in_its_split(splits, env_id):
    for name, space in splits.items():
        env = gym.make(env_id, split=name)
        for seed in range(40):
            _, info = env.reset(seed=seed)
            task = env.unwrapped.get_task()
            assert space.contains(task), (name, task)
            assert_same(info["task"], task)
        env.close()


def test_navigation_split_angles():
    rng = np.random.default_rng(0)
    expected = {"right": (-45, 45), "up": (45, 135), "left": (135, 225), "bottom": (225, 315)}
    for name, (low, high) in expected.items():
        for _ in range(200):
            x, y = NAVIGATION_SPLITS[name].sample(rng)
            assert math.hypot(x, y) == pytest.approx(1.0)
            angle = math.degrees(math.atan2(y, x)) % 360
            # "right" wraps around 0 degrees.
            angle = angle - 360 if name == "right" and angle > 180 else angle
            assert low <= angle <= high
    angles = [math.atan2(*NAVIGATION_SPLITS["all"].sample(rng)[::-1]) for _ in range(400)]
    assert min(angles) < -2.5 and max(angles) > 2.5  # the whole circle is covered


def test_splits_cover_expected_values():
    assert list(VELOCITY_SPLITS) == ["[-3,-2]", "[-2,-1]", "[-1,0]", "[0,1]", "[1,2]", "[2,3]"]
    assert DIRECTION_SPLITS["both"] == DiscreteChoice([-1, 1])
    rng = np.random.default_rng(1)
    both = {DIRECTION_SPLITS["both"].sample(rng)[0] for _ in range(50)}
    assert both == {-1.0, 1.0}


def test_explicit_range_splits():
    env = gym.make("sb3_meta/HalfCheetahVel-v0", split="[0.5, 1.5]")
    assert env.unwrapped.task_space == Interval(0.5, 1.5)
    for seed in range(20):
        env.reset(seed=seed)
        assert 0.5 <= env.unwrapped.get_task()[0] <= 1.5
    nav = gym.make("sb3_meta/PointNav-v0", split="[0,0.5]")
    assert nav.unwrapped.task_space == Arc(0.0, 0.5)
    assert repr(VELOCITY_SPLITS["[0,1]"]) == "Interval([0, 1])"


def test_task_space_contains():
    assert Arc(-math.pi / 4, math.pi / 4).contains([1.0, 0.0])
    assert not Arc(-math.pi / 4, math.pi / 4).contains([-1.0, 0.0])
    assert not Arc(0, 1).contains([0.5, 0.5])  # not on the unit circle
    assert Interval(0, 1).contains([1.0]) and not Interval(0, 1).contains([1.5])
    assert DiscreteChoice([1.0]).contains([1.0]) and not DiscreteChoice([1.0]).contains([-1.0])


@pytest.mark.parametrize(
    "env_id, split, message",
    [
        ("sb3_meta/PointNav-v0", "north", "Unknown split 'north'.*'right'.*'left'"),
        ("sb3_meta/HalfCheetahVel-v0", "fast", r"Unknown split 'fast'.*'\[0,1\]'.*explicit range"),
        ("sb3_meta/HalfCheetahVel-v0", "[2,1]", r"Malformed range split '\[2,1\]'"),
        ("sb3_meta/HalfCheetahDir-v0", "[0,1]", r"Unknown split '\[0,1\]'.*'forward', 'backward', 'both'"),
    ],
)
def test_bad_split_raises(env_id, split, message):
    with pytest.raises(ValueError, match=message):
        gym.make(env_id, split=split)
    with pytest.raises(ValueError, match=message):
        make_meta_vec_env(env_id, split=split)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match=r"Unknown meta-env id 'sb3_meta/Nope-v0'.*sb3_meta/PointNav-v0"):
        make_meta_vec_env("sb3_meta/Nope-v0")
    with pytest.raises(ValueError, match="n_envs must be a positive integer, got 0"):
        make_meta_vec_env("sb3_meta/PointNav-v0", n_envs=0)
    with pytest.raises(ValueError, match="episodes_per_trial must be a positive integer, got 0"):
        make_meta_vec_env("sb3_meta/PointNav-v0", episodes_per_trial=0, vec_env_cls=DummyVecEnv)
    with pytest.raises(ValueError, match="episodes_per_trial must be a positive integer or None, got 0"):
        make_meta_vec_env("sb3_meta/PointNav-v0", episodes_per_trial=0)
    with pytest.raises(ValueError, match=r"Task \[1.0\] for PointNavEnv must be 2 finite number"):
        gym.make("sb3_meta/PointNav-v0", task=[1.0])
    with pytest.raises(TypeError, match=r"takes no env kwargs \['goal'\]"):
        make_meta_vec_env("sb3_meta/PointNav-v0", goal=1)
    with pytest.raises(ValueError, match="padded sizes must be at least"):
        make_meta_vec_env("sb3_meta/AntDir-v1", pad_to="sb3_meta/HalfCheetahDir-v0")
    with pytest.raises(ValueError, match="pad_to must be an env id or"):
        make_meta_vec_env("sb3_meta/HalfCheetahDir-v0", pad_to=(1, 2, 3))
    env = gym.make("sb3_meta/HalfCheetahVel-v0")
    with pytest.raises(ValueError, match="must be 1 finite number"):
        env.unwrapped.set_task([np.nan])


# --- rewards, observations, episode lengths ---------------------------------------------------------------------


@pytest.mark.parametrize("sparse", [False, True])
def test_navigation_reward_by_hand(sparse):
    env = gym.make(NAVIGATION_IDS[sparse], task=[1.0, 0.0])
    obs, _ = env.reset(seed=0)
    assert_same(obs, np.zeros(2, dtype=np.float32))
    position = np.zeros(2)
    for step in range(100):
        # Clipped to [-1, 1]: towards (0.9, 0.27), back down to (0.9, 0), then parked next to the goal.
        action = np.array([2.0, 0.3] if step < 9 else [0.0, -0.3] if step < 18 else [0.0, 0.0], dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        position = position + 0.1 * np.clip(action.astype(np.float64), -1, 1)
        distance = math.hypot(position[0] - 1.0, position[1])
        expected = (1.0 - distance if distance <= 0.2 else 0.0) if sparse else -distance
        assert reward == pytest.approx(expected, abs=1e-12)
        np.testing.assert_allclose(obs, position, rtol=1e-6)
        assert not terminated
        assert truncated == (step == 99)
        assert_same(info["task"], np.array([1.0, 0.0]))
    assert reward == pytest.approx(0.9 if sparse else -0.1, abs=1e-6)


def _mujoco_step(env_id, task, seed=0):
    env = gym.make(env_id, task=task)
    env.reset(seed=seed)
    action = env.action_space.sample()
    data = env.unwrapped.data

    def x_position():
        # As the v5 bodies measure it: the cheetah's root joint, the ant's torso (body 1).
        return data.qpos[0] if "Cheetah" in env_id else data.body(1).xpos[0]

    x_before = x_position()
    _, reward, terminated, _, info = env.step(action)
    velocity = (x_position() - x_before) / env.unwrapped.dt
    return env, action, reward, terminated, info, velocity


@pytest.mark.parametrize("goal_velocity", [-2.5, 0.7])
def test_cheetah_velocity_reward_by_hand(goal_velocity):
    _, action, reward, _, info, velocity = _mujoco_step("sb3_meta/HalfCheetahVel-v0", [goal_velocity])
    assert info["x_velocity"] == pytest.approx(velocity)
    assert reward == pytest.approx(-abs(velocity - goal_velocity) - 0.05 * np.sum(np.square(action)))


@pytest.mark.parametrize("direction", [-1.0, 1.0])
def test_cheetah_direction_reward_by_hand(direction):
    _, action, reward, _, _, velocity = _mujoco_step("sb3_meta/HalfCheetahDir-v0", [direction])
    assert reward == pytest.approx(direction * velocity - 0.05 * np.sum(np.square(action)))


@pytest.mark.parametrize("direction", [-1.0, 1.0])
def test_ant_direction_reward_by_hand(direction):
    env, action, reward, terminated, _, velocity = _mujoco_step("sb3_meta/AntDir-v1", [direction])
    contact = 5e-4 * np.sum(np.square(np.clip(env.unwrapped.data.cfrc_ext, -1.0, 1.0)))
    assert reward == pytest.approx(direction * velocity + 1.0 - 0.5 * np.sum(np.square(action)) - contact)
    assert not terminated
    # The torso outside [0.2, 1.0] ends the episode, as Ant-v5's healthy range does.
    qpos, qvel = env.unwrapped.data.qpos.copy(), env.unwrapped.data.qvel.copy()
    qpos[2] = 1.5
    env.unwrapped.set_state(qpos, qvel)
    assert env.step(np.zeros(8, dtype=np.float32))[2]


@pytest.mark.parametrize(
    "env_id, obs_dim, action_dim, length",
    [
        ("sb3_meta/PointNav-v0", 2, 2, 100),
        ("sb3_meta/SparsePointNav-v0", 2, 2, 100),
        ("sb3_meta/HalfCheetahVel-v0", 17, 6, 200),
        ("sb3_meta/HalfCheetahDir-v0", 17, 6, 200),
        ("sb3_meta/AntDir-v1", 27, 8, 200),
    ],
)
def test_spaces_and_episode_lengths(env_id, obs_dim, action_dim, length):
    env = gym.make(env_id)
    assert env.observation_space.shape == (obs_dim,)
    assert env.action_space.shape == (action_dim,)
    # The entry point applies the episode length; the registration has none, which gymnasium would apply outermost.
    assert META_ENVS[env_id][1] == length and gym.spec(env_id).max_episode_steps is None
    env.reset(seed=0)
    for step in range(length):
        _, _, terminated, truncated, _ = env.step(np.zeros(action_dim, dtype=np.float32))
        assert not terminated and truncated == (step == length - 1)


# --- seeding and task control ------------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", ["sb3_meta/PointNav-v0", "sb3_meta/HalfCheetahVel-v0"])
def test_reset_seed_makes_task_sequence_reproducible(env_id):
    def tasks(seed):
        env = gym.make(env_id)
        first = env.reset(seed=seed)[1]["task"]
        return [first] + [env.reset()[1]["task"] for _ in range(5)]

    assert_same(tasks(3), tasks(3))
    assert not np.array_equal(tasks(3)[1], tasks(4)[1])
    assert len({tuple(task) for task in tasks(3)}) == 6  # a new task at every reset


def test_set_task_and_fix_task():
    env = gym.make("sb3_meta/PointNav-v0", split="left")
    env.reset(seed=0)
    env.unwrapped.set_task([1.0, 0.0])  # outside the split: allowed, for OOD evaluation
    assert_same(env.step(np.zeros(2, dtype=np.float32))[4]["task"], np.array([1.0, 0.0]))
    env.reset()
    assert NAVIGATION_SPLITS["left"].contains(env.unwrapped.get_task())  # set_task lasts one episode
    env.unwrapped.fix_task([0.0, 1.0])
    for _ in range(3):
        assert_same(env.reset()[1]["task"], np.array([0.0, 1.0]))
    env.unwrapped.fix_task(None)
    assert NAVIGATION_SPLITS["left"].contains(env.reset()[1]["task"])
    pinned = make_meta_vec_env("sb3_meta/HalfCheetahVel-v0", n_envs=2, seed=0, task=[1.5])
    pinned.reset()
    assert_same(pinned.env_method("get_task"), [np.array([1.5])] * 2)


# --- trials and Monitor ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("vec_env_cls", [None, DummyVecEnv])
def test_trial_semantics(vec_env_cls):
    episodes, length, n_envs = 3, 100, 2
    env = make_meta_vec_env(
        "sb3_meta/PointNav-v0", n_envs=n_envs, seed=0, episodes_per_trial=episodes, vec_env_cls=vec_env_cls
    )
    layout = TrialObsLayout.from_spaces(env.observation_space, env.action_space)
    assert layout == TrialObsLayout(2, 2) and env.observation_space.shape == (6,)
    obs = env.reset()
    assert_same(obs, np.zeros((n_envs, 6), dtype=np.float32))
    rng = np.random.default_rng(0)
    trial_tasks: list[list[np.ndarray]] = [[] for _ in range(n_envs)]
    inner_ends, trial_ends = 0, 0
    for step in range(2 * episodes * length):
        actions = rng.uniform(-1, 1, (n_envs, 2)).astype(np.float32)
        obs, rewards, dones, infos = env.step(actions)
        t = step % (episodes * length)
        inner_end = (t + 1) % length == 0
        for index, info in enumerate(infos):
            if t == 0:
                trial_tasks[index].append(info["task"])
            assert_same(info["task"], trial_tasks[index][-1])  # the task is constant within a trial
            assert ("inner_episode" in info) == inner_end
            assert dones[index] == (t + 1 == episodes * length)
            if inner_end:
                assert info["inner_episode"]["index"] == (t + 1) // length - 1
                assert info["inner_episode"]["l"] == length
                assert info["inner_episode"]["truncated"]  # navigation episodes end at their time limit
            source = info["terminal_observation"] if dones[index] else obs[index]
            np.testing.assert_array_equal(source[layout.action], actions[index])
            assert source[layout.reward] == np.float32(rewards[index])
            assert source[layout.done] == float(inner_end)
            if inner_end and not dones[index]:
                assert_same(source[layout.obs], np.zeros(2, dtype=np.float32))  # a new inner episode starts at 0
                last = info["inner_terminal_observation"]
                assert last[layout.done] == 1.0 and last[layout.reward] == np.float32(rewards[index])
                assert np.linalg.norm(last[layout.obs]) > 0  # where the episode ended, not the origin
            if dones[index]:
                returns = info["trial_episode_returns"]
                assert len(returns) == episodes
                assert info["episode"]["r"] == pytest.approx(sum(returns), abs=1e-5)
                assert info["episode"]["l"] == episodes * length
                assert not info["TimeLimit.truncated"]  # the trial end is a true terminal
                assert_same(obs[index], np.zeros(6, dtype=np.float32))
        inner_ends += inner_end
        trial_ends += dones.sum()
    assert inner_ends == 2 * episodes and trial_ends == 2 * n_envs
    for tasks in trial_tasks:
        assert not np.array_equal(tasks[0], tasks[1])  # a new task for every trial


class StandStill:
    """A policy that never moves (for navigation: a return of -1 per step)."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(obs), 2), dtype=np.float32), None


def test_monitor_counts_trials_and_evaluate_policy_returns_trial_returns():
    env = make_meta_vec_env("sb3_meta/PointNav-v0", n_envs=2, seed=0, episodes_per_trial=2, vec_env_cls=DummyVecEnv)
    returns, lengths = evaluate_policy(StandStill(), env, n_eval_episodes=4, return_episode_rewards=True)
    # Standing at the origin costs exactly 1 per step: a trial of 2 x 100 steps returns -200.
    assert returns == pytest.approx([-200.0] * 4)
    assert lengths == [200] * 4


def test_trial_wrapper_keeps_task_across_inner_episodes_of_mujoco_envs():
    env = make_meta_env("sb3_meta/AntDir-v1", split="both", episodes_per_trial=2)
    env.reset(seed=0)
    task = env.unwrapped.get_task()
    ends = 0
    while True:
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert_same(info["task"], task)
        ends += "inner_episode" in info
        if terminated or truncated:
            break
    assert terminated and ends == 2 and len(info["trial_episode_returns"]) == 2


# --- padding ----------------------------------------------------------------------------------------------------


def test_padding_cheetah_to_ant():
    env = make_meta_vec_env(
        "sb3_meta/HalfCheetahDir-v0", n_envs=2, seed=0, pad_to="sb3_meta/AntDir-v1", episodes_per_trial=2
    )
    assert env.action_space.shape == (8,)
    layout = TrialObsLayout.from_spaces(env.observation_space, env.action_space)
    assert layout == TrialObsLayout(27, 8)
    mask = get_action_mask(env)
    assert_same(mask, np.array([True] * 6 + [False] * 2))
    obs = env.reset()
    assert np.all(obs[:, 17:27] == 0.0)
    actions = np.full((2, 8), 0.5, dtype=np.float32)
    obs, *_ = env.step(actions)
    assert np.all(obs[:, 17:27] == 0.0)
    # The previous action in the trial observation carries only the meaningful dimensions.
    assert_same(obs[:, layout.action], np.where(mask, 0.5, 0.0).astype(np.float32)[None].repeat(2, 0))
    assert get_action_mask(make_meta_vec_env("sb3_meta/AntDir-v1")) is None


def test_padding_passes_only_meaningful_actions_to_the_simulator():
    padded = make_meta_env("sb3_meta/HalfCheetahDir-v0", pad_to=(20, 8), task=[1.0])
    plain = make_meta_env("sb3_meta/HalfCheetahDir-v0", task=[1.0])
    obs_padded, _ = padded.reset(seed=5)
    obs_plain, _ = plain.reset(seed=5)
    assert obs_padded.shape == (20,)
    np.testing.assert_array_equal(obs_padded[:17], obs_plain)
    action = np.linspace(-1, 1, 8).astype(np.float32)
    step_padded, step_plain = padded.step(action), plain.step(action[:6])
    np.testing.assert_array_equal(step_padded[0][:17], step_plain[0])
    assert step_padded[1] == step_plain[1]


# --- trials and padding as env options ---------------------------------------------------------------------------

#: (env id, env kwargs, padded sizes or None): with and without padding, navigation and MuJoCo (with early ends).
HAND_BUILT_CASES = [
    ("sb3_meta/PointNav-v0", {"split": "left"}, None),
    ("sb3_meta/SparsePointNav-v0", {"task": [0.0, 1.0]}, (5, 3)),
    ("sb3_meta/HalfCheetahDir-v0", {"split": "both"}, (27, 8)),
    ("sb3_meta/AntDir-v1", {}, None),
]


def _hand_built(env_id, env_kwargs, pad_sizes, episodes_per_trial):
    """The chain ``make_meta_env`` has always built: ``Monitor(TrialWrapper(PadObservationAction(gym.make(id))))``."""
    env = gym.make(env_id, **env_kwargs)
    if pad_sizes is not None:
        env = PadObservationAction(env, *pad_sizes)
    return Monitor(TrialWrapper(env, episodes_per_trial))


@pytest.mark.parametrize("env_id, env_kwargs, pad_sizes", HAND_BUILT_CASES)
def test_make_meta_env_equals_the_hand_built_chain(env_id, env_kwargs, pad_sizes):
    made = make_meta_env(env_id, episodes_per_trial=2, pad_to=pad_sizes, **env_kwargs)
    reference = _hand_built(env_id, env_kwargs, pad_sizes, 2)
    assert made.observation_space == reference.observation_space and made.action_space == reference.action_space
    assert_same(made.reset(seed=4), reference.reset(seed=4))
    rng = np.random.default_rng(0)
    trial_ends = 0
    while trial_ends < 2:
        action = rng.uniform(-1, 1, made.action_space.shape).astype(np.float32)
        out_made, out_reference = made.step(action), reference.step(action)
        assert_same(list(out_made[:4]), list(out_reference[:4]))
        assert_same(without_wall_time([out_made[4]]), without_wall_time([out_reference[4]]))
        if out_made[2] or out_made[3]:
            trial_ends += 1
            assert len(out_made[4]["trial_episode_returns"]) == 2
            assert_same(made.reset(), reference.reset())


@pytest.mark.parametrize("env_id, env_kwargs, pad_sizes", HAND_BUILT_CASES[:3])
def test_make_meta_vec_env_equals_hand_built_envs(env_id, env_kwargs, pad_sizes):
    # Native for navigation without padding, else a DummyVecEnv of make_meta_env.
    made = make_meta_vec_env(env_id, n_envs=2, seed=1, episodes_per_trial=3, pad_to=pad_sizes, **env_kwargs)
    reference = DummyVecEnv([lambda: _hand_built(env_id, env_kwargs, pad_sizes, 3)] * 2)
    reference.seed(1)
    assert_same(made.reset(), reference.reset())
    rng = np.random.default_rng(2)
    for _ in range(2 * 3 * META_ENVS[env_id][1] + 5):
        actions = rng.uniform(-1, 1, (2, *made.action_space.shape)).astype(np.float32)
        out_made, out_reference = made.step(actions), reference.step(actions)
        assert_same(list(out_made[:3]), list(out_reference[:3]))
        assert_same(without_wall_time(out_made[3]), without_wall_time(out_reference[3]))


@pytest.mark.parametrize("env_id", NAVIGATION_IDS + MUJOCO_IDS)
def test_gym_make_builds_trials_and_padding(env_id):
    env = gym.make(env_id, episodes_per_trial=2, pad_to=(120, 9))
    assert is_wrapped(env, TrialWrapper) and is_wrapped(env, PadObservationAction)
    assert TrialObsLayout.from_spaces(env.observation_space, env.action_space) == TrialObsLayout(120, 9)
    assert env.get_wrapper_attr("episodes_per_trial") == 2
    assert get_action_mask(env).sum() == env.unwrapped.action_space.shape[0]
    assert unwrapped_meta_env(env) is env.unwrapped
    # The inner episodes keep their time limit under the trial wrapper: the trial runs on past it.
    env.reset(seed=0)
    length = 0
    while True:
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        length += 1
        if "inner_episode" in info and info["inner_episode"]["index"] == 0:
            assert not (terminated or truncated) and info["inner_episode"]["l"] <= META_ENVS[env_id][1]
            # A time-limit end, or a termination before it (the ant falling).
            assert info["inner_episode"]["truncated"] == (info["inner_episode"]["l"] == META_ENVS[env_id][1])
        if terminated or truncated:
            break
    assert terminated and not truncated and len(info["trial_episode_returns"]) == 2
    if "PointNav" in env_id:
        assert length == 2 * META_ENVS[env_id][1]


def test_sb3_make_vec_env_gets_trials_from_env_kwargs():
    env_kwargs = {"split": "left", "episodes_per_trial": 2}
    env = make_vec_env("sb3_meta/PointNav-v0", n_envs=2, seed=0, env_kwargs=env_kwargs)
    reference = make_meta_vec_env("sb3_meta/PointNav-v0", n_envs=2, seed=0, vec_env_cls=DummyVecEnv, **env_kwargs)
    assert_same(env.reset(), reference.reset())
    for _ in range(250):
        actions = np.tile(np.array([-1.0, 0.0], dtype=np.float32), (2, 1))
        out, out_reference = env.step(actions), reference.step(actions)
        assert_same(list(out[:3]), list(out_reference[:3]))
        assert_same(without_wall_time(out[3]), without_wall_time(out_reference[3]))
    # Monitor is outermost, so its episodes are trials: evaluate_policy returns trial returns.
    assert env.env_is_wrapped(TrialWrapper) == [True, True]
    returns, lengths = evaluate_policy(StandStill(), env, n_eval_episodes=2, return_episode_rewards=True)
    assert returns == pytest.approx([-200.0] * 2) and lengths == [200] * 2
    description = describe_meta_vec_env(env)
    assert description == {
        "env_id": "sb3_meta/PointNav-v0",
        "split": NAVIGATION_SPLITS["left"],
        "episodes_per_trial": 2,
    }
    assert pinned_task(env) is None and get_action_mask(env) is None
    pinned = make_vec_env("sb3_meta/HalfCheetahDir-v0", env_kwargs={"task": [-1.0], "pad_to": "sb3_meta/AntDir-v1"})
    assert_same(pinned_task(pinned), np.array([-1.0]))
    assert_same(get_action_mask(pinned), np.arange(8) < 6)
    assert describe_meta_vec_env(pinned)["pad_to"] == (27, 8)


# --- native vectorisation == per-env gymnasium envs --------------------------------------------------------------


@pytest.mark.parametrize("env_id", NAVIGATION_IDS)
@pytest.mark.parametrize("episodes_per_trial", [None, 1, 3])
@pytest.mark.parametrize("task", [None, [0.0, -1.0]])
def test_native_vec_env_equals_dummy_vec_env(env_id, episodes_per_trial, task):
    kwargs = {"split": "up", "n_envs": 3, "seed": 7, "episodes_per_trial": episodes_per_trial}
    if task is not None:
        kwargs["task"] = task
    native = make_meta_vec_env(env_id, **kwargs)
    reference = make_meta_vec_env(env_id, vec_env_cls=DummyVecEnv, **kwargs)
    assert isinstance(native, PointNavVecEnv) and isinstance(reference, DummyVecEnv)
    assert native.observation_space == reference.observation_space
    assert native.action_space == reference.action_space
    assert_same(native.reset(), reference.reset())
    assert_same(native.reset_infos, reference.reset_infos)
    rng = np.random.default_rng(1)
    for step in range(700):
        # Actions outside [-1, 1] check the clipping, and a goal-seeking drift gives sparse rewards.
        actions = rng.uniform(-1.5, 1.5, (3, 2)).astype(np.float32)
        if step % 100 < 30:
            actions = np.tile(np.array([0.0, 1.0], dtype=np.float32), (3, 1))
        out_native, out_reference = native.step(actions), reference.step(actions)
        assert_same(list(out_native[:3]), list(out_reference[:3]), f"step {step}")
        assert_same(without_wall_time(out_native[3]), without_wall_time(out_reference[3]), f"step {step}")
        assert_same(native.reset_infos, reference.reset_infos)
        if step == 350:
            assert_same(native.env_method("get_task"), reference.env_method("get_task"))
            native.env_method("set_task", [1.0, 0.0], indices=[1])
            reference.env_method("set_task", [1.0, 0.0], indices=[1])
        if step == 420:
            native.env_method("fix_task", [-1.0, 0.0], indices=0)
            reference.env_method("fix_task", [-1.0, 0.0], indices=0)


def test_native_vec_env_attributes():
    env = make_meta_vec_env("sb3_meta/PointNav-v0", split="left", n_envs=2, episodes_per_trial=2)
    assert env.get_attr("split") == ["left", "left"]
    assert env.get_attr("episodes_per_trial") == [2, 2]
    assert env.get_attr("task_space")[0] == NAVIGATION_SPLITS["left"]
    assert env.env_is_wrapped(gym.Wrapper) == [False, False]
    with pytest.raises(AttributeError):
        env.get_attr("no_such_attribute")
    assert env.seed(3) == [3, 4]


def test_subproc_vec_env():
    env = make_meta_vec_env("sb3_meta/HalfCheetahVel-v0", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    obs = env.reset()
    assert obs.shape == (2, 17)
    _, rewards, _, infos = env.step(np.zeros((2, 6), dtype=np.float32))
    assert rewards.shape == (2,) and "task" in infos[0]
    env.close()


@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        ("sb3_meta/PointNav-v0", {"split": "left", "episodes_per_trial": 2}),
        ("sb3_meta/SparsePointNav-v0", {"task": [0.0, 1.0]}),
        ("sb3_meta/HalfCheetahVel-v0", {"split": "[1,2]", "vec_env_cls": DummyVecEnv}),
        ("sb3_meta/HalfCheetahDir-v0", {"pad_to": "sb3_meta/AntDir-v1", "episodes_per_trial": 2, "task": [-1.0]}),
    ],
)
def test_describe_meta_vec_env_rebuilds_the_same_tasks(env_id, kwargs):
    env = make_meta_vec_env(env_id, n_envs=2, seed=0, **kwargs)
    description = describe_meta_vec_env(env)
    assert description["env_id"] == env_id
    twin = make_meta_vec_env(**description, n_envs=3, seed=1)
    assert twin.observation_space == env.observation_space and twin.action_space == env.action_space
    assert twin.get_attr("task_space")[0] == env.get_attr("task_space")[0]
    assert_same(twin.get_attr("fixed_task")[0], env.get_attr("fixed_task")[0])
    assert_same(get_action_mask(twin), get_action_mask(env))


@pytest.mark.parametrize("env_id", ["sb3_meta/HalfCheetahVel-v0", "sb3_meta/AntDir-v1"])
def test_building_a_mujoco_env_prints_nothing(env_id, capfd):
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym.make(env_id).reset(seed=0)
    assert [str(item.message) for item in caught] == []
    assert capfd.readouterr() == ("", "")


def test_other_mujoco_warnings_still_reach_python():
    import mujoco

    with pytest.warns(RuntimeWarning, match="MuJoCo: something else"):
        mujoco.get_mju_user_warning()("something else")


# --- rendering --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", NAVIGATION_IDS)
def test_navigation_frames(env_id):
    env = gym.make(env_id, split="left", task=[-1.0, 0.0], render_mode="rgb_array", episodes_per_trial=2)
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (FRAME_SIZE, FRAME_SIZE, 3) and first.dtype == np.uint8
    canvas = Canvas()

    def colour_at(frame, point):
        row, col = canvas.to_pixel(np.asarray(point)).astype(int)
        return tuple(frame[row, col])

    assert colour_at(first, [-1.0, 0.0]) == GOAL_COLOUR
    assert colour_at(first, [0.0, 0.0]) == AGENT_COLOUR
    # The split's arc of goals is drawn (at angle 0.8 pi, inside "left"), the rest of the circle is not.
    assert colour_at(first, [math.cos(0.8 * math.pi), math.sin(0.8 * math.pi)]) == ARC_COLOUR
    assert colour_at(first, [0.0, 1.0]) != ARC_COLOUR
    # The sparse reward zone around the goal, drawn for the sparse env only.
    assert (colour_at(first, [-0.85, 0.0]) == REWARD_ZONE_COLOUR) == ("Sparse" in env_id)
    for _ in range(5):
        env.step(np.array([0.0, 1.0], dtype=np.float32))
    moved = env.render()
    assert not np.array_equal(moved, first)
    assert colour_at(moved, [0.0, 0.5]) == AGENT_COLOUR
    assert colour_at(moved, [0.0, 0.25]) == PATH_COLOUR  # the path of the episode so far
    assert colour_at(moved, [0.0, 0.0]) == PATH_COLOUR
    # A new inner episode starts a new path.
    for _ in range(95):
        env.step(np.array([0.0, 1.0], dtype=np.float32))
    restarted = env.render()
    assert colour_at(restarted, [0.0, 0.25]) == (255, 255, 255)
    assert_same(restarted, first)


def test_rendering_options():
    env = gym.make("sb3_meta/PointNav-v0")
    env.reset(seed=0)
    assert env.unwrapped._path is None  # no path is kept without a render mode
    with pytest.warns(UserWarning, match='render_mode="rgb_array"'):
        assert env.unwrapped.render() is None
    with pytest.raises(ValueError, match="Unknown render_mode 'human' for PointNavEnv; accepted: None, 'rgb_array'"):
        PointNavEnv(render_mode="human")
    # make_meta_vec_env renders through gymnasium envs: the native one draws no frames.
    vec_env = make_meta_vec_env("sb3_meta/PointNav-v0", n_envs=2, seed=0, render_mode="rgb_array")
    assert isinstance(vec_env, DummyVecEnv) and vec_env.render_mode == "rgb_array"
    vec_env.reset()
    assert [image.shape for image in vec_env.get_images()] == [(FRAME_SIZE, FRAME_SIZE, 3)] * 2


def test_action_mask_of_subprocess_envs():
    plain = make_meta_vec_env("sb3_meta/PointNav-v0", n_envs=2, vec_env_cls=SubprocVecEnv)
    padded = make_meta_vec_env(
        "sb3_meta/HalfCheetahDir-v0", n_envs=2, vec_env_cls=SubprocVecEnv, pad_to="sb3_meta/AntDir-v1"
    )
    try:
        assert get_action_mask(plain) is None  # and the workers are still alive:
        assert plain.get_attr("split") == ["all", "all"]
        assert get_action_mask(padded).tolist() == [True] * 6 + [False] * 2
    finally:
        plain.close()
        padded.close()


def test_ant_observes_the_references_27_numbers():
    # qpos[2:] (13) and qvel (14), as the VariBAD reference's ant: Ant-v5's contact forces stay out of the observation.
    env = gym.make("sb3_meta/AntDir-v1")
    obs, _ = env.reset(seed=0)
    data = env.unwrapped.data
    assert_same(obs, np.concatenate([data.qpos[2:], data.qvel]).astype(obs.dtype))
    obs, _, *_, info = env.step(env.action_space.sample())
    assert obs.shape == (27,) and info["reward_contact"] <= 0.0  # the contact cost is still paid


def test_the_retired_ant_id_names_its_successor():
    with pytest.raises(
        ValueError, match=r"'sb3_meta/AntDir-v0' is retired: .*sb3_meta/AntDir-v1 observes the reference"
    ):
        make_meta_vec_env("sb3_meta/AntDir-v0")
    with pytest.raises(gym.error.DeprecatedEnv, match="sb3_meta/AntDir-v1"):
        gym.make("sb3_meta/AntDir-v0")
