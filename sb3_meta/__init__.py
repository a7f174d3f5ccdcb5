"""sb3-meta: meta-reinforcement learning and out-of-distribution adaptation for Stable-Baselines3."""

from sb3_meta import envs
from sb3_meta.consistency.metrics import consistency_rate, consistency_score
from sb3_meta.maml import MAML
from sb3_meta.rl2 import RL2
from sb3_meta.varibad import VariBAD
from sb3_meta.version import __version__

__all__ = ["MAML", "RL2", "VariBAD", "__version__", "consistency_rate", "consistency_score", "envs"]
