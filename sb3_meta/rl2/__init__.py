"""RL²: in-context adaptation by a recurrent policy trained on trials."""

from sb3_meta.rl2.policies import MlpRL2Policy, RL2Policy
from sb3_meta.rl2.rl2 import RL2

__all__ = ["RL2", "MlpRL2Policy", "RL2Policy"]
