"""The simulator's SONIC-shaped latent controller: a motion codec and the Controller it drives.

SONIC (the paper's whole-body controller) takes a 64-D latent — 2 tokens x 32 dimensions,
each dimension quantized by FSQ — that encodes a short window of future whole-body
reference motion, and turns latent + proprioception into joint targets. The embedded
simulator has no SONIC, so this module learns a small stand-in with the same interface:

```
 reference window (W=10 frames x 33)     proprio (33)
   joints 29, vx, vy, yaw rate, height     joints 29, height, vx, vy, yaw rate
            │                                   │
            ▼                                   │
      encoder MLP ──► tanh ──► FSQ (32 levels) ─┤──► latent (2 x 32) in [-1, 1]
                                                ▼
                                  decoder MLP (latent 64 + proprio 33)
                                                │
                                                ▼
                       next WholeBodyTarget (joints 29, vx, vy, yaw rate, height)
```

Both networks work on the joint reference *relative to the current joint positions*
(ref - current) and on the base commands (vx, vy, yaw rate, height) as they are, normalized
by statistics of the training motions stored in the checkpoint; the decoder's joint output
is added back to the current joints. The latent therefore behaves like a short-horizon
motion command, which is what a policy predicts. (The base height is absolute because the
World sets the pelvis height from the legs with the feet on the floor, so the measured
height need not match the commanded one.)

Simplifications (stated): the decoder outputs kinematic targets that the World follows
(no torque-level tracking, no balance), and it sees only the current proprioception, not
SONIC's proprioception history. An auxiliary head (training only) reconstructs the whole
reference window from the latent, so the latent carries the upcoming motion, not just
the next frame.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from omega0.embodiment import LATENT_DIM, LATENT_TOKEN_DIM, LATENT_TOKENS, get_embodiment
from omega0.fileio import atomic_write, atomic_write_json
from omega0.registry import lookup
from omega0.sim.types import WholeBodyTarget

logger = logging.getLogger(__name__)

NUM_BODY_JOINTS = 29
FRAME_DIM = NUM_BODY_JOINTS + 4  # joints, vx, vy, yaw rate, base height (a WholeBodyTarget without hands)
PROPRIO_DIM = NUM_BODY_JOINTS + 4  # joints, base height, vx, vy, yaw rate (World.proprio order)
DEFAULT_DIR = Path(__file__).parent / "assets" / "controller"
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
FORMAT_VERSION = 1
# How an expert's (or a replayed motion's) reference window becomes the latent: the encoder's
# latent, or the decoder inverted from it (MotionCodec.invert_numpy).
LATENT_SOURCES = ("encode", "invert")
INVERT_ITERATIONS = 3  # measured: the error stops falling after 2 (the FSQ grid's rounding is the floor)
INVERT_DAMPING = 1e-3


@dataclass(frozen=True)
class MotionCodecConfig:
    """Sizes of the motion codec. The latent layout (2 x 32, FSQ levels) is SONIC's."""

    window: int = 10
    frame_dim: int = FRAME_DIM
    proprio_dim: int = PROPRIO_DIM
    tokens: int = LATENT_TOKENS
    token_dim: int = LATENT_TOKEN_DIM
    levels: int = 32
    hidden: int = 256
    depth: int = 2
    aux_window_weight: float = 0.1
    # Robustness and smoothness (training only; 0 = the original codec). latent_noise: std of
    # Gaussian noise added to the quantized latent the decoder sees, in latent units (the FSQ
    # step is 2 / (levels - 1) = 0.065), so that a policy's small errors decode to nearly the
    # intended motion. temporal_weight: weight of the squared difference between the
    # pre-quantization latents of consecutive frames, so that the latent changes slowly.
    latent_noise: float = 0.0
    temporal_weight: float = 0.0
    # True: the joint reference is encoded relative to the current joints (a motion command,
    # whose errors integrate when latents are replayed open loop). False: absolute joint
    # targets (each latent says where the joints should be; an error does not carry over).
    relative_joints: bool = True
    # The decoder's own width and depth (None: hidden, depth). A larger decoder can be trained under a
    # frozen encoder (`fit-controller --init DIR --decoder-only --decoder-hidden N`): the latents stay.
    decoder_hidden: int | None = None
    decoder_depth: int | None = None

    def __post_init__(self) -> None:
        if self.tokens * self.token_dim != LATENT_DIM:
            raise ValueError(f"latent must be {LATENT_DIM}-D, got {self.tokens} x {self.token_dim}")
        if self.levels < 2:
            raise ValueError(f"FSQ needs at least 2 levels, got {self.levels}")
        sizes = (self.window, self.hidden, self.depth, *(n for n in (self.decoder_hidden, self.decoder_depth)
                                                        if n is not None))
        if min(sizes) < 1:
            raise ValueError(f"window, hidden and depth must be positive: {self}")
        if self.latent_noise < 0 or self.temporal_weight < 0:
            raise ValueError(f"latent_noise and temporal_weight must be >= 0: {self}")
        if self.frame_dim != FRAME_DIM or self.proprio_dim != PROPRIO_DIM:
            raise ValueError(f"frame_dim and proprio_dim are fixed at {FRAME_DIM}/{PROPRIO_DIM}")

    @property
    def latent_dim(self) -> int:
        return self.tokens * self.token_dim

    def decoder_size(self) -> tuple[int, int]:
        """(width, depth) of the decoder MLP."""
        return (self.hidden if self.decoder_hidden is None else self.decoder_hidden,
                self.depth if self.decoder_depth is None else self.decoder_depth)


