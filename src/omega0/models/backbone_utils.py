"""Helpers shared by the frozen backbone adapters: local-dir checks, preprocessing, fingerprints."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

DEPTH_MAX_MM = 4000.0  # depth (uint16 mm) is clipped to [0, 4 m] and scaled to [0, 1]


def require_files(local_dir: str | Path, what: str, *groups: tuple[str, ...]) -> Path:
    """Check that ``local_dir`` holds one file of each group; raise naming the first missing one."""
    root = Path(local_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{what}: local weights directory {str(root)!r} does not exist (no model hub here)")
    for alternatives in groups:
        if not any((root / name).is_file() for name in alternatives):
            names = " or ".join(repr(n) for n in alternatives)
            raise FileNotFoundError(f"{what}: {str(root)!r} is missing {names}")
    return root


def images_to_float(images: torch.Tensor) -> torch.Tensor:
    """uint8 RGB (B, H, W, 3) or uint16 depth in mm (B, H, W) -> float (B, 3, H, W) in [0, 1].

    Depth is clipped to DEPTH_MAX_MM, scaled to [0, 1] and replicated to 3 channels so that the
    RGB backbones can encode the exo depth view (a simplification: no depth-specific backbone).
    """
    if images.dim() == 3:  # depth (B, H, W)
        x = images.float().clamp(0, DEPTH_MAX_MM) / DEPTH_MAX_MM
        return x.unsqueeze(1).expand(-1, 3, -1, -1)  # (B, 3, H, W)
    if images.dim() != 4 or images.shape[-1] != 3:
        raise ValueError(f"expected uint8 images (B, H, W, 3) or depth (B, H, W); got shape {tuple(images.shape)}")
    if images.dtype == torch.uint8:
        x = images.float() / 255.0
    else:
        x = images.float()
    return x.permute(0, 3, 1, 2)  # (B, 3, H, W)


def resize(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


def stable_config(config: dict) -> dict:
    """A backbone config without process- or location-dependent entries.

    Drops private keys (diffusers' ``_use_default_values`` is a list built from a set, whose
    order changes between processes; ``_name_or_path`` is where the weights happened to be)
    and the library version stamp.
    """
    return {k: v for k, v in config.items() if not k.startswith("_") and k != "transformers_version"}


def fingerprint(module: nn.Module | None, meta: dict) -> str:
    """sha256 over the adapter's description (class, config) and every weight tensor's bytes."""
    h = hashlib.sha256(json.dumps(meta, sort_keys=True, default=str).encode())
    if module is not None:
        hash_weights(h, module)
    return h.hexdigest()[:16]


def hash_weights(h, module: nn.Module) -> None:
    """Feed every tensor of `module`'s state dict (name, dtype, shape, bytes; by name) into the hash `h`."""
    for name, t in sorted(module.state_dict().items()):
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        if t.device.type == "meta":
            h.update(b"meta")
            continue
        h.update(t.detach().to("cpu").contiguous().view(torch.uint8).numpy().tobytes())


def freeze(module: nn.Module) -> nn.Module:
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module
