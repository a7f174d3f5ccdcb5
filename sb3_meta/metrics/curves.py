"""Learning curves: what adaptation records and the consistency metrics read."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

#: Relative tolerance of "within the evaluation noise" (``within_noise``): an improvement up to 0.1% of the returns'
#: magnitude (taken as at least 1) is no learning, whatever standard error the evaluation carries.
LEARNT_NOTHING_TOLERANCE = 1e-3


def within_noise(improvement: float, first: float, best: float, first_stderr: float | None = None) -> bool:
    """
    Whether an improvement ``best - first`` of a curve is within the evaluation noise: at most the first evaluation's
    standard error (when recorded) and at most ``LEARNT_NOTHING_TOLERANCE * max(1, |first|, |best|)``, whichever is
    larger. The relative tolerance stands in for the noise when no standard error was recorded and keeps an exactly
    repeatable evaluation (standard error 0) from turning a rounding-sized improvement into learning; the 1 keeps it
    from vanishing for returns near 0 (sparse rewards).

    :param improvement: ``best - first``
    :param first: the first (untrained) evaluation return
    :param best: the best return
    :param first_stderr: the standard error of the first evaluation (``None``: not recorded)
    """
    tolerance = LEARNT_NOTHING_TOLERANCE * max(1.0, abs(first), abs(best))
    return improvement <= (tolerance if first_stderr is None else max(first_stderr, tolerance))


@dataclass(frozen=True)
class LearningCurve:
    """
    Evaluation returns along training: ``returns[i]`` was measured after ``frames[i]`` frames.

    :param frames: frames of training before each evaluation, non-decreasing, starting at the first evaluation
    :param returns: evaluation return at each of those frames
    :param stderrs: standard error of each of those evaluations (``None``: not recorded); the first one is the noise
        level of ``R_init`` when the curve is a baseline's
    """

    frames: tuple[float, ...]
    returns: tuple[float, ...]
    stderrs: tuple[float, ...] | None = None

    def __init__(
        self, frames: Iterable[float], returns: Iterable[float], stderrs: Iterable[float] | None = None
    ) -> None:
        frames_t, returns_t = tuple(float(f) for f in frames), tuple(float(r) for r in returns)
        if len(frames_t) == 0 or len(frames_t) != len(returns_t):
            raise ValueError(
                f"A learning curve needs as many frames as returns, at least one; got {len(frames_t)} frames "
                f"and {len(returns_t)} returns"
            )
        if any(later < earlier for earlier, later in itertools.pairwise(frames_t)):
            raise ValueError(f"Learning-curve frames must be non-decreasing, got {list(frames_t)}")
        if not all(math.isfinite(value) for value in frames_t + returns_t):
            raise ValueError("Learning-curve frames and returns must be finite")
        stderrs_t = None if stderrs is None else tuple(float(s) for s in stderrs)
        if stderrs_t is not None and (
            len(stderrs_t) != len(returns_t) or not all(math.isfinite(s) and s >= 0 for s in stderrs_t)
        ):
            raise ValueError(
                f"Learning-curve stderrs must be one finite, non-negative value per return ({len(returns_t)}), "
                f"got {list(stderrs_t)}"
            )
        object.__setattr__(self, "frames", frames_t)
        object.__setattr__(self, "returns", returns_t)
        object.__setattr__(self, "stderrs", stderrs_t)

    @classmethod
    def flat(cls, value: float, budget: float, stderr: float | None = None) -> LearningCurve:
        """
        The curve of an agent that does not learn (in-context adaptation): ``value`` at frame 0 and at ``budget``.

        :param stderr: the standard error of the evaluation, at both points (``None``: not recorded)
        """
        return cls([0.0, budget], [value, value], None if stderr is None else [stderr, stderr])

    def to_dict(self) -> dict[str, list[float]]:
        data = {"frames": list(self.frames), "returns": list(self.returns)}
        if self.stderrs is not None:
            data["stderrs"] = list(self.stderrs)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LearningCurve:
        return cls(data["frames"], data["returns"], data.get("stderrs"))

    def __len__(self) -> int:
        return len(self.frames)
