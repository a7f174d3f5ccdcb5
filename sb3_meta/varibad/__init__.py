"""VariBAD (Zintgraf et al. 2020): recurrent PPO on the posterior of a VAE belief model."""

from sb3_meta.varibad.policies import MlpVariBADPolicy, VariBADPolicy
from sb3_meta.varibad.vae import TrialBatch, TrialBuffer, VariBADVAE
from sb3_meta.varibad.varibad import VARIBAD_PRESETS, VariBAD

__all__ = ["VARIBAD_PRESETS", "MlpVariBADPolicy", "TrialBatch", "TrialBuffer", "VariBAD", "VariBADPolicy", "VariBADVAE"]
