"""Test-wide settings: one torch thread per process (more made reference implementations several times slower here)."""

import torch

torch.set_num_threads(1)
