"""The policy update as one ONNX graph, and the backend that runs it with ONNX Runtime.

What the graph holds (one update, batch 1, every DDIM step unrolled):

    image (1, H, W, 3) uint8 -> image encoder (V-JEPA) -> predictor (video branch as inference
    runs it, no latent head) + state encoder -> condition fusion -> DiT.prepare (cross-attention
    keys/values, the adaLN modulation of every DDIM step) -> `steps` x [clean prefix in, DiT,
    DDIM update] -> clean prefix in -> actions (1, H, A), normalized

Inputs: "image" uint8 (1, H, W, 3) (the view the task uses), "view" int64 (1,), "text" float
(1, L, D) and "text_mask" bool (1, L) (the instruction's T5 features: computed once per
instruction by the checkpoint's text encoder in PyTorch, as the policy caches them, padded with
masked tokens to the encoder's max_length), "state"
float (1, S) normalized, "noise" float (1, H, A) (the DDIM start), "prefix" float (1, H, A)
(the RTC prefix in its first M frames, anything after) and "clean" bool (1, H) (True on the
first M frames). The DDIM coefficients of the exported step count come from the float64
schedule, as `NoiseSchedule.ddim_sample` takes them; z[:, :M] = prefix is `where(clean, prefix, z)`.

The export directory holds `policy_update.onnx`, `export.json` (what was exported, the
checkpoint's fingerprints) and the checkpoint's own files (config, norm stats, weights: the
text encoder and the norm stats come from there), so it is itself a checkpoint directory:
`omega0 serve policy --checkpoint OUT --backend onnx`. Parity with PyTorch on the shipped
policy: tests/export/test_onnx.py (max |diff| <= 1e-4).
"""

from __future__ import annotations

import json
import logging
import shutil
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from omega0.data.keys import STATE, TASK, VIEW_KEYS, VIEW_NAMES
from omega0.errors import CheckpointError
from omega0.models import Omega0Policy
from omega0.models.policy import _batch_size, _batchify
from omega0.models.predictor import VIEW_INDEX

log = logging.getLogger(__name__)

GRAPH = "policy_update.onnx"
META = "export.json"
FORMAT = "omega0-onnx-update"
FORMAT_VERSION = 1
OPSET = 17
INPUTS = ("image", "view", "text", "text_mask", "state", "noise", "prefix", "clean")


class UpdateGraph(nn.Module):
    """One policy update of an Omega0Policy as a traceable module (see the module docstring)."""

    def __init__(self, policy, steps: int) -> None:
        super().__init__()
        if policy.config.diffusion.eta != 0:
            raise ValueError(f"only a deterministic sampler (eta = 0) is exported; this policy has eta = "
                             f"{policy.config.diffusion.eta}")
        if policy.encoders.vlm_prefix is not None:
            raise ValueError("a policy with a VLM prefix is not exported (the prefix runs a VLM per observation)")
        self.policy = policy
        self.steps = int(steps)
        self.coefs = policy.schedule.ddim_coefficients(self.steps, 0.0)

    def forward(self, image, view, text, text_mask, state, noise, prefix, clean):
        p = self.policy
        feats = {"features.image": p.encoders.image(image), "features.text": text, "features.text_mask": text_mask,
                 "view": view}
        cond, cmask, pooled, _ = p.condition(feats, state if p.config.use_state else None, video=False)
        prepared = p.dit.prepare(cond, cmask, pooled, timesteps=[t for t, *_ in self.coefs])
        keep = clean[..., None]  # (1, H, 1)
        z = noise
        for t, c_z, c_x0, _ in self.coefs:
            z = torch.where(keep, prefix, z)
            x0 = p.dit.denoise(z, None, clean, prepared, prepared["mod"][int(t)])
            z = torch.add(x0 * c_x0, z, alpha=c_z)
        return torch.where(keep, prefix, z)


def example_inputs(policy, image_size: tuple[int, int], text_len: int, view_key: str | None = None,
                   seed: int = 0) -> dict[str, torch.Tensor]:
    """Inputs of the graph's shapes (random image, state, noise; an RTC prefix of 3 frames)."""
    g = torch.Generator().manual_seed(seed)
    H, A = policy.config.horizon, policy.embodiment.action_dim
    view_key = view_key or policy.config.default_view
    clean = torch.zeros(1, H, dtype=torch.bool)
    clean[:, :3] = True
    return {
        "image": torch.randint(0, 256, (1, *image_size, 3), dtype=torch.uint8, generator=g),
        "view": torch.tensor([VIEW_INDEX[VIEW_NAMES[view_key]]], dtype=torch.long),
        "text": torch.randn(1, text_len, policy.encoders.text_dim, generator=g),
        "text_mask": torch.ones(1, text_len, dtype=torch.bool),
        "state": torch.randn(1, policy.embodiment.state_dim, generator=g),
        "noise": torch.randn(1, H, A, generator=g),
        "prefix": torch.randn(1, H, A, generator=g),
        "clean": clean,
    }


