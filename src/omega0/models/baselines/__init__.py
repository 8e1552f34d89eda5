"""The paper's classical imitation-learning baselines as omega0 policies: ACT and Diffusion Policy.

    from omega0.models.baselines import get_baseline_config, make_baseline, load_baseline

    policy = make_baseline("act", get_baseline_config("act", "sim"), norm_stats)
    loss, metrics = policy.compute_loss(batch)               # normalized batch, raw uint8 images
    chunk = policy.sample_actions(observation, prefix=None, noise=None, steps=None)  # (B, H, 66) normalized
                                                             # (observation: normalized state, as in a batch)
    policy.save_pretrained(d); load_baseline(d)              # Omega0Policy.from_pretrained(d) too

Both read the raw camera frame of one view (default ego) and the robot state, predict the
same 66-D normalized action chunk of ω-0's horizon and run unchanged through the runtime's
executor (`omega0 eval rollout --policy checkpoint --checkpoint DIR`). They are trained by
`omega0 train stage3 --policy act|dp` (omega0.training.baselines).
"""

from __future__ import annotations

from omega0.models.baselines.act import ACTConfig, ACTPolicy, get_act_config
from omega0.models.baselines.common import BASELINES, FORMAT, BaselinePolicy
from omega0.models.baselines.dp import DiffusionPolicy, DPConfig, get_dp_config
from omega0.registry import lookup

_CONFIGS = {"act": get_act_config, "dp": get_dp_config}


def get_baseline_config(kind: str, preset: str, **overrides):
    """The named preset ("tiny", "sim", "full") of baseline `kind` ("act" or "dp")."""
    return lookup(_CONFIGS, kind, "baseline policy")(preset, **overrides)


def make_baseline(kind: str, config, norm_stats) -> BaselinePolicy:
    return lookup(BASELINES, kind, "baseline policy")(config, norm_stats)


def load_baseline(directory, *, map_location="cpu") -> BaselinePolicy:
    """A saved ACT or Diffusion Policy checkpoint (the class is named in its config.json)."""
    return BaselinePolicy.from_pretrained(directory, map_location=map_location)


__all__ = ["ACTConfig", "ACTPolicy", "BASELINES", "BaselinePolicy", "DPConfig", "DiffusionPolicy", "FORMAT",
           "get_baseline_config", "load_baseline", "make_baseline"]
