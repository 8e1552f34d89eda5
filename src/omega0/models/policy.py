"""Omega0Policy: frozen encoders -> joint predictor -> condition fusion -> action DiT.

Timing contract of one policy update (H = 25, execute K = 8, RTC prefix M):

    control step  t   t+1 ... t+7 | t+8 ... t+8+M-1 | ...        t+24
    observed      o_t, s_t, instruction (text features cached per instruction)
    predicted     a_t ............................................ a_{t+24}   (one chunk)
    executed      a_t ... a_{t+7}                                  (by the executor)
    next prefix                   | a_{t+8} .. a_{t+8+M-1}          (clean, kept exactly)

Cost per update: encoders and the predictor run ONCE; only the DiT runs per DDIM step.

Batch keys read by ``compute_loss`` (normalized STATE and ACTION, as OmegaDataset gives them
with norm_stats): ACTION (B,H,66), "action_is_pad" (B,H) optional, STATE (B,S) and either
precomputed "features.image", "features.text", "features.text_mask", "features.vlm",
"features.future", "features.future_mask" or the raw keys (view images, "task",
f"future.{view}", "future_is_pad"). Optional "rtc_prefix_len" (B,) long fixes M per example.

State: both entry points take the NORMALIZED state (``norm_stats.normalize_state``), as OmegaDataset
gives it with norm_stats and as the runtime's executor passes it (it normalizes each observation
once, with the checkpoint's norm stats, as CommandGuard denormalizes each command once). Both
train on / return NORMALIZED actions. The policy itself never normalizes or denormalizes.

View: optional "view", a (B,) long tensor of view indices (VIEW_INDEX: ego 0, exo 1, exo_depth 2),
as FrameViewDataset and the feature caches write it; without it each example gets the view mode's
choice for its task. Any other form is a ValueError.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from omega0.data.keys import ACTION, STATE, TASK, VIEW_KEYS, VIEW_NAMES
from omega0.embodiment import check_norm_stats, get_embodiment
from omega0.errors import CheckpointError
from omega0.fileio import atomic_write, atomic_write_json
from omega0.models.baselines import load_baseline
from omega0.models.checkpoint_dir import CONFIG, NORM_STATS, WEIGHTS, read_checkpoint_config
from omega0.models.config import Omega0Config
from omega0.models.diffusion import NoiseSchedule, prefix_mask, sample_rtc_prefix, x0_loss
from omega0.models.dit import ActionDiT, ConditionFusion, StateEncoder
from omega0.models.encoders import FrozenEncoders
from omega0.models.predictor import VIEW_INDEX, JointPredictor, PredictorShapes

log = logging.getLogger(__name__)

FORMAT = "omega0-policy"
FORMAT_VERSION = 1
FEATURE_KEYS = ("features.image", "features.text", "features.text_mask", "features.vlm")
VIEW_KEY_OF_INDEX = {VIEW_INDEX[VIEW_NAMES[k]]: k for k in VIEW_KEYS}  # predictor view index -> view key


def _norm_stats_class():
    from omega0.data.normalize import NormStats  # lazy: imported when a checkpoint's norm stats are read

    return NormStats


class Omega0Policy(nn.Module):
    def __init__(self, config: Omega0Config, norm_stats, vlm: nn.Module | None = None) -> None:
        super().__init__()
        self.config = config
        self.embodiment = get_embodiment(config.embodiment)
        self.norm_stats = norm_stats
        check_norm_stats(norm_stats, self.embodiment, "Omega0Policy")
        self.encoders = FrozenEncoders(config.encoders, image_encoder=config.image_encoder,
                                       use_vlm_prefix=config.use_vlm_prefix,
                                       use_video_queries=config.use_video_queries, vlm=vlm)
        enc = self.encoders
        wan_grid = enc.wan.grid if enc.wan is not None else (0, 0)
        shapes = PredictorShapes(
            horizon=config.horizon, img_dim=enc.image_dim, img_grid=enc.image_grid, img_cell=enc.image_cell,
            text_dim=enc.text_dim, vlm_dim=enc.vlm_dim, latent_channels=16,
            latent_grid=(config.latent_frames, *wan_grid) if config.use_video_queries else (0, 0, 0),
            latent_cell=enc.wan.cell if enc.wan is not None else 1.0,
        )
        self.predictor = JointPredictor(config.predictor, shapes)
        d = config.dit
        self.state_encoder = (StateEncoder(self.embodiment.state_dim, d.width, d.state_hidden)
                              if config.use_state else None)
        self.fusion = ConditionFusion(config.predictor.width, enc.text_dim, d.width, d.heads, d.fusion_depth,
                                      config.horizon, config.use_state, d.mlp_ratio)
        self.dit = ActionDiT(d, self.embodiment.action_dim, config.horizon)
        self.schedule = NoiseSchedule(config.diffusion)

    # ------------------------------------------------------------------ checks and inputs
    @property
    def device(self) -> torch.device:
        return self.dit.inp.weight.device

    def _view_keys(self, batch: Mapping, B: int) -> list[str]:
        """The view key of each example: batch "view" or, without it, the view mode's choice per task."""
        if "view" not in batch:
            return [self.config.view_for_task(t) for t in self._tasks(batch, B)]
        v = batch["view"]
        if not (torch.is_tensor(v) and v.dtype == torch.long and tuple(v.shape) == (B,)):
            raise ValueError(f'batch "view" must be a ({B},) long tensor of view indices {VIEW_INDEX}, got {v!r}')
        bad = [i for i in v.tolist() if i not in VIEW_KEY_OF_INDEX]
        if bad:
            raise ValueError(f'batch "view" has unknown view index {bad[0]}; known: {VIEW_INDEX}')
        return [VIEW_KEY_OF_INDEX[i] for i in v.tolist()]

    @staticmethod
    def _tasks(batch: Mapping, B: int) -> list[str]:
        if TASK not in batch:
            raise KeyError(f"batch has no {TASK!r} (instruction strings) and no precomputed features")
        t = batch[TASK]
        return [t] * B if isinstance(t, str) else list(t)

    def _gather_images(self, batch: Mapping, keys: list[str],
                       prefix: str = "") -> dict[str, tuple[list[int], torch.Tensor]]:
        """Group examples by view key: {key: (indices, images of those examples)}."""
        groups: dict[str, list[int]] = {}
        for i, k in enumerate(keys):
            groups.setdefault(k, []).append(i)
        out = {}
        for k, idx in groups.items():
            name = prefix + k
            if name not in batch:
                raise KeyError(f"batch has no {name!r}, the view chosen for examples {idx[:4]}...")
            x = torch.as_tensor(batch[name])
            out[k] = (idx, x[idx])
        return out

    def encode_observation(self, obs: Mapping, *, future: bool = False) -> dict[str, torch.Tensor]:
        """Features of a (batched) raw observation; present "features.*" keys are reused.

        Returns "features.image", "features.text", "features.text_mask", "view" and, as
        configured, "features.vlm" and (``future=True``) "features.future", "features.future_mask".
        """
        B = _batch_size(obs)
        keys = self._view_keys(obs, B)
        dev = self.device
        out: dict[str, torch.Tensor] = {"view": torch.tensor([VIEW_INDEX[VIEW_NAMES[k]] for k in keys], device=dev)}
        need_img = "features.image" not in obs
        need_vlm = self.encoders.vlm_prefix is not None and "features.vlm" not in obs
        need_fut = future and self.config.use_video_queries and "features.future" not in obs
        groups = self._gather_images(obs, keys) if (need_img or need_vlm or need_fut) else {}
        tasks = self._tasks(obs, B) if ("features.text" not in obs or need_vlm) else None
        if need_img:
            out["features.image"] = _per_view(groups, B, lambda k, idx, imgs: self.encoders.image(imgs.to(dev)))
        else:
            out["features.image"] = torch.as_tensor(obs["features.image"]).to(dev).float()
        if "features.text" in obs:
            out["features.text"] = torch.as_tensor(obs["features.text"]).to(dev).float()
            m = obs.get("features.text_mask")
            out["features.text_mask"] = (torch.ones(out["features.text"].shape[:2], dtype=torch.bool, device=dev)
                                         if m is None else torch.as_tensor(m).to(dev).bool())
        else:
            out["features.text"], out["features.text_mask"] = (x.to(dev) for x in self.encoders.text(tasks))
        if self.encoders.vlm_prefix is not None:
            if need_vlm:
                out["features.vlm"] = _per_view(groups, B, lambda k, idx, imgs: self.encoders.vlm(
                    out["view"][idx], imgs.to(dev), [tasks[i] for i in idx]))
            else:
                out["features.vlm"] = torch.as_tensor(obs["features.vlm"]).to(dev).float()
        if future and self.config.use_video_queries:
            if need_fut:
                fut = self._gather_images(obs, keys, prefix="future.")
                pad = obs.get("future_is_pad")

                def encode_future(k, idx, imgs):
                    p = None if pad is None else torch.as_tensor(pad)[idx]
                    return self.encoders.future(imgs.to(dev), fut[k][1].to(dev), p)

                out["features.future"], out["features.future_mask"] = _per_view(groups, B, encode_future)
            else:
                out["features.future"] = torch.as_tensor(obs["features.future"]).to(dev).float()
                m = obs.get("features.future_mask")
                out["features.future_mask"] = (
                    torch.ones(out["features.future"].shape[:3:2], dtype=torch.bool, device=dev) if m is None
                    else torch.as_tensor(m).to(dev).bool())
        return out

    # ------------------------------------------------------------------ the network
    def condition(self, feats: Mapping, state: torch.Tensor | None, *, video: bool = True):
        """Run the predictor and the fusion once: (cond tokens, cond mask, pooled, predicted latents)."""
        h_m, pred = self.predictor(feats["features.image"], feats["features.text"], feats["features.text_mask"],
                                   feats["view"], feats.get("features.vlm"), return_video=video)
        f_state = self.state_encoder(state) if self.state_encoder is not None else None
        cond, mask, pooled = self.fusion(h_m, feats["features.text"], feats["features.text_mask"], f_state)
        return cond, mask, pooled, pred

    def _state(self, batch: Mapping) -> torch.Tensor | None:
        """The batch's NORMALIZED state (B, S) on the policy's device; None without use_state."""
        if not self.config.use_state:
            return None
        state = torch.as_tensor(batch[STATE]).to(self.device).float()
        if state.shape[-1] != self.embodiment.state_dim:
            raise ValueError(f"batch {STATE!r} has dim {state.shape[-1]}; expected {self.embodiment.state_dim}")
        return state

    def compute_loss(self, batch: Mapping) -> tuple[torch.Tensor, dict[str, float]]:
        """L_action (or L_RTC with use_rtc) + λ_video L_video on a normalized training batch."""
        cfg = self.config
        dev = self.device
        z0 = torch.as_tensor(batch[ACTION]).to(dev).float()  # (B, H, A)
        B, H, A = z0.shape
        if H != cfg.horizon or A != self.embodiment.action_dim:
            raise ValueError(f"batch {ACTION!r} has shape {tuple(z0.shape)}; expected (B, {cfg.horizon}, "
                             f"{self.embodiment.action_dim})")
        feats = self.encode_observation(batch, future=True)
        cond, cmask, pooled, pred = self.condition(feats, self._state(batch))

        t = self.schedule.sample_timesteps(B, device=dev)
        z_t = self.schedule.add_noise(z0, torch.randn_like(z0), t)
        if cfg.use_rtc:
            M = batch.get("rtc_prefix_len")
            M = sample_rtc_prefix(B, cfg.rtc_max_prefix, H, device=dev) if M is None else torch.as_tensor(M).to(dev)
            clean = prefix_mask(M.long(), H)  # (B, H)
            z_t = torch.where(clean[..., None], z0, z_t)
        else:
            clean = torch.zeros(B, H, dtype=torch.bool, device=dev)
        x0_hat = self.dit(z_t, t, clean, cond, cmask, pooled)
        weight = ~clean
        if cfg.mask_action_pad and "action_is_pad" in batch:
            weight = weight & ~torch.as_tensor(batch["action_is_pad"]).to(dev).bool()
        l_act = x0_loss(x0_hat, z0, weight)
        metrics = {("loss_rtc" if cfg.use_rtc else "loss_action"): float(l_act.detach())}
        loss = l_act
        if cfg.use_video_queries:
            y = feats["features.future"]
            if tuple(y.shape[1:]) != tuple(pred.shape[1:]):
                raise ValueError(f"'features.future' has shape {tuple(y.shape)}; the predictor gives "
                                 f"{tuple(pred.shape)} (check future_frames and the Wan size)")
            w = feats["features.future_mask"].to(pred.dtype)[:, None, :, None, None]  # (B, 1, T', 1, 1)
            denom = (w.sum() * pred.shape[1] * pred.shape[3] * pred.shape[4]).clamp(min=1.0)
            l_vid = (((pred - y) ** 2) * w).sum() / denom
            loss = loss + cfg.lambda_video * l_vid
            metrics["loss_video"] = float(l_vid.detach())
        metrics["loss"] = float(loss.detach())
        if cfg.use_rtc:
            metrics["rtc_prefix_mean"] = float(clean.float().sum(1).mean())
        return loss, metrics

    @torch.no_grad()
    def sample_actions(self, observation: Mapping, prefix: torch.Tensor | None = None,
                       noise: torch.Tensor | None = None, steps: int | None = None) -> torch.Tensor:
        """A NORMALIZED action chunk (B, H, 66) for an observation with the NORMALIZED state (raw
        uint8 images or cached features, as in a batch; see the module docstring).

        ``prefix`` (B, M, 66) normalized clean frames, reproduced exactly; ``noise`` (B, H, 66), the
        DDIM start, makes the result deterministic (drawn from N(0, sample_noise_scale²) when None);
        ``steps`` DDIM steps (default config.diffusion.sample_steps).
        """
        obs = _batchify(observation)
        B = _batch_size(obs)
        dev = self.device
        feats = self.encode_observation(obs)
        cond, cmask, pooled, _ = self.condition(feats, self._state(obs), video=False)
        H, A = self.config.horizon, self.embodiment.action_dim
        if noise is None:
            noise = torch.randn(B, H, A, device=dev) * self.sample_noise_scale
        noise = torch.as_tensor(noise).to(dev).float()
        if noise.dim() == 2:
            noise = noise.unsqueeze(0)
        if tuple(noise.shape) != (B, H, A):
            raise ValueError(f"noise has shape {tuple(noise.shape)}; expected {(B, H, A)}")
        if prefix is not None:
            prefix = torch.as_tensor(prefix).to(dev).float()
            if prefix.dim() == 2:
                prefix = prefix.unsqueeze(0)
            if prefix.shape[1] == 0:
                prefix = None

        steps = self.config.diffusion.sample_steps if steps is None else steps
        # Condition-only work once per chunk: cross-attention keys/values, adaLN at every DDIM step.
        prepared = self.dit.prepare(cond, cmask, pooled, timesteps=self.schedule.ddim_timesteps(steps))

        def denoise(z, t, clean):
            return self.dit(z, t, clean, prepared=prepared)

        return self.schedule.ddim_sample(denoise, noise, steps=steps, prefix=prefix)

    def image_keys(self, task: str) -> tuple[str, ...]:
        """The camera views an observation for `task` (name or instruction) must carry: the one the
        view mode picks (the runtime reads, and a lazy simulator renders, only these)."""
        return (self.config.view_for_task(task),)

    def reset(self) -> None:
        """Start of an episode. The policy keeps no per-episode state (the RTC prefix lives in the
        executor; the text cache is keyed by instruction and stays valid), so this only logs."""
        log.debug("Omega0Policy.reset")

    @property
    def sample_noise_scale(self) -> float:
        """The sampling temperature this checkpoint is deployed with (config.diffusion)."""
        return self.config.diffusion.sample_noise_scale

    def encoder_fingerprints(self) -> dict[str, str]:
        return self.encoders.fingerprints()

    # ------------------------------------------------------------------ save / load
    def _saved_state(self) -> dict[str, torch.Tensor]:
        skip = ["encoders." + p for p in self.encoders.referenced_prefixes()]
        out, seen = {}, set()
        for k, v in self.state_dict().items():
            if any(k.startswith(s) for s in skip):
                continue
            ptr = (v.untyped_storage().data_ptr(), v.storage_offset(), tuple(v.shape)) if v.device.type != "meta" else k
            if ptr in seen:  # tied weights (T5's shared embedding) are stored once
                continue
            seen.add(ptr)
            out[k] = v.detach().cpu().contiguous()
        return out

    def save_pretrained(self, directory: str | os.PathLike) -> Path:
        """Write model.safetensors, config.json and norm_stats.json atomically into ``directory``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        meta = {
            "format": FORMAT, "version": FORMAT_VERSION, "config": self.config.to_dict(),
            "norm_stats_fingerprint": self.norm_stats.fingerprint(),
            "encoder_fingerprints": self.encoder_fingerprints(),
            "referenced_encoders": self.encoders.referenced_prefixes(),
        }
        atomic_write(d / WEIGHTS, lambda p: save_file(self._saved_state(), str(p), metadata={"format": FORMAT}))
        self.norm_stats.save(d / NORM_STATS)  # atomic itself
        atomic_write_json(d / CONFIG, meta, indent=2, sort_keys=True)
        return d

    @classmethod
    def from_pretrained(cls, directory: str | os.PathLike, *, vlm: nn.Module | None = None,
                        map_location: str | torch.device = "cpu") -> Omega0Policy:
        d = Path(directory)
        meta = read_checkpoint_config(d, "policy")
        if cls is Omega0Policy and isinstance(meta, dict) and meta.get("format") == "omega0-baseline":
            return load_baseline(d, map_location=map_location)  # ACT / Diffusion Policy, same directory layout
        if meta.get("format") != FORMAT or meta.get("version") != FORMAT_VERSION:
            raise CheckpointError(f"{d / CONFIG}: not an {FORMAT} v{FORMAT_VERSION} config "
                                  f"(format={meta.get('format')!r}, version={meta.get('version')!r})")
        try:
            config = Omega0Config.from_dict(meta["config"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{d / CONFIG}: bad model config: {exc}") from exc
        norm = _norm_stats_class().load(d / NORM_STATS)
        if norm.fingerprint() != meta.get("norm_stats_fingerprint"):
            raise CheckpointError(f"{d / NORM_STATS}: norm stats fingerprint {norm.fingerprint()} does not match "
                                  f"the one the policy was saved with ({meta.get('norm_stats_fingerprint')})")
        try:
            policy = cls(config, norm, vlm=vlm)
        except ValueError as exc:
            raise CheckpointError(f"{d}: {exc}") from exc
        tensors = load_file(str(d / WEIGHTS), device=str(map_location))
        expected = policy._saved_state()
        missing = sorted(set(expected) - set(tensors))
        unexpected = sorted(set(tensors) - set(expected))
        if missing or unexpected:
            raise CheckpointError(f"{d / WEIGHTS}: weights do not match the config: missing {missing[:5]}"
                                  f"{'...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}")
        bad = [k for k in expected if tuple(expected[k].shape) != tuple(tensors[k].shape)]
        if bad:
            k = bad[0]
            raise CheckpointError(f"{d / WEIGHTS}: {k} has shape {tuple(tensors[k].shape)}, "
                                  f"the config builds {tuple(expected[k].shape)}")
        policy.load_state_dict(tensors, strict=False)
        saved_fp = meta.get("encoder_fingerprints", {})
        now = policy.encoder_fingerprints()
        for name, fp in now.items():
            if saved_fp.get(name) != fp:
                raise CheckpointError(f"{d}: frozen encoder {name!r} has fingerprint {fp}, the policy was saved "
                                      f"with {saved_fp.get(name)} (different weights or config)")
        return policy.to(map_location)


def _per_view(groups: Mapping[str, tuple[list[int], torch.Tensor]], B: int, fn):
    """Run `fn(view key, indices, images)` once per view group and scatter its result(s) back to
    batch order: a (B, ...) tensor, or a tuple of them when `fn` returns a tuple."""
    outs = None
    for k, (idx, imgs) in groups.items():
        res = fn(k, idx, imgs)
        parts = res if isinstance(res, tuple) else (res,)
        if outs is None:
            outs = tuple(r.new_zeros(B, *r.shape[1:]) for r in parts)
        for o, r in zip(outs, parts, strict=True):
            o[idx] = r
    return outs if isinstance(res, tuple) else outs[0]


def _batch_size(obs: Mapping) -> int:
    for k in (ACTION, STATE, "features.image", *VIEW_KEYS):
        if k in obs:
            return int(torch.as_tensor(obs[k]).shape[0])
    if TASK in obs and not isinstance(obs[TASK], str):
        return len(obs[TASK])
    raise KeyError("cannot infer the batch size: no action, state, image or features in the batch")


def _batchify(obs: Mapping) -> dict:
    """Add the batch dimension to an unbatched observation (state (S,), image (H,W,3), task str)."""
    out = dict(obs)
    state = out.get(STATE)
    unbatched = state is not None and np.ndim(state) == 1
    if unbatched:
        out[STATE] = torch.as_tensor(np.asarray(state))[None]
        for k in VIEW_KEYS:
            if k in out:
                out[k] = torch.as_tensor(np.asarray(out[k]))[None]
        if isinstance(out.get(TASK), str):
            out[TASK] = [out[TASK]]
    else:
        for k in VIEW_KEYS:
            if k in out and not torch.is_tensor(out[k]):
                out[k] = torch.as_tensor(np.asarray(out[k]))
    return out
