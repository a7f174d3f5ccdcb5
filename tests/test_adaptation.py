"""OOD adaptation: the three modes on the three algorithms, checkpoints, errors, action masks, the result."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_meta import MAML, RL2, VariBAD
from sb3_meta.adaptation import AdaptationResult, BestModelCallback, adapt_ood
from sb3_meta.adaptation.diagnostics import action_saturation
from sb3_meta.envs import NAVIGATION_SPLITS, make_meta_vec_env
from sb3_meta.metrics import LearningCurve
from tests.helpers import NAV, SMALL, nav_env, small_model, tensors


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_in_context_leaves_every_weight_unchanged(algorithm):
    model = small_model(algorithm)
    before = tensors(model)
    result = model.adapt_ood(nav_env(algorithm, task=[1.0, 0.0]), "in_context", 10_000, n_eval_trials=2)
    after = tensors(model)
    assert before.keys() == after.keys()
    for name in before:
        th.testing.assert_close(after[name], before[name], rtol=0, atol=0, msg=name)
    assert result.curve.frames == (0.0, 10_000.0)
    assert result.curve.returns[0] == result.curve.returns[1] < 0
    assert result.mode == "in_context" and result.task == [1.0, 0.0] and result.algorithm == type(model).__name__


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_gradient_mode_changes_every_component(algorithm):
    model = small_model(algorithm)
    before = tensors(model)
    budget = 1600
    result = model.adapt_ood(nav_env(algorithm, task=[1.0, 0.0]), "gradient", budget, eval_freq=800, n_eval_trials=2)
    after = tensors(model)
    components = {name.split(".")[0] for name in before}
    assert components == ({"policy", "vae"} if algorithm == "varibad" else {"policy"})
    for component in components:
        changed = [
            name for name in before if name.startswith(component + ".") and not th.equal(before[name], after[name])
        ]
        assert changed, f"no {component} weight changed"
    # Frame 0 (the meta-trained model), every 800 frames, and the end of the budget.
    assert result.curve.frames[0] == 0 and result.curve.frames[-1] >= budget
    assert len(result.curve) >= 3 and len(result.episode_returns) == len(result.curve)


class RecordTasks(BaseCallback):
    def __init__(self):
        super().__init__()
        self.tasks: list[np.ndarray] = []

    def _on_step(self) -> bool:
        self.tasks += [info["task"] for info in self.locals["infos"]]
        return True


@pytest.mark.parametrize("algorithm", ["rl2", "maml"])
def test_cmt_trains_on_test_split_tasks_only(algorithm):
    model = small_model(algorithm)
    recorder = RecordTasks()
    test_env = nav_env(algorithm, split="right", seed=3)
    result = model.adapt_ood(test_env, "cmt", 1600, eval_freq=1600, n_eval_trials=2, callback=recorder)
    right = NAVIGATION_SPLITS["right"]
    assert len(recorder.tasks) >= 1600 // test_env.num_envs
    assert all(right.contains(task) for task in recorder.tasks)
    assert len({tuple(task) for task in recorder.tasks}) > 1  # many tasks: meta-training, not one task
    assert result.split == "right" and result.task is None


def test_mode_and_env_errors():
    model = small_model("rl2")
    with pytest.raises(ValueError, match="Unknown adaptation mode 'finetune' for RL2; accepted: in_context, grad"):
        model.adapt_ood(nav_env("rl2", task=[1.0, 0.0]), "finetune", 100)
    with pytest.raises(ValueError, match="Gradient adaptation trains on a single test task"):
        model.adapt_ood(nav_env("rl2", split="right"), "gradient", 100)
    with pytest.raises(ValueError, match="Continued meta-training needs tasks drawn from the test split"):
        model.adapt_ood(nav_env("rl2", task=[1.0, 0.0]), "cmt", 100)
    with pytest.raises(ValueError, match="total_timesteps must be a positive integer, got 0"):
        model.adapt_ood(nav_env("rl2", task=[1.0, 0.0]), "gradient", 0)


@pytest.mark.parametrize("algorithm", ["rl2", "maml"])
def test_space_mismatch_names_both_spaces_and_the_padding(algorithm):
    model = small_model(algorithm)
    trials = {} if algorithm == "maml" else {"episodes_per_trial": 2}
    cheetah = make_meta_vec_env("sb3_meta/HalfCheetahDir-v0", n_envs=2, task=[1.0], **trials)
    sizes = (17, 2) if algorithm == "maml" else (25, 6)  # without trials, with trials of (obs, action, reward, done)
    pattern = rf"observation space Box\(shape=\({sizes[0]},\).* differs from.*Box\(shape=\({sizes[1]},\).*pad_to"
    with pytest.raises(ValueError, match=pattern):
        model.adapt_ood(cheetah, "gradient", 100)


def test_loading_a_checkpoint_of_another_algorithm_names_it(tmp_path):
    small_model("varibad").save(tmp_path / "varibad")
    with pytest.raises(ValueError, match=r"holds a VariBAD checkpoint, not RL2: load it with VariBAD\.load"):
        RL2.load(tmp_path / "varibad")
    small_model("maml").save(tmp_path / "maml")
    with pytest.raises(ValueError, match="holds a MAML checkpoint, not VariBAD"):
        VariBAD.load(tmp_path / "maml")
    from stable_baselines3 import PPO

    PPO("MlpPolicy", make_meta_vec_env(NAV, n_envs=1), n_steps=64).save(tmp_path / "ppo")
    with pytest.raises(ValueError, match="is not an sb3-meta checkpoint"):
        MAML.load(tmp_path / "ppo")


@pytest.mark.parametrize("algorithm", ["rl2", "varibad"])
def test_adaptation_with_another_number_of_envs_keeps_the_weights(algorithm):
    model = small_model(algorithm)
    before = tensors(model)
    obs = nav_env(algorithm, n_envs=2, task=[0.0, 1.0]).reset()
    action_before = model.predict(obs, deterministic=True)[0]
    model.prepare_adaptation(nav_env(algorithm, n_envs=2, task=[0.0, 1.0]), "gradient")
    assert model.n_envs == 2
    for name, value in tensors(model).items():
        th.testing.assert_close(value, before[name], rtol=0, atol=0, msg=name)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], action_before)


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_cheetah_dir_to_ant_dir_adapts_through_padding(algorithm):
    trials = {} if algorithm == "maml" else {"episodes_per_trial": 1}
    n_envs = 4 if algorithm == "maml" else 2

    def padded(env_id, **kwargs):
        return make_meta_vec_env(env_id, n_envs=n_envs, seed=0, pad_to="sb3_meta/AntDir-v1", **trials, **kwargs)

    cls, policy, kwargs = SMALL[algorithm]
    kwargs = {**kwargs, "n_steps": 200, "batch_size": 200} if algorithm != "maml" else kwargs
    model = cls(policy, padded("sb3_meta/HalfCheetahDir-v0", split="both"), seed=0, **kwargs)
    model.learn(400 if algorithm != "maml" else 1)
    ant = padded("sb3_meta/AntDir-v1", task=[1.0])
    result = model.adapt_ood(ant, "gradient", 800, eval_freq=400, n_eval_trials=1)
    assert result.env_id == "sb3_meta/AntDir-v1" and len(result.curve) >= 2


def test_best_model_callback_keeps_the_best_checkpoint(tmp_path):
    model = small_model("rl2")
    # One pinned goal and deterministic actions: every evaluation of the same weights gives the same return.
    callback = BestModelCallback(nav_env("rl2", task=[-1.0, 0.0]), eval_freq=800, save_path=tmp_path, n_eval_trials=2)
    model.learn(1600, callback=callback)
    evaluations = np.load(tmp_path / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == callback.frames and evaluations["results"].shape == (3, 1)
    best = RL2.load(tmp_path / "best_model.zip")
    value = best.evaluate_return(nav_env("rl2", task=[-1.0, 0.0]), 2).value
    assert callback.best_return == max(callback.returns)
    assert value == pytest.approx(callback.best_return)
    assert not list(tmp_path.glob(".*tmp*"))  # nothing half-written left behind


def test_adaptation_result_json_round_trip(tmp_path):
    result = AdaptationResult(
        curve=LearningCurve([0, 10], [-5.0, -2.5]),
        episode_returns=[[-6.0, -4.0], [-3.0, -2.0]],
        mode="gradient",
        budget=10,
        algorithm="RL2",
        env_id=NAV,
        split="right",
        task=[1.0, 0.0],
        seed=3,
        info={"wall_time_s": 1.5},
    )
    path = tmp_path / "result.json"
    result.save(path)
    assert json.loads(path.read_text())["curve"] == {"frames": [0.0, 10.0], "returns": [-5.0, -2.5]}
    assert AdaptationResult.load(path) == result
    assert result.final_return == -2.5


def test_adapt_ood_function_equals_method():
    env_kwargs = dict(task=[1.0, 0.0], seed=4)
    first = adapt_ood(small_model("rl2"), nav_env("rl2", **env_kwargs), "in_context", 100, n_eval_trials=2, seed=1)
    second = small_model("rl2").adapt_ood(nav_env("rl2", **env_kwargs), "in_context", 100, n_eval_trials=2)
    assert first.curve.returns[0] == pytest.approx(second.curve.returns[0])


@pytest.mark.slow
def test_varibad_gradient_adaptation_beats_in_context_out_of_distribution(tmp_path):
    # Meta-trained on goals to the left, adapted to a goal on the right (paper section 4.2, navigation).
    th.manual_seed(0)
    train_env = make_meta_vec_env(NAV, split="left", n_envs=8, seed=0, episodes_per_trial=2)
    model = VariBAD("MlpVariBADPolicy", train_env, seed=0, n_steps=200, batch_size=400, vae_precollect_frames=0)
    model.learn(48_000)
    model.save(tmp_path / "left")

    def test_env(seed):
        return make_meta_vec_env(NAV, task=[1.0, 0.0], n_envs=8, seed=seed, episodes_per_trial=2)

    budget = 96_000
    frozen = VariBAD.load(tmp_path / "left").adapt_ood(test_env(1), "in_context", budget, n_eval_trials=8, seed=0)
    gradient = VariBAD.load(tmp_path / "left").adapt_ood(
        test_env(1), "gradient", budget, eval_freq=8_000, n_eval_trials=8, seed=0
    )
    # In context the policy keeps walking left (about -157 per episode); gradient adaptation dips, then turns right.
    assert gradient.curve.frames[-1] == budget
    assert gradient.curve.returns[-1] > frozen.curve.returns[-1] + 25


def test_unknown_baseline_names_the_accepted_ones():
    from sb3_meta.adaptation import train_baseline

    with pytest.raises(ValueError, match="Unknown baseline 'oracle'; accepted: expert, scratch"):
        train_baseline("oracle", small_model("rl2"), nav_env("rl2", split="right"), 800)


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_baselines_start_from_an_untrained_copy(algorithm):
    from sb3_meta.adaptation import expert_baseline, init_return, scratch_baseline, untrained_copy

    model = small_model(algorithm)
    model.learn(800)
    trained = tensors(model)
    fresh = untrained_copy(model, seed=5)
    assert type(fresh) is type(model) and fresh.seed == 5 and fresh.n_envs == model.n_envs
    assert any(not th.equal(value, trained[name]) for name, value in tensors(fresh).items())
    assert {name: value.shape for name, value in tensors(fresh).items()} == {n: v.shape for n, v in trained.items()}
    expert = expert_baseline(model, nav_env(algorithm, task=[1.0, 0.0]), 800, eval_freq=800, n_eval_trials=2, seed=5)
    scratch = scratch_baseline(model, nav_env(algorithm, split="right"), 800, eval_freq=800, n_eval_trials=2, seed=5)
    assert (expert.mode, scratch.mode) == ("gradient", "cmt")
    assert init_return(expert) == expert.curve.returns[0]
    for name, value in tensors(model).items():  # the adapted model itself is left as it was
        th.testing.assert_close(value, trained[name], rtol=0, atol=0)


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_gradient_reset_trains_from_a_reinitialised_action_layer(algorithm):
    # GA+reset is gradient adaptation whose policy's action layer is initialised again first: its frame-0 evaluation
    # already sees the new layer, and the rest of the weights start from the meta-trained ones.
    runs, weights = {}, {}
    for mode in ("gradient", "gradient_reset"):
        model = small_model(algorithm)
        runs[mode] = model.adapt_ood(nav_env(algorithm, task=[0.0, -1.0]), mode, 800, n_eval_trials=2, seed=0)
        weights[mode] = tensors(model)
    reset = runs["gradient_reset"]
    assert reset.mode == "gradient_reset" and reset.task == [0.0, -1.0]
    # The runs are seeded alike: what differs is the reset (and what training did from it).
    action_layer = [name for name in weights["gradient"] if "action_net" in name]
    assert action_layer and any(
        not th.equal(weights["gradient"][n], weights["gradient_reset"][n]) for n in action_layer
    )
    if algorithm != "maml":  # MAML (zero biases) has a zero mean at the origin with either layer: it never moves
        assert reset.curve.returns[0] != runs["gradient"].curve.returns[0]
    # Both record the saturation of the actions at every evaluation.
    for result in runs.values():
        saturation = result.info["action_saturation"]
        assert saturation["frames"] == list(result.curve.frames)
        assert all(0 <= value <= 1 for value in saturation["clipped_fraction"])
        assert all(value <= 1 for value in saturation["mean_margin"])


def test_action_saturation_of_a_mean_beyond_the_bound():
    # A MAML policy whose mean is 2 for an action bound of 1, standard deviation 0.6: the env clips every sample above
    # 1, P(2 + 0.6 z > 1) = Phi(1 / 0.6), and the mean lies one half-width beyond the bound.
    model = small_model("maml")
    with th.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.fill_(2.0)
        model.policy.log_std.fill_(np.log(0.6))
    measured = action_saturation(model, nav_env("maml", task=[1.0, 0.0]), n_trials=2, seed=0)
    assert measured.clipped_fraction == pytest.approx(0.5 * (1 + math.erf(1 / 0.6 / math.sqrt(2))), rel=1e-5)
    assert measured.mean_margin == pytest.approx(-1.0, rel=1e-6)


def test_unknown_switch_target_is_named():
    model = small_model("rl2")
    with pytest.raises(ValueError, match="Unknown switch_to 'cmt'; accepted: gradient, gradient_reset"):
        model.adapt_ood(nav_env("rl2", task=[1.0, 0.0]), "auto", 1000, switch_to="cmt")