def export_onnx(checkpoint: str | Path, out: str | Path, *, steps: int | None = None,
                image_size: tuple[int, int] | None = None, overwrite: bool = False) -> Path:
    """Export the checkpoint's policy update to ``out`` (see the module docstring); returns ``out``."""
    src, out = Path(checkpoint), Path(out)
    if out.resolve() == src.resolve():
        raise ValueError("--out must be another directory than --checkpoint")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty (pass --overwrite to replace it)")
    policy = Omega0Policy.from_pretrained(src).eval()
    steps = policy.config.diffusion.sample_steps if steps is None else int(steps)
    if image_size is None:
        crop = policy.encoders.image_grid[0] * _image_patch(policy)
        image_size = (crop, crop)
    text_len = _text_len(policy)
    graph = UpdateGraph(policy, steps).eval()
    inputs = example_inputs(policy, image_size, text_len)
    out.mkdir(parents=True, exist_ok=True)
    for name in ("config.json", "norm_stats.json", "model.safetensors"):
        shutil.copyfile(src / name, out / name)

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's notes on shape checks it bakes in (shapes are fixed here)
        torch.onnx.export(graph, tuple(inputs[k] for k in INPUTS), str(out / GRAPH), input_names=list(INPUTS),
                          output_names=["actions"], opset_version=OPSET, dynamo=False, do_constant_folding=True)
    meta = {"format": FORMAT, "version": FORMAT_VERSION, "graph": GRAPH, "steps": steps,
            "image_size": list(image_size), "text_len": text_len, "horizon": policy.config.horizon,
            "action_dim": policy.embodiment.action_dim, "inputs": list(INPUTS), "opset": OPSET,
            "source_checkpoint": str(src), "encoder_fingerprints": policy.encoder_fingerprints(),
            "norm_stats_fingerprint": policy.norm_stats.fingerprint(), "torch": torch.__version__}
    (out / META).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    log.info("exported %s (%d DDIM steps, image %dx%d) to %s", src, steps, *image_size, out / GRAPH)
    return out


def _image_patch(policy) -> int:
    img = policy.encoders._image
    patch = getattr(img, "patch", None)
    if patch is None:
        raise ValueError(f"cannot tell the image size of encoder {type(img).__name__}; pass --image-size")
    return int(patch)


def _text_len(policy) -> int:
    """The text encoder's token cap: the graph takes every instruction padded to it (masked)."""
    return int(policy.encoders.text_encoder.config.max_length)