CODEC_PRESETS: dict[str, MotionCodecConfig] = {
    "tiny": MotionCodecConfig(hidden=32, depth=1),
    "sim": MotionCodecConfig(),
}


def get_codec_config(name: str) -> MotionCodecConfig:
    """Look a codec preset up by name; an unknown name suggests the closest one."""
    return lookup(CODEC_PRESETS, name, "codec preset")


def current_frame(proprio: torch.Tensor) -> torch.Tensor:
    """What a reference frame is taken relative to: the current joints, zero for the base dims."""
    j = NUM_BODY_JOINTS
    return torch.cat([proprio[..., :j], torch.zeros_like(proprio[..., j:])], dim=-1)


def proprio_to_frame(proprio: torch.Tensor) -> torch.Tensor:
    """Reorder proprio [joints, height, vx, vy, yaw] to the frame layout [joints, vx, vy, yaw, height]."""
    j = NUM_BODY_JOINTS
    return torch.cat([proprio[..., :j], proprio[..., j + 1 : j + 4], proprio[..., j : j + 1]], dim=-1)


class FSQ(nn.Module):
    """Finite scalar quantization (Mentzer et al. 2023) with a straight-through gradient.

    Each dimension is bounded by tanh to (-1, 1) and rounded to one of `levels` evenly
    spaced values in [-1, 1] (both ends included): value_k = 2k/(L-1) - 1, k = 0..L-1.
    """

    def __init__(self, levels: int) -> None:
        super().__init__()
        self.levels = levels

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        u = torch.tanh(h)
        q = self.quantize(u)
        return u + (q - u).detach()  # straight-through estimator

    def quantize(self, u: torch.Tensor) -> torch.Tensor:
        half = (self.levels - 1) / 2.0
        k = torch.round((u.clamp(-1.0, 1.0) + 1.0) * half)
        return k / half - 1.0

    def codes(self, q: torch.Tensor) -> torch.Tensor:
        """Integer level index 0..L-1 of each quantized value."""
        return torch.round((q + 1.0) * (self.levels - 1) / 2.0).long()

    def grid(self) -> torch.Tensor:
        return torch.linspace(-1.0, 1.0, self.levels)


