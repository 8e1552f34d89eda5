"""omega0: the open implementation of ω-0, a latent predictive world-action model
for humanoid whole-body loco-manipulation."""

__version__ = "0.1.0"
