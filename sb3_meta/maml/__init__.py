"""MAML-TRPO on SB3 policies."""

from sb3_meta.maml.baseline import LinearFeatureBaseline
from sb3_meta.maml.maml import MAML
from sb3_meta.maml.objective import MetaObjective
from sb3_meta.maml.policies import MlpPolicy

__all__ = ["MAML", "LinearFeatureBaseline", "MetaObjective", "MlpPolicy"]
