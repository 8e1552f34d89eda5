"""A policy checkpoint directory: the three files every policy (ω-0 or a baseline) saves and loads.

    model.safetensors   the weights
    config.json         everything needed to rebuild the model ("format" names the policy family)
    norm_stats.json     the normalization statistics the policy was trained with

Shared by omega0.models.policy and omega0.models.baselines, so neither has to import the other
to read a directory.
"""

from __future__ import annotations

import json
from pathlib import Path

from omega0.errors import CheckpointError

WEIGHTS, CONFIG, NORM_STATS = "model.safetensors", "config.json", "norm_stats.json"


def read_checkpoint_config(directory: Path, kind: str) -> dict:
    """The parsed config.json of a checkpoint directory that must hold config, weights and norm stats."""
    for name in (CONFIG, WEIGHTS, NORM_STATS):
        if not (directory / name).is_file():
            raise CheckpointError(f"{directory}: {kind} checkpoint is missing {name!r}")
    try:
        return json.loads((directory / CONFIG).read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{directory / CONFIG}: not valid JSON: {exc}") from exc


__all__ = ["CONFIG", "NORM_STATS", "WEIGHTS", "CheckpointError", "read_checkpoint_config"]
