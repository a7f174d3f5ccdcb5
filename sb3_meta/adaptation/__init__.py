"""Out-of-distribution adaptation of meta-trained models: ``adapt_ood``, its adapter callback and its result."""

from sb3_meta.adaptation.adapt import adapt_ood, adaptation_env, check_adaptation_spaces
from sb3_meta.adaptation.baselines import (
    BASELINE_MODES,
    expert_baseline,
    init_return,
    scratch_baseline,
    train_baseline,
    untrained_copy,
)
from sb3_meta.adaptation.callbacks import AdaptationCallback, BestModelCallback
from sb3_meta.adaptation.result import AdaptationResult
from sb3_meta.common.curves import write_json_atomic
from sb3_meta.common.meta_algorithm import Adaptable
from sb3_meta.registry import ADAPTATION_MODES

__all__ = [
    "ADAPTATION_MODES",
    "BASELINE_MODES",
    "Adaptable",
    "AdaptationCallback",
    "AdaptationResult",
    "BestModelCallback",
    "adapt_ood",
    "adaptation_env",
    "check_adaptation_spaces",
    "expert_baseline",
    "init_return",
    "scratch_baseline",
    "train_baseline",
    "untrained_copy",
    "write_json_atomic",
]
