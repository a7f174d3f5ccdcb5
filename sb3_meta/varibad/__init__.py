"""VariBAD (Zintgraf et al. 2020): recurrent PPO on the posterior of a VAE belief model."""

from sb3_meta.varibad.buffers import TrialBatch, TrialBuffer
from sb3_meta.varibad.policies import MlpVariBADPolicy, VariBADPolicy
from sb3_meta.varibad.vae import VariBADVAE
from sb3_meta.varibad.varibad import VariBAD

__all__ = ["MlpVariBADPolicy", "TrialBatch", "TrialBuffer", "VariBAD", "VariBADPolicy", "VariBADVAE"]
