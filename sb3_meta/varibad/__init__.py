"""VariBAD (Zintgraf et al. 2020): recurrent PPO on the posterior of a VAE belief model."""