def _mlp(inp: int, hidden: int, out: int, depth: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    d = inp
    for _ in range(depth):
        layers += [nn.Linear(d, hidden), nn.SiLU()]
        d = hidden
    layers.append(nn.Linear(d, out))
    return nn.Sequential(*layers)


class MotionCodec(nn.Module):
    """Encoder (reference window + proprio -> FSQ latent) and decoder (latent + proprio -> next target)."""

    def __init__(self, config: MotionCodecConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or MotionCodecConfig()
        W, F, P, D = config.window, config.frame_dim, config.proprio_dim, config.latent_dim
        self.encoder = _mlp(W * F + P, config.hidden, D, config.depth)
        self.fsq = FSQ(config.levels)
        dec_hidden, dec_depth = config.decoder_size()
        self.decoder = _mlp(D + P, dec_hidden, F, dec_depth)
        self.window_head = _mlp(D, config.hidden, W * F, 1)  # auxiliary, training only
        # Normalization of the relative reference (per window position) and of proprio.
        self.register_buffer("rel_mean", torch.zeros(W, F))
        self.register_buffer("rel_std", torch.ones(W, F))
        self.register_buffer("proprio_mean", torch.zeros(P))
        self.register_buffer("proprio_std", torch.ones(P))
        self.training_report: dict[str, Any] = {}

    # ----------------------------------------------------------------- core (torch, batched)
    def set_normalization(self, rel_mean, rel_std, proprio_mean, proprio_std, min_std: float = 1e-3) -> None:
        """Set the statistics (relative reference (W, 33), proprio (33,)); stds floored at min_std."""
        as_t = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float32)  # noqa: E731
        self.rel_mean.copy_(as_t(rel_mean))
        self.rel_std.copy_(as_t(rel_std).clamp_min(min_std))
        self.proprio_mean.copy_(as_t(proprio_mean))
        self.proprio_std.copy_(as_t(proprio_std).clamp_min(min_std))

    def _check(self, reference: torch.Tensor | None, proprio: torch.Tensor) -> None:
        c = self.config
        if proprio.shape[-1] != c.proprio_dim:
            raise ValueError(f"proprio must end in {c.proprio_dim} dims, got shape {tuple(proprio.shape)}")
        if reference is not None and tuple(reference.shape[-2:]) != (c.window, c.frame_dim):
            raise ValueError(
                f"reference window must be (..., {c.window}, {c.frame_dim}), got shape {tuple(reference.shape)}"
            )

    def anchor(self, proprio: torch.Tensor) -> torch.Tensor:
        """What the reference is encoded relative to: the current joints (relative_joints), else zero."""
        cur = current_frame(proprio)
        return cur if self.config.relative_joints else torch.zeros_like(cur)

    def encode_continuous(self, reference: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """Pre-quantization latent: (B, W, 33), (B, 33) -> (B, 64) unbounded."""
        self._check(reference, proprio)
        cur = self.anchor(proprio).unsqueeze(-2)  # (B, 1, 33)
        rel = (reference - cur - self.rel_mean) / self.rel_std  # (B, W, 33)
        p = (proprio - self.proprio_mean) / self.proprio_std  # (B, 33)
        x = torch.cat([rel.flatten(-2), p], dim=-1)  # (B, W*33 + 33)
        return self.encoder(x)

    def encode(self, reference: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """(B, W, 33) reference window, (B, 33) proprio -> (B, 64) quantized latent in [-1, 1]."""
        return self.fsq(self.encode_continuous(reference, proprio))

    def decode(self, latent: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """(B, 64) latent, (B, 33) proprio -> (B, 33) next frame [joints 29, vx, vy, yaw rate, height]."""
        self._check(None, proprio)
        if latent.shape[-1] != self.config.latent_dim:
            raise ValueError(f"latent must end in {self.config.latent_dim} dims, got {tuple(latent.shape)}")
        p = (proprio - self.proprio_mean) / self.proprio_std
        rel0 = self.decoder(torch.cat([latent, p], dim=-1)) * self.rel_std[0] + self.rel_mean[0]
        return self.anchor(proprio) + rel0

    def decode_window(self, latent: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """Auxiliary: (B, 64), (B, 33) -> (B, W, 33) the whole reference window as seen from proprio."""
        W, F = self.config.window, self.config.frame_dim
        rel = self.window_head(latent).view(*latent.shape[:-1], W, F)  # (B, W, 33)
        return self.anchor(proprio).unsqueeze(-2) + rel * self.rel_std + self.rel_mean

    def compute_loss(
        self,
        reference: torch.Tensor,
        proprio: torch.Tensor,
        next_reference: torch.Tensor | None = None,
        next_proprio: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Normalized MSE of the next frame, the weighted auxiliary window loss and, given the
        following frame's sample (next_reference, next_proprio), the weighted temporal term.

        With `config.latent_noise` > 0 the decoder and window head see the quantized latent
        plus Gaussian noise (the encoder still gets its straight-through gradient).
        """
        c = self.config
        h = self.encode_continuous(reference, proprio)
        z = self.fsq(h)
        if c.latent_noise > 0:
            z = z + c.latent_noise * torch.randn_like(z)
        p = (proprio - self.proprio_mean) / self.proprio_std
        cur = self.anchor(proprio).unsqueeze(-2)
        target = (reference - cur - self.rel_mean) / self.rel_std  # (B, W, 33)
        pred0 = self.decoder(torch.cat([z, p], dim=-1))  # (B, 33)
        W, F = c.window, c.frame_dim
        pred_w = self.window_head(z).view(-1, W, F)  # (B, W, 33)
        next_loss = (pred0 - target[:, 0]).square().mean()
        win_loss = (pred_w - target).square().mean()
        loss = next_loss + c.aux_window_weight * win_loss
        metrics = {"next_mse": next_loss.detach().item(), "window_mse": win_loss.detach().item()}
        if next_reference is not None and next_proprio is not None:
            u_next = torch.tanh(self.encode_continuous(next_reference, next_proprio))
            diff = (u_next - torch.tanh(h)).square().sum(-1).mean()  # per-frame latent change, squared
            loss = loss + c.temporal_weight * diff
            metrics["latent_diff_sq"] = diff.detach().item()
        metrics["loss"] = loss.detach().item()
        return loss, metrics

    # ------------------------------------------------------------- bounds and numpy helpers
    def latent_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high), each (64,): every latent the encoder emits lies on the FSQ grid in [low, high]."""
        d = self.config.latent_dim
        return -np.ones(d, dtype=np.float32), np.ones(d, dtype=np.float32)

    def latent_grid(self) -> np.ndarray:
        """The `levels` values each latent dimension can take."""
        return self.fsq.grid().numpy()

    @torch.no_grad()
    def encode_numpy(self, reference: np.ndarray, proprio: np.ndarray) -> np.ndarray:
        """(W, 33) or (B, W, 33), (33,) or (B, 33) -> float32 latent (64,) or (B, 64)."""
        ref = torch.as_tensor(np.asarray(reference, dtype=np.float32))
        pro = torch.as_tensor(np.asarray(proprio, dtype=np.float32))
        single = ref.dim() == 2
        if single:
            ref, pro = ref[None], pro[None]
        z = self.encode(ref, pro).numpy().astype(np.float32)
        return z[0] if single else z

    @torch.no_grad()
    def invert_numpy(self, reference: np.ndarray, proprio: np.ndarray, iterations: int = INVERT_ITERATIONS,
                     damping: float = INVERT_DAMPING) -> np.ndarray:
        """(W, 33), (33,) -> the latent (64,) on the FSQ grid whose decoded next frame is nearest the window's
        first frame, searched from the encoder's latent: damped Gauss-Newton steps of least norm on the
        decoder's normalized next-frame error (33 equations, 64 unknowns), each rounded to the grid; the
        best of those and the encoder's own latent.

        The encoder's latent is the codec's answer for the whole window; where the encoder fits a
        motion poorly (a workspace its training motions barely covered) its next frame can miss by
        many times the inverted one's (clean_bed: 0.05 rad per joint against 0.003). Deterministic.
        """
        if iterations < 0 or damping <= 0:
            raise ValueError(f"invert_numpy: iterations must be >= 0 and damping > 0, got {iterations}, {damping}")
        ref = torch.as_tensor(np.asarray(reference, dtype=np.float32))[None]
        pro = torch.as_tensor(np.asarray(proprio, dtype=np.float32))[None]
        self._check(ref, pro)
        target = ((ref[:, 0] - self.anchor(pro) - self.rel_mean[0]) / self.rel_std[0])[0]  # (33,)
        p = ((pro - self.proprio_mean) / self.proprio_std)[0]

        def next_frame(u: torch.Tensor) -> torch.Tensor:  # normalized, as the decoder is trained
            return self.decoder(torch.cat([u, p]))

        u = torch.tanh(self.encode_continuous(ref, pro))[0]
        best = self.fsq.quantize(u)
        best_err = (next_frame(best) - target).square().mean()
        eye = damping * torch.eye(len(target))
        for _ in range(iterations):
            jac = torch.func.jacrev(next_frame)(u)  # (33, 64)
            u = (u + jac.T @ torch.linalg.solve(jac @ jac.T + eye, target - next_frame(u))).clamp(-1.0, 1.0)
            z = self.fsq.quantize(u)
            err = (next_frame(z) - target).square().mean()
            if err < best_err:
                best, best_err = z, err
        return best.numpy().astype(np.float32)

    @torch.no_grad()
    def decode_numpy(self, latent: np.ndarray, proprio: np.ndarray) -> np.ndarray:
        """(64,) or (B, 64), (33,) or (B, 33) -> float32 next frame (33,) or (B, 33)."""
        z = torch.as_tensor(np.asarray(latent, dtype=np.float32))
        pro = torch.as_tensor(np.asarray(proprio, dtype=np.float32))
        single = z.dim() == 1
        if single:
            z, pro = z[None], pro[None]
        out = self.decode(z, pro).numpy().astype(np.float32)
        return out[0] if single else out

    # ---------------------------------------------------------------------------- checkpoint
    def save(self, directory: str | os.PathLike, report: dict[str, Any] | None = None) -> Path:
        """Write model.safetensors + config.json atomically into `directory`."""
        from safetensors.torch import save_file  # lazy: torch only where tensors are needed

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        tensors = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
        meta = {
            "format_version": FORMAT_VERSION,
            "kind": "omega0.sim.MotionCodec",
            "config": asdict(self.config),
            "report": report if report is not None else self.training_report,
        }
        atomic_write(directory / WEIGHTS_FILE, lambda p: save_file(tensors, str(p)))
        atomic_write_json(directory / CONFIG_FILE, meta, indent=2)
        return directory

    @classmethod
    def load(cls, directory: str | os.PathLike) -> MotionCodec:
        """Load a codec saved by `save`; a missing or mismatching part fails loudly."""
        from safetensors.torch import load_file  # lazy: torch only where tensors are needed

        directory = Path(directory)
        cfg_path, w_path = directory / CONFIG_FILE, directory / WEIGHTS_FILE
        for p in (cfg_path, w_path):
            if not p.is_file():
                raise FileNotFoundError(f"motion codec checkpoint {directory}: missing {p.name}")
        try:
            meta = json.loads(cfg_path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{cfg_path}: not valid JSON ({exc})") from None
        if meta.get("kind") != "omega0.sim.MotionCodec" or meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"{cfg_path}: not a motion codec checkpoint of format {FORMAT_VERSION} "
                f"(kind={meta.get('kind')!r}, format_version={meta.get('format_version')!r})"
            )
        try:
            config = MotionCodecConfig(**meta["config"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{cfg_path}: bad codec config ({exc})") from None
        codec = cls(config)
        state = load_file(str(w_path))
        expected = set(codec.state_dict())
        missing, extra = expected - set(state), set(state) - expected
        if missing or extra:
            raise ValueError(f"{w_path}: tensors do not match the config (missing {sorted(missing)}, extra "
                             f"{sorted(extra)})")
        try:
            codec.load_state_dict(state)
        except RuntimeError as exc:
            raise ValueError(f"{w_path}: {exc}") from None
        codec.training_report = meta.get("report", {})
        codec.eval()
        return codec

    @classmethod
    def load_default(cls) -> MotionCodec:
        """The small checkpoint shipped in omega0/sim/assets/controller (`omega0 sim fit-controller`)."""
        return cls.load(DEFAULT_DIR)


def frames_from_targets(targets) -> np.ndarray:
    """A list of WholeBodyTarget -> (W, 33) reference window (hands dropped)."""
    return np.stack([np.asarray(t.to_vector(), dtype=np.float32)[:FRAME_DIM] for t in targets])


class SimLatentController:
    """The Controller contract over the simulator: step(latent 64, hand 2) -> 49-D state.

    Decodes latent + the world's current proprioception into the next WholeBodyTarget
    (hands from the command) and applies it to the World. Accepts a World or anything
    with a `.world` attribute (the HouseholdEnv).
    """

    fps = 30

    def __init__(self, env_or_world, codec: MotionCodec | None = None, embodiment: str = "g1_dex3") -> None:
        self._source = env_or_world  # an env rebuilds its World on reset: resolve it at each use
        self._world = None
        self.codec = codec if codec is not None else MotionCodec.load_default()
        self.codec.eval()
        self.embodiment = embodiment
        self._spec = get_embodiment(embodiment)
        self._low, self._high = self.codec.latent_bounds()
        self.last_target = None

    @property
    def world(self):
        if self._world is not None:
            return self._world
        return getattr(self._source, "world", self._source)

    @world.setter
    def world(self, world) -> None:
        self._world = world

    def reset(self, initial_state: np.ndarray | None = None) -> np.ndarray:
        """Start a new episode on the world as it is now (the env resets the layout)."""
        if initial_state is not None:
            initial_state = np.asarray(initial_state, dtype=np.float32)
            if initial_state.shape != (self._spec.state_dim,):
                raise ValueError(f"initial_state must be ({self._spec.state_dim},), got {initial_state.shape}")
            setter = getattr(self.world, "set_robot_state", None)
            if setter is None:  # the World resets to a layout's start pose, not to an arbitrary state
                raise NotImplementedError("this World cannot be set to an arbitrary robot state; reset the env instead")
            setter(initial_state)
        self.last_target = None
        return np.asarray(self.world.robot_state(), dtype=np.float32)

    def decode(self, latent: np.ndarray, hand: np.ndarray):
        """latent (64,) + hand (2,) -> the WholeBodyTarget the world will be given (no side effect)."""
        latent = np.asarray(latent, dtype=np.float32).reshape(-1)
        hand = np.asarray(hand, dtype=np.float32).reshape(-1)
        if latent.shape != (self.codec.config.latent_dim,) or hand.shape != (2,):
            raise ValueError(f"step expects latent (64,) and hand (2,), got {latent.shape} and {hand.shape}")
        if not (np.all(np.isfinite(latent)) and np.all(np.isfinite(hand))):
            raise ValueError("latent or hand command is not finite")
        latent = np.clip(latent, self._low, self._high)
        frame = self.codec.decode_numpy(latent, np.asarray(self.world.proprio(), dtype=np.float32))
        vec = np.concatenate([frame, np.clip(hand, 0.0, 1.0)]).astype(np.float64)
        return WholeBodyTarget.from_vector(vec)

    def step(self, latent: np.ndarray, hand: np.ndarray) -> np.ndarray:
        target = self.decode(latent, hand)
        self.world.apply_target(target)
        self.last_target = target
        return np.asarray(self.world.robot_state(), dtype=np.float32)