class OnnxPolicy:
    """An exported policy update run by ONNX Runtime, with Omega0Policy's runtime interface
    (`sample_actions`, `norm_stats`, `image_keys`, `reset`, `config`, `sample_noise_scale`).

    The instruction's text features come from the checkpoint's PyTorch text encoder (once per
    instruction, cached); everything else of the update runs in the graph.
    """

    backend = "onnx"

    def __init__(self, directory: str | Path, *, threads: int | None = None) -> None:
        import onnxruntime as ort  # lazy: onnxruntime only for ONNX policies

        d = Path(directory)
        meta_path = d / META
        if not meta_path.is_file():
            raise CheckpointError(f"{d}: no {META}; export one with `omega0 export onnx --checkpoint CKPT --out {d}`")
        meta = json.loads(meta_path.read_text())
        if meta.get("format") != FORMAT or meta.get("version") != FORMAT_VERSION:
            raise CheckpointError(f"{meta_path}: not an {FORMAT} v{FORMAT_VERSION} export")
        self.meta = meta
        self.torch_policy = Omega0Policy.from_pretrained(d).eval()  # text encoder, config, norm stats
        if self.torch_policy.encoder_fingerprints() != meta["encoder_fingerprints"]:
            raise CheckpointError(f"{d}: the checkpoint's encoders differ from the exported graph's; export again")
        self.config = self.torch_policy.config
        self.norm_stats = self.torch_policy.norm_stats
        self.embodiment = self.torch_policy.embodiment
        opts = ort.SessionOptions()
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        n = threads if threads is not None else torch.get_num_threads()
        opts.intra_op_num_threads = max(int(n), 1)
        opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(d / meta["graph"]), opts, providers=["CPUExecutionProvider"])
        self._text: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def load(cls, directory: str | Path, **kw) -> OnnxPolicy:
        return cls(directory, **kw)

    # --------------------------------------------------------------- Omega0Policy's runtime interface
    @property
    def sample_noise_scale(self) -> float:
        return self.config.diffusion.sample_noise_scale

    def image_keys(self, task: str) -> tuple[str, ...]:
        return self.torch_policy.image_keys(task)

    def reset(self) -> None:
        log.debug("OnnxPolicy.reset")

    def eval(self) -> OnnxPolicy:
        return self

    def _text_features(self, task: str) -> tuple[np.ndarray, np.ndarray]:
        if task not in self._text:
            if len(self._text) >= 256:  # a server's clients choose the instructions: bound the cache
                self._text.clear()
            with torch.no_grad():
                f, m = self.torch_policy.encoders.text([task])
            L = int(self.meta["text_len"])
            if f.shape[1] > L:
                raise ValueError(f"the text encoder gives {f.shape[1]} tokens; the graph was exported for {L}")
            # padded to the graph's length with masked tokens: no valid token attends to them and
            # the pooled condition skips them, as in PyTorch
            ft, mt = np.zeros((1, L, f.shape[2]), np.float32), np.zeros((1, L), bool)
            ft[:, : f.shape[1]], mt[:, : f.shape[1]] = f.float().numpy(), m.bool().numpy()
            self._text[task] = (ft, mt)
        return self._text[task]

    def sample_actions(self, observation, prefix=None, noise=None, steps: int | None = None) -> torch.Tensor:
        """A NORMALIZED chunk (B, H, A), as Omega0Policy.sample_actions (raw uint8 images, the
        NORMALIZED state); the graph runs once per example (it was exported at batch 1)."""
        if steps is not None and int(steps) != int(self.meta["steps"]):
            raise ValueError(f"this graph was exported for {self.meta['steps']} DDIM steps, asked for {steps} "
                             f"(export again with --steps {steps})")
        obs = _batchify(observation)
        B = _batch_size(obs)
        if TASK not in obs:
            raise KeyError(f"observation has no {TASK!r}")
        tasks = [obs[TASK]] * B if isinstance(obs[TASK], str) else list(obs[TASK])
        if "view" in obs:
            inv = {VIEW_INDEX[VIEW_NAMES[k]]: k for k in VIEW_KEYS}
            views = [inv[int(v)] for v in torch.as_tensor(obs["view"]).reshape(-1).tolist()]
        else:
            views = [self.config.view_for_task(t) for t in tasks]
        H, A = int(self.meta["horizon"]), int(self.meta["action_dim"])
        state = torch.as_tensor(obs[STATE]).float().reshape(B, -1).numpy()
        if noise is None:
            noise = torch.randn(B, H, A) * self.sample_noise_scale
        noise = torch.as_tensor(noise).float()
        noise = (noise[None] if noise.dim() == 2 else noise).numpy()
        if noise.shape != (B, H, A):
            raise ValueError(f"noise has shape {noise.shape}; expected {(B, H, A)}")
        pre = np.zeros((B, H, A), np.float32)
        clean = np.zeros((B, H), bool)
        if prefix is not None:
            pm = torch.as_tensor(prefix).float()
            pm = pm[None] if pm.dim() == 2 else pm
            M = pm.shape[1]
            if pm.shape[0] != B or pm.shape[2] != A or M > H:
                raise ValueError(f"RTC prefix has shape {tuple(pm.shape)}; expected ({B}, M <= {H}, {A})")
            pre[:, :M] = pm.numpy()
            clean[:, :M] = True
        want = tuple(self.meta["image_size"])
        names = {i.name for i in self.session.get_inputs()}
        out = np.empty((B, H, A), np.float32)
        for b in range(B):
            if views[b] not in obs:
                raise KeyError(f"observation has no {views[b]!r}, the view for {tasks[b]!r}")
            image = torch.as_tensor(obs[views[b]])[b : b + 1]
            if image.dtype != torch.uint8 or image.dim() != 4 or tuple(image.shape[1:3]) != want:
                raise ValueError(f"the ONNX backend takes uint8 images (B, {want[0]}, {want[1]}, 3), got "
                                 f"{tuple(image.shape)} {image.dtype} (export with --image-size for another size)")
            text, text_mask = self._text_features(tasks[b])
            feeds = {"image": image.numpy(), "view": np.array([VIEW_INDEX[VIEW_NAMES[views[b]]]], np.int64),
                     "text": text, "text_mask": text_mask, "state": state[b : b + 1], "noise": noise[b : b + 1],
                     "prefix": pre[b : b + 1], "clean": clean[b : b + 1]}
            (out[b],) = self.session.run(None, {k: v for k, v in feeds.items() if k in names})[0]
        return torch.from_numpy(out)


def check_parity(directory: str | Path, seed: int = 0, task: str = "pick up the apple and place it into the basket"
                 ) -> float:
    """max |ONNX - PyTorch| of one update (random image and state, a 3-frame RTC prefix)."""
    policy = OnnxPolicy(directory)
    x = example_inputs(policy.torch_policy, tuple(policy.meta["image_size"]), int(policy.meta["text_len"]), seed=seed)
    key = policy.config.view_for_task(task)
    obs = {key: x["image"], STATE: x["state"], TASK: [task]}
    prefix = x["prefix"][:, :3]
    a = policy.sample_actions(obs, prefix=prefix, noise=x["noise"])
    with torch.no_grad():
        b = policy.torch_policy.sample_actions(obs, prefix=prefix, noise=x["noise"], steps=int(policy.meta["steps"]))
    return float((a - b).abs().max())


def load_policy(checkpoint: str | Path, backend: str = "torch", *, threads: int | None = None):
    """The policy of a checkpoint directory for the runtime: PyTorch (Omega0Policy.from_pretrained)
    or the ONNX export in it (`backend="onnx"`: OnnxPolicy)."""
    if backend == "onnx":
        return OnnxPolicy(checkpoint, threads=threads)
    if backend != "torch":
        raise ValueError(f"unknown backend {backend!r}; known: torch, onnx")

    return Omega0Policy.from_pretrained(checkpoint).eval()
