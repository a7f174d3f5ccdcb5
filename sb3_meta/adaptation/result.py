"""``AdaptationResult``: what an adaptation run measured, with a JSON round trip written atomically."""

from __future__ import annotations

import json
import pathlib
from dataclasses import asdict, dataclass, field
from typing import Any

from sb3_meta.common.files import write_json_atomic
from sb3_meta.metrics import LearningCurve


@dataclass
class AdaptationResult:
    """
    The learning curve of an adaptation (or of a from-scratch baseline) and what it was run on.

    :param curve: evaluation return (mean return of an episode of a trial; of an episode for MAML) against frames of
        adaptation, from frame 0 to the budget; flat for in-context adaptation
    :param episode_returns: at each evaluation, the mean return of each episode index within the trial
    :param mode: ``"in_context"``, ``"gradient"``, ``"cmt"`` or ``"auto"``
    :param budget: the adaptation budget in frames
    :param algorithm: the algorithm's class name
    :param env_id: the env id adapted on
    :param split: the task split adapted on (its name, or the task space's repr)
    :param task: the single test task (``"gradient"``), or ``None``
    :param seed: the seed of the adaptation run
    :param info: anything else worth keeping (wall time, frames actually used...; for ``"auto"``, ``info["auto"]``:
        ``switched``, ``switch_trial``, ``in_context_frames``, the per-trial ``statistics`` and their
        ``statistic_names``, the ``running_statistic``, the ``threshold`` and the ``false_alarm_rate``)
    :param switch_frame: ``"auto"`` only: the frame of the curve at which gradient adaptation started (``None``: it
        did not switch, or another mode); a figure marks it on the curve
    :param success_curve: the success rate at the same evaluations, on envs that report success (Meta-World); ``None``
        on others
    """

    curve: LearningCurve
    episode_returns: list[list[float]]
    mode: str
    budget: int
    algorithm: str
    env_id: str | None = None
    split: str | None = None
    task: list[float] | None = None
    seed: int | None = None
    info: dict[str, Any] = field(default_factory=dict)
    switch_frame: float | None = None
    success_curve: LearningCurve | None = None

    @property
    def final_return(self) -> float:
        """The last evaluation's return."""
        return self.curve.returns[-1]

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["curve"] = self.curve.to_dict()
        # Only where success was measured: results on envs without it keep their layout.
        data.pop("success_curve")
        if self.success_curve is not None:
            data["success_curve"] = self.success_curve.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AdaptationResult:
        fields = dict(data)
        fields["curve"] = LearningCurve.from_dict(fields["curve"])
        if fields.get("success_curve") is not None:
            fields["success_curve"] = LearningCurve.from_dict(fields["success_curve"])
        return cls(**fields)

    def save(self, path: str | pathlib.Path) -> None:
        """Write the result as JSON, atomically."""
        write_json_atomic(path, self.to_dict())

    @classmethod
    def load(cls, path: str | pathlib.Path) -> AdaptationResult:
        with open(path) as file:
            return cls.from_dict(json.load(file))
