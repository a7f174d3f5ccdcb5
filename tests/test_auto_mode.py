"""mode="auto": the detector's statistics and test, the calibration and its round trip, the switch, the result."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_meta import RL2
from sb3_meta.adaptation import AdaptationResult, CalibrateOODCallback, OODCalibration, adapt_ood, detect
from sb3_meta.adaptation.auto import (
    SCALE_FLOOR,
    conformal_threshold,
    first_alarm,
    robust_center_scale,
    running_statistic,
)
from sb3_meta.cli import main
from sb3_meta.common.evaluation import discounted_return_to_go
from sb3_meta.common.presets import load_zoo_hyperparams, make_env, make_model
from sb3_meta.envs import make_meta_vec_env
from sb3_meta.registry import ADAPT_OOD_MODES, ADAPTATION_MODES, AUTO_MODE
from tests.helpers import NAV, SMALL, ZOO, nav_env, small_model, tensors

ALGORITHMS = ["rl2", "varibad", "maml"]


def test_running_statistic_on_known_values():
    scores = np.array([[1.0, -2.0], [3.0, 0.0], [-1.0, 8.0]])
    # Running means: column 0: 1, 2, 1; column 1: -2, -1, 2; the larger per trial.
    np.testing.assert_allclose(running_statistic(scores), [1.0, 2.0, 2.0])
    with pytest.raises(ValueError, match="shape"):
        running_statistic(np.zeros(3))


def test_first_alarm_counts_trials_from_one_and_honours_min_trials():
    running = np.array([0.5, 3.0, 1.0, 4.0])
    assert first_alarm(running, 2.0) == 2
    assert first_alarm(running, 2.0, min_trials=3) == 4
    assert first_alarm(running, 5.0) is None


def test_conformal_threshold_is_the_conformal_order_statistic():
    maxima = np.array([5.0, 1.0, 3.0, 2.0, 4.0, 9.0, 7.0, 6.0, 8.0, 0.0])
    # n = 10, alpha = 0.2: k = ceil(11 * 0.8) = 9, the 9th smallest of 0..9 is 8.
    assert conformal_threshold(maxima, 0.2) == 8.0
    # alpha = 1 / 11: k = 10, the largest.
    assert conformal_threshold(maxima, 1 / 11) == 9.0
    with pytest.raises(ValueError, match="at least 19 held-in tasks"):
        conformal_threshold(maxima, 0.05)
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        conformal_threshold(maxima, 1.5)


def test_robust_center_scale_and_its_floor():
    values = np.array([[1.0, 7.0], [2.0, 7.0], [4.0, 7.0]])
    center, scale = robust_center_scale(values)
    np.testing.assert_allclose(center, [2.0, 7.0])
    # MAD of column 0: median(|[-1, 0, 2]|) = 1; column 1 is constant: the floor, relative to |center| = 7.
    np.testing.assert_allclose(scale, [1.4826, SCALE_FLOOR * 7.0])


def test_discounted_return_to_go():
    np.testing.assert_allclose(discounted_return_to_go(np.array([1.0, 0.0, 2.0]), 0.5), [1.5, 1.0, 2.0])


def test_auto_is_an_adapt_ood_mode_but_no_study_mode():
    assert AUTO_MODE in ADAPT_OOD_MODES and AUTO_MODE not in ADAPTATION_MODES


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_statistics_shape_and_repeatability(algorithm):
    model = small_model(algorithm)
    env = nav_env(algorithm, n_envs=2, task=[0.0, 1.0])
    first = model.ood_statistics(env, 3, seed=5)
    assert first.values.shape == (3, len(model.ood_statistic_names)) and np.isfinite(first.values).all()
    assert first.frames.shape == (3,) and (first.frames > 0).all()
    # Common random numbers: the same trials again; another seed, other (sampled) trials.
    np.testing.assert_array_equal(model.ood_statistics(env, 3, seed=5).values, first.values)
    assert not np.array_equal(model.ood_statistics(env, 3, seed=6).values, first.values)


def test_rl2_negative_return_is_the_trial_return():
    model = small_model("rl2")
    statistics = model.ood_statistics(nav_env("rl2", task=[0.0, 1.0]), 2, seed=0).values
    # Navigation rewards are negative distances: the negative return is positive, the value error non-negative.
    assert (statistics[:, 0] > 0).all() and (statistics[:, 1] >= 0).all()


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_calibration_round_trip_through_save_and_load(algorithm, tmp_path):
    model = small_model(algorithm)
    calibration = model.calibrate_ood(n_tasks=4, max_trials=2, false_alarm_rate=0.2, seed=0)
    assert calibration.split == "left" and calibration.statistic_names == model.ood_statistic_names
    # n = 4, alpha = 0.2: k = ceil(5 * 0.8) = 4, the largest held-in maximum.
    assert calibration.threshold == max(calibration.held_in_maxima)
    model.save(tmp_path / "model.zip")
    loaded = SMALL[algorithm][0].load(tmp_path / "model.zip")
    assert OODCalibration.from_dict(loaded.ood_calibration) == calibration
    # The same seed gives the same calibration.
    assert small_model(algorithm).calibrate_ood(n_tasks=4, max_trials=2, false_alarm_rate=0.2, seed=0) == calibration


def test_calibrate_callback_calibrates_at_the_end_of_learn():
    model = small_model("rl2")
    model.learn(400, callback=CalibrateOODCallback(n_tasks=2, max_trials=1, false_alarm_rate=0.4, seed=0))
    assert OODCalibration.from_dict(model.ood_calibration).max_trials == 1


def test_calibration_errors():
    model = small_model("rl2")
    with pytest.raises(ValueError, match=r"\[0.167, 1\) for 5 held-in tasks"):
        model.calibrate_ood(n_tasks=5, false_alarm_rate=0.05)
    with pytest.raises(ValueError, match="min_trials \\(3\\) must be at most max_trials \\(2\\)"):
        model.calibrate_ood(n_tasks=4, max_trials=2, min_trials=3, false_alarm_rate=0.2)
    with pytest.raises(ValueError, match="not pinned"):
        model.calibrate_ood(n_tasks=4, false_alarm_rate=0.2, env=nav_env("rl2", task=[1.0, 0.0]))


def test_auto_without_calibration_calibrates_on_the_meta_training_split(tmp_path):
    # The checkpoint knows its meta-training split: auto mode calibrates there first (seeded), and save() keeps it.
    model = small_model("rl2")
    result = model.adapt_ood(nav_env("rl2", task=[1.0, 0.0]), AUTO_MODE, 1000, n_eval_trials=2, seed=3)
    assert result.info["auto"]["calibrated_now"]
    calibration = OODCalibration.from_dict(model.ood_calibration)
    assert calibration.split == model.meta_env["split"] and len(calibration.held_in_maxima) == 20
    assert calibration == small_model("rl2").calibrate_ood(seed=3)
    model.save(tmp_path / "model.zip")
    loaded = RL2.load(tmp_path / "model.zip")
    assert OODCalibration.from_dict(loaded.ood_calibration) == calibration
    again = loaded.adapt_ood(nav_env("rl2", task=[1.0, 0.0]), AUTO_MODE, 1000, n_eval_trials=2, seed=3)
    assert not again.info["auto"]["calibrated_now"]
    # A model that does not record its meta-training env cannot be calibrated for the user: the error names the call.
    unrecorded = small_model("rl2")
    unrecorded.meta_training_env = None
    with pytest.raises(ValueError, match=r"calibrate_ood\(seed=...\)"):
        unrecorded.adapt_ood(nav_env("rl2", task=[1.0, 0.0]), AUTO_MODE, 1000)


def test_auto_needs_a_pinned_task_and_a_calibration_of_its_algorithm():
    model = small_model("rl2")
    model.calibrate_ood(n_tasks=2, max_trials=1, false_alarm_rate=0.4, seed=0)
    with pytest.raises(
        ValueError, match="mode='auto' switches to gradient adaptation, which trains on a single test task"
    ):
        model.adapt_ood(nav_env("rl2", split="up"), AUTO_MODE, 1000)
    other = small_model("varibad")
    other.set_ood_calibration(OODCalibration.from_dict(model.ood_calibration))
    with pytest.raises(ValueError, match="made for RL2"):
        other.adapt_ood(nav_env("varibad", task=[1.0, 0.0]), AUTO_MODE, 1000)


def with_threshold(model, threshold: float) -> None:
    """Set the calibrated threshold, to force a switch (-inf) or none (+inf) on an untrained model."""
    calibration = OODCalibration.from_dict(model.ood_calibration)
    model.set_ood_calibration(OODCalibration(**{**calibration.to_dict(), "threshold": threshold}))


class CountSteps(BaseCallback):
    def _on_step(self) -> bool:
        return True

    def _on_training_start(self) -> None:
        self.start = self.model.num_timesteps


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_switch_runs_gradient_adaptation_for_the_rest_of_the_budget(algorithm):
    model = small_model(algorithm)
    model.calibrate_ood(n_tasks=2, max_trials=3, min_trials=2, false_alarm_rate=0.4, seed=0)
    with_threshold(model, -np.inf)
    before, counter = tensors(model), CountSteps()
    result = model.adapt_ood(
        nav_env(algorithm, task=[0.0, -1.0]), AUTO_MODE, 2000, n_eval_trials=2, seed=0, callback=counter
    )
    record = result.info["auto"]
    # The first trial the test may switch after is min_trials: the frames of two trials.
    assert record["switched"] and record["switch_trial"] == 2
    assert result.switch_frame == record["in_context_frames"] > 0
    assert result.curve.frames[0] == 0 and result.curve.frames[1] == result.switch_frame
    assert result.curve.frames[-1] >= 2000 and result.info["frames"] == result.curve.frames[-1]
    # The callback ran in the gradient phase, on the rest of the budget only.
    assert counter.n_calls > 0 and model.num_timesteps <= 2000 - result.switch_frame + 400
    assert any(not th.equal(before[name], value) for name, value in tensors(model).items())


@pytest.mark.parametrize("algorithm", ["rl2", "maml"])
def test_no_switch_keeps_the_weights_and_the_flat_in_context_curve(algorithm):
    model = small_model(algorithm)
    model.calibrate_ood(n_tasks=2, max_trials=2, false_alarm_rate=0.4, seed=0)
    with_threshold(model, np.inf)
    before = tensors(model)
    env = nav_env(algorithm, task=[0.0, -1.0])
    result = model.adapt_ood(env, AUTO_MODE, 5000, n_eval_trials=2, seed=0)
    in_context = model.adapt_ood(env, "in_context", 5000, n_eval_trials=2, seed=0)
    assert not result.info["auto"]["switched"] and result.switch_frame is None
    assert result.curve == in_context.curve
    assert all(th.equal(before[name], value) for name, value in tensors(model).items())
    assert len(result.info["auto"]["running_statistic"]) == 2


def test_auto_result_json_round_trip(tmp_path):
    model = small_model("rl2")
    model.calibrate_ood(n_tasks=2, max_trials=2, false_alarm_rate=0.4, seed=0)
    with_threshold(model, -np.inf)
    result = adapt_ood(model, nav_env("rl2", task=[0.0, -1.0]), AUTO_MODE, 1000, n_eval_trials=2, seed=0)
    result.save(tmp_path / "result.json")
    loaded = AdaptationResult.load(tmp_path / "result.json")
    assert loaded == result and loaded.switch_frame == result.switch_frame
    assert json.loads((tmp_path / "result.json").read_text())["info"]["auto"]["threshold"] is not None


def test_cli_calibrate_then_adapt_auto(tmp_path, capsys):
    path = tmp_path / "rl2.zip"
    small_model("rl2").save(path)
    output = tmp_path / "auto.json"
    arguments = ["--mode", "auto", "--budget", "1000", "--eval-trials", "2", "-o", str(output)]
    # Without a calibration adapt calibrates on the checkpoint's meta-training split first.
    assert main(["adapt", str(path), "--split", "up", *arguments]) == 0
    assert AdaptationResult.load(output).info["auto"]["calibrated_now"]
    options = ["--n-tasks", "2", "--max-trials", "1", "--false-alarm-rate", "0.4"]
    assert main(["calibrate", str(path), *options]) == 0
    assert main(["adapt", str(path), "--split", "up", *arguments]) == 0
    result = AdaptationResult.load(output)
    assert result.mode == AUTO_MODE and result.task is not None and "switched" in result.info["auto"]
    assert not result.info["auto"]["calibrated_now"]


@pytest.mark.slow
def test_trained_rl2_does_not_switch_held_in_and_switches_out_of_distribution():
    # The RL² row of benchmarks/experiments/auto_mode.py (seed 0, 1e5 frames of meta-training on the right quarter, 19
    # held-in tasks, 3 trials, false-alarm rate 0.05): its in-distribution tasks and its left-quarter tasks.
    th.set_num_threads(1)
    hyperparams = load_zoo_hyperparams(ZOO / "rl2.yml", NAV)
    model = make_model("rl2", hyperparams, make_env(hyperparams, NAV, "right", 0), 0)
    model.learn(100_000)
    model.calibrate_ood(n_tasks=19, max_trials=3, false_alarm_rate=0.05, seed=0)
    for split, tasks_seed, switches in [("right", 1000, False), ("left", 1002, True)]:
        space = make_meta_vec_env(NAV, split=split, n_envs=1).get_attr("task_space", indices=[0])[0]
        rng = np.random.default_rng(tasks_seed)
        for index in range(3):
            env = make_env(hyperparams, NAV, split, 0, [float(x) for x in space.sample(rng)])
            detection = detect(model, env, seed=2000 + index)
            assert detection.switched == switches, (split, index, detection.running, detection.threshold)
            assert not switches or detection.switch_trial <= 2


def test_auto_can_switch_to_gradient_adaptation_with_the_reset():
    model = small_model("rl2")
    model.calibrate_ood(n_tasks=2, max_trials=2, min_trials=1, false_alarm_rate=0.4, seed=0)
    with_threshold(model, -np.inf)
    env = nav_env("rl2", task=[0.0, -1.0])
    result = model.adapt_ood(env, AUTO_MODE, 1600, n_eval_trials=2, seed=0, switch_to="gradient_reset")
    assert result.info["auto"]["switched"] and result.info["auto"]["switch_to"] == "gradient_reset"
    # The saturation of the gradient phase, on the curve's frames from the switch on.
    assert result.info["action_saturation"]["frames"] == list(result.curve.frames[1:])
