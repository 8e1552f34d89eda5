"""The ω-0 model: frozen backbone adapters, joint video-action latent predictor, action DiT.

    from omega0.models import Omega0Policy, Omega0Config, get_config

    policy = Omega0Policy(get_config("sim"), norm_stats)
    loss, metrics = policy.compute_loss(batch)                                           # normalized state
    actions = policy.sample_actions(observation, prefix=None, noise=None, steps=None)  # (B, H, 66) normalized
    # (observation: normalized state, as in a batch; the runtime's executor normalizes it)
"""

from omega0.models.config import PRESETS, Omega0Config, get_config
from omega0.models.diffusion import DiffusionConfig, NoiseSchedule
from omega0.models.policy import CheckpointError, Omega0Policy

__all__ = ["PRESETS", "CheckpointError", "DiffusionConfig", "NoiseSchedule", "Omega0Config", "Omega0Policy",
           "get_config"]
