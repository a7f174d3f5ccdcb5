"""The cost of a study before it runs: job counts, frames and core-hours from measured speeds."""

from __future__ import annotations

import pytest

from sb3_meta.consistency.estimate import Speed, calibrate, estimate_study, estimate_table, update_frames
from sb3_meta.consistency.study import StudySpec
from tests.helpers import small_spec

NAV = "sb3_meta/PointNav-v0"


def test_estimate_from_given_speeds():
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    speeds = {("rl2", NAV): Speed(1000.0, 2.0), ("maml", NAV): Speed(500.0, 4.0)}
    rows = {(row.algorithm, row.kind): row for row in estimate_study(spec, speeds)}
    # rl2 per seed: 2 meta-trainings of 1000 frames with 5 evaluations of 2 s each: 2 * (1 + 10) s.
    assert rows["rl2", "meta_train"].n_jobs == 2 and rows["rl2", "meta_train"].frames == 2000
    assert rows["rl2", "meta_train"].core_hours == pytest.approx(2 * (1000 / 1000 + 5 * 2.0) / 3600)
    # 12 adaptations: 8 of 500 frames (gradient, cmt's budget is multi_task 1000) and 4 in context, one evaluation.
    adapt = rows["rl2", "adapt"]
    assert adapt.n_jobs == 12 and adapt.frames == 4 * 500 + 4 * 1000
    expected = 4 * (0.5 + 10) + 4 * (1 + 10) + 4 * 2.0
    assert adapt.core_hours == pytest.approx(expected / 3600)
    assert rows["maml", "expert"].core_hours == pytest.approx(2 * (500 / 500 + 5 * 4.0) / 3600)
    table = estimate_table(list(rows.values()), n_workers=2)
    assert table.splitlines()[0].split() == ["algorithm", "kind", "jobs", "frames", "core-hours"]
    assert "on 2 cores" in table


def test_update_frames():
    assert update_frames("maml", {"meta_batch_size": 10, "fast_batch_size": 10}, NAV) == 10 * 10 * 100 * 2
    assert update_frames("rl2", {"n_envs": 16, "n_steps": 600}, NAV) == 9600


def test_calibration_measures_this_machine():
    hyperparams = {"policy": "MlpRL2Policy", "n_envs": 2, "n_steps": 100, "batch_size": 100}
    hyperparams["env_kwargs"] = {"episodes_per_trial": 2}
    speed = calibrate("rl2", {**hyperparams, "policy_kwargs": "dict(hidden_size=16)"}, NAV, "left", 2)
    assert speed.frames_per_second > 100 and 0 < speed.seconds_per_evaluation < 60
