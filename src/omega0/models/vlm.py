"""The whole-body action VLM (paper §Stage 1): Qwen3-VL predicting FAST action tokens.

    prompt  = [<|view_v|>, image o_t^v, instruction l, <|feat_0..N-1|>]
    target  = [<|action_start|>, FAST(a_{t:t+H}) as <|a_i|> tokens, <|action_end|>]
    L_vlm   = next-token cross-entropy on the target positions only

`ActionVLM` wraps `transformers.Qwen3VLForConditionalGeneration` with the added tokens
(omega0.models.vlm_processor), and offers the four verbs the other stages use:

- `compute_loss(batch) -> (loss, metrics)`            Stage-1 training (shared trainer)
- `generate_actions(view, images, instructions)`      constrained decoding -> (B, H, 66) chunks
- `features(view, images, instructions) -> (B, N, D)`  the prefix f_vlm for Stages 2-3
- `fingerprint() -> str`                               hash of config, tokenizers and weights

Built from a local Qwen3-VL-2B-Instruct directory (`from_pretrained(dir, fast_tokenizer=...)`),
from a saved Stage-1 checkpoint (`from_pretrained(ckpt_dir)`), or fully offline with a tiny
random config (`ActionVLM.tiny()`), for tests. LoRA (peft) is an option (`lora_rank > 0`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from omega0.data.keys import ACTION, TASK, VIEW_KEYS, VIEW_NAMES
from omega0.fileio import atomic_write, atomic_write_json, atomic_write_text
from omega0.models.backbone_utils import hash_weights, require_files
from omega0.models.vlm_backbone import apply_lora, init_new_rows, tiny_backbone
from omega0.models.vlm_config import (  # noqa: F401 (the presets re-exported)
    _LORA_TARGETS,
    VLM_PRESETS,
    ActionVLMConfig,
    get_vlm_config,
)
from omega0.models.vlm_processor import (
    IGNORE_INDEX,
    ActionVLMProcessor,
    SpecialIds,
    add_action_tokens,
    build_image_processor,
    build_tiny_text_tokenizer,
    special_ids,
)
from omega0.tokenizer.fast import FastTokenizer, FastTokenizerConfig
from omega0.tokenizer.synthetic import smooth_chunks

logger = logging.getLogger(__name__)

CHECKPOINT_CONFIG = "vlm_config.json"
CHECKPOINT_FORMAT = "omega0.action_vlm"
CHECKPOINT_VERSION = 1
VIEW_IDS = {"ego": 0, "exo": 1, "exo_depth": 2}  # the view token / policy "view" convention
# Files a local Qwen3-VL directory must hold (one of each group).
_QWEN_FILES = (
    ("config.json",),
    ("model.safetensors", "model.safetensors.index.json"),
    ("tokenizer.json",),
    ("tokenizer_config.json",),
    ("preprocessor_config.json",),
)


@dataclass
class ActionPrediction:
    """Decoded generation: NORMALIZED chunks (B, H, 66), a malformed flag per row, the FAST ids."""

    chunks: torch.Tensor
    malformed: torch.Tensor  # (B,) bool: no <|action_end|> within the cap, or the FAST decode was malformed
    tokens: list[list[int]] = field(default_factory=list)


class _AllowOnly:
    """Logits processor: every id outside `allowed` gets -inf (generation stays in the action vocabulary)."""

    def __init__(self, allowed: list[int]) -> None:
        self.allowed = torch.tensor(sorted(set(allowed)), dtype=torch.long)

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        mask = torch.full_like(scores, float("-inf"))
        idx = self.allowed.to(scores.device)
        mask[:, idx] = 0.0
        return scores + mask


class ActionVLM(nn.Module):
    """Qwen3-VL + FAST action tokens + view tokens + N readout tokens. See the module docstring."""

    def __init__(
        self,
        config: ActionVLMConfig,
        fast_tokenizer: FastTokenizer,
        backbone,  # Qwen3VLForConditionalGeneration, vocabulary already covering the text tokenizer
        text_tokenizer,
        image_processor,
        init_new_tokens: bool = True,
    ) -> None:
        super().__init__()
        self.config = config
        self.fast = fast_tokenizer
        add_action_tokens(text_tokenizer, fast_tokenizer.vocab_size, config.feature_tokens)
        self.ids: SpecialIds = special_ids(text_tokenizer, fast_tokenizer.vocab_size, config.feature_tokens)
        self.text_tokenizer = text_tokenizer
        self.processor = ActionVLMProcessor(text_tokenizer, image_processor, self.ids)
        new_ids = [*self.ids.action_ids, self.ids.action_start, self.ids.action_end, *self.ids.view, *self.ids.feature]
        if backbone.get_input_embeddings().num_embeddings < len(text_tokenizer):
            backbone.resize_token_embeddings(len(text_tokenizer), mean_resizing=False)
        if init_new_tokens:
            init_new_rows(backbone, new_ids)
        if config.lora_rank > 0:
            apply_lora(backbone, config, new_ids)
        elif config.freeze_vision:
            for p in backbone.model.visual.parameters():
                p.requires_grad_(False)
        self.backbone = backbone
        self._new_ids = new_ids

    # ------------------------------------------------------------------ construction
    @classmethod
    def tiny(cls, fast_tokenizer: FastTokenizer | None = None, **overrides) -> ActionVLM:
        """A tiny random Qwen3-VL built offline (tokenizer, image processor and config), for tests.

        Without `fast_tokenizer`, one is fitted on smooth synthetic chunks (H=25, vocab 512).
        """
        return cls.build(get_vlm_config("tiny", **overrides), fast_tokenizer)

    @classmethod
    def build(cls, config: ActionVLMConfig, fast_tokenizer: FastTokenizer | None = None) -> ActionVLM:
        """From a config: the tiny random backbone, or the local Qwen3-VL dir in `backbone_dir`."""
        if config.backbone_dir is not None:
            if fast_tokenizer is None:
                raise ValueError("ActionVLM.build from a Qwen3-VL dir needs fast_tokenizer= (a fitted FastTokenizer)")
            return cls._from_qwen_dir(config.backbone_dir, config, fast_tokenizer)
        if fast_tokenizer is None:
            fast_tokenizer = _synthetic_fast_tokenizer()
        text_tok = build_tiny_text_tokenizer()
        add_action_tokens(text_tok, fast_tokenizer.vocab_size, config.feature_tokens)
        image_processor = build_image_processor(config.image_size, config.patch_size, config.merge_size)
        backbone = tiny_backbone(config, text_tok)
        return cls(config, fast_tokenizer, backbone, text_tok, image_processor)

    @classmethod
    def from_pretrained(
        cls,
        local_dir: str | os.PathLike,
        fast_tokenizer: FastTokenizer | None = None,
        config: ActionVLMConfig | None = None,
    ) -> ActionVLM:
        """A Stage-1 checkpoint (a dir with vlm_config.json) or a local Qwen3-VL-2B-Instruct dir.

        For a Qwen3-VL dir, `fast_tokenizer` is required and `config` defaults to the "full" preset.
        """
        root = Path(local_dir)
        if not root.is_dir():
            raise FileNotFoundError(f"action VLM: directory {str(root)!r} does not exist (no model hub here)")
        if (root / CHECKPOINT_CONFIG).is_file():
            return cls._from_checkpoint(root)
        if fast_tokenizer is None:
            raise ValueError(f"action VLM: {str(root)!r} is a Qwen3-VL dir (no {CHECKPOINT_CONFIG}); pass "
                             "fast_tokenizer=")
        config = replace(config or VLM_PRESETS["full"], backbone_dir=str(root))
        return cls._from_qwen_dir(root, config, fast_tokenizer)

    @classmethod
    def _from_qwen_dir(cls, local_dir, config: ActionVLMConfig, fast_tokenizer: FastTokenizer) -> ActionVLM:
        # lazy: transformers is slow to import
        from transformers import AutoTokenizer, Qwen3VLForConditionalGeneration
        from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

        root = require_files(local_dir, "Qwen3-VL", *_QWEN_FILES)
        text_tok = AutoTokenizer.from_pretrained(root, local_files_only=True)
        ref = Qwen2VLImageProcessorPil.from_pretrained(root, local_files_only=True)
        if config.patch_size != ref.patch_size or config.merge_size != ref.merge_size:
            config = replace(config, patch_size=int(ref.patch_size), merge_size=int(ref.merge_size))
        image_processor = build_image_processor(
            config.image_size, ref.patch_size, ref.merge_size, ref.temporal_patch_size,
            image_mean=list(ref.image_mean), image_std=list(ref.image_std),
        )
        backbone = Qwen3VLForConditionalGeneration.from_pretrained(root, dtype=config.torch_dtype,
                                                                   local_files_only=True)
        add_action_tokens(text_tok, fast_tokenizer.vocab_size, config.feature_tokens)
        return cls(config, fast_tokenizer, backbone, text_tok, image_processor)

    # ------------------------------------------------------------------ checkpoint
    def save_pretrained(self, directory: str | os.PathLike) -> Path:
        """Write a Stage-1 checkpoint dir: vlm_config.json, backbone_config.json, model.safetensors,
        fast_tokenizer/, text_tokenizer/, image_processor/ (each file written atomically)."""
        from safetensors.torch import save_model  # lazy: torch only where tensors are needed

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        self.fast.save(d / "fast_tokenizer")
        self.text_tokenizer.save_pretrained(d / "text_tokenizer")
        self.processor.image_processor.save_pretrained(d / "image_processor")
        atomic_write_text(d / "backbone_config.json", self.backbone.config.to_json_string())
        atomic_write(d / "model.safetensors", lambda p: save_model(self, str(p)))  # handles the tied lm_head
        meta = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "config": _config_dict(self.config),
                "fingerprint": self.fingerprint()}
        atomic_write_json(d / CHECKPOINT_CONFIG, meta, indent=2)
        return d

    @classmethod
    def _from_checkpoint(cls, root: Path) -> ActionVLM:
        # lazy: torch only where tensors are needed; transformers is slow to import
        from safetensors.torch import load_model
        from transformers import PreTrainedTokenizerFast, Qwen3VLConfig, Qwen3VLForConditionalGeneration
        from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

        require_files(root, "action VLM checkpoint",
                      (CHECKPOINT_CONFIG,), ("backbone_config.json",), ("model.safetensors",),
                      ("fast_tokenizer/config.json",), ("text_tokenizer/tokenizer.json",),
                      ("image_processor/preprocessor_config.json",))
        meta = json.loads((root / CHECKPOINT_CONFIG).read_text())
        if meta.get("format") != CHECKPOINT_FORMAT or meta.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"{root / CHECKPOINT_CONFIG}: not an action-VLM checkpoint v{CHECKPOINT_VERSION} "
                             f"({meta.get('format')!r} v{meta.get('version')!r})")
        known = {f.name for f in fields(ActionVLMConfig)}
        if set(meta["config"]) - known:
            raise ValueError(f"{root / CHECKPOINT_CONFIG}: unknown config fields {sorted(set(meta['config']) - known)}")
        cfg_dict = dict(meta["config"])
        cfg_dict["lora_targets"] = tuple(cfg_dict.get("lora_targets", _LORA_TARGETS))
        config = ActionVLMConfig(**cfg_dict)
        fast = FastTokenizer.load(root / "fast_tokenizer")
        text_tok = PreTrainedTokenizerFast.from_pretrained(root / "text_tokenizer", local_files_only=True)
        image_processor = Qwen2VLImageProcessorPil.from_pretrained(root / "image_processor", local_files_only=True)
        backbone_cfg = Qwen3VLConfig.from_json_file(str(root / "backbone_config.json"))
        # Every weight is loaded below: build in the target dtype and skip the random init (2B: minutes).
        try:
            from transformers.initialization import no_init_weights  # lazy: transformers is slow to import
        except ImportError:  # an older transformers: initialize, then overwrite
            from contextlib import nullcontext as no_init_weights  # lazy: contextlib only here
        with no_init_weights():
            backbone = Qwen3VLForConditionalGeneration._from_config(backbone_cfg, dtype=config.torch_dtype)
        backbone.tie_weights()  # the skipped init is also where the lm_head gets tied to the embeddings
        vlm = cls(config, fast, backbone, text_tok, image_processor, init_new_tokens=False)
        missing, unexpected = load_model(vlm, str(root / "model.safetensors"), strict=False)
        tied = {"backbone.lm_head.weight"}
        if unexpected or set(missing) - tied:
            raise ValueError(f"{root / 'model.safetensors'} does not match the model: missing "
                             f"{sorted(set(missing) - tied)[:5]}, unexpected {unexpected[:5]}")
        saved = meta.get("fingerprint")
        if saved and vlm.fingerprint() != saved:
            raise ValueError(f"{root}: weights do not reproduce the saved fingerprint {saved} (corrupt or mixed "
                             "checkpoint)")
        return vlm

    # ------------------------------------------------------------------ properties
    @property
    def device(self) -> torch.device:
        return next(self.backbone.parameters()).device

    @property
    def feature_dim(self) -> int:
        """D of features(): the language model's hidden size."""
        return int(self.backbone.config.text_config.hidden_size)

    @property
    def num_prefix_tokens(self) -> int:
        """N of features(): the number of readout tokens."""
        return self.config.feature_tokens

    @property
    def max_new_tokens(self) -> int:
        return self.config.max_new_tokens or self.fast.config.num_values + 1

    # ------------------------------------------------------------------ batches
    def _inputs(self, view, images, instructions, **kw) -> dict[str, torch.Tensor]:
        instructions = [instructions] if isinstance(instructions, str) else list(instructions)
        batch = self.processor(view, images, instructions, **kw)
        dev = self.device
        out = {k: v.to(dev) for k, v in batch.items()}
        out["pixel_values"] = out["pixel_values"].to(self.backbone.dtype)
        return out

    @staticmethod
    def batch_views(batch: dict) -> tuple[torch.Tensor, list, list[str]]:
        """(view (B,), images, instructions) from a training/eval batch.

        Either "view" (B,) long + "images" (B, H, W, 3) / list, or the dataset's view keys
        (observation.images.ego / .exo / observation.depth.exo). With several view keys and no
        "view", sample i uses view (index_i mod number of views), index = batch["index"] when
        present: each frame alternates deterministically between its views across the dataset.
        """
        tasks = batch.get(TASK, batch.get("instruction"))
        if tasks is None:
            raise KeyError(f"action-VLM batch has no {TASK!r} (instructions); keys: {sorted(batch)}")
        if "images" in batch:
            if "view" not in batch:
                raise KeyError("action-VLM batch has 'images' but no 'view' (B,) long")
            images = batch["images"]
            b = len(images)
            tasks = [tasks] * b if isinstance(tasks, str) else list(tasks)
            return torch.as_tensor(batch["view"]).long().reshape(-1), images, tasks
        keys = [k for k in VIEW_KEYS if k in batch]
        if not keys:
            raise KeyError(f"action-VLM batch has no image: expected one of {list(VIEW_KEYS)} or 'images'; keys: "
                           f"{sorted(batch)}")
        b = len(batch[keys[0]])
        tasks = [tasks] * b if isinstance(tasks, str) else list(tasks)
        key_of_view = {VIEW_IDS[VIEW_NAMES[k]]: k for k in keys}
        if "view" in batch:
            view = torch.as_tensor(batch["view"]).long().reshape(-1)
            missing = set(view.tolist()) - set(key_of_view)
            if missing:
                raise KeyError(f"action-VLM batch asks for views {sorted(missing)} but holds only {keys}")
        else:
            index = torch.as_tensor(batch["index"]).reshape(-1) if "index" in batch else torch.arange(b)
            order = torch.tensor([VIEW_IDS[VIEW_NAMES[k]] for k in keys])
            view = order[index.long() % len(keys)]
        images = [batch[key_of_view[int(v)]][i] for i, v in enumerate(view.tolist())]
        return view, images, tasks

    def action_targets(self, batch: dict) -> list[list[int]]:
        """FAST ids of the batch's NORMALIZED action chunks (or the precomputed "action_tokens")."""
        if "action_tokens" in batch:
            return [list(map(int, t)) for t in batch["action_tokens"]]
        if ACTION not in batch:
            raise KeyError(f"action-VLM batch has neither {ACTION!r} (normalized (B, H, 66)) nor 'action_tokens'")
        actions = batch[ACTION]
        a = actions.detach().float().cpu().numpy() if torch.is_tensor(actions) else np.asarray(actions, np.float32)
        return self.fast.encode(a)

    # ------------------------------------------------------------------ verbs
    def compute_loss(self, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        """L_vlm: next-token cross-entropy on <|action_start|> + action tokens + <|action_end|>.

        batch: "task" (B strings), images (see batch_views), ACTION (B, H, 66) NORMALIZED (or
        "action_tokens"). Metrics: loss_vlm, token_acc (greedy next-token accuracy on the
        target), target_tokens (mean per sample).
        """
        view, images, tasks = self.batch_views(batch)
        targets = self.action_targets(batch)
        inputs = self._inputs(view, images, tasks, targets=targets)
        labels = inputs.pop("labels")
        hidden = self.backbone.model(**inputs).last_hidden_state  # (B, L, D)
        h, y = hidden[:, :-1], labels[:, 1:]  # position j predicts token j + 1
        sel = y != IGNORE_INDEX
        logits = self.backbone.lm_head(h[sel]).float()  # (M, V): only target positions hit the LM head
        target = y[sel]
        loss = F.cross_entropy(logits, target)
        with torch.no_grad():
            acc = (logits.argmax(-1) == target).float().mean()
        return loss, {
            "loss_vlm": float(loss.detach()),
            "token_acc": float(acc),
            "target_tokens": float(sel.sum()) / max(1, sel.shape[0]),
        }

    def forward(self, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        return self.compute_loss(batch)

    @torch.no_grad()
    def generate_actions(
        self,
        view,
        images,
        instructions,
        max_new_tokens: int | None = None,
        do_sample: bool = False,
        temperature: float = 1.0,
    ) -> ActionPrediction:
        """Decode action chunks: greedy (or sampled) generation after <|action_start|>, masked to the
        action tokens and <|action_end|>, stopped at <|action_end|>, detokenized by FAST.

        Returns NORMALIZED chunks (B, H, 66) float32 (CPU), a malformed flag per row, the FAST ids.
        Never raises on a bad generation: such a row is flagged and decodes to a valid-shape chunk.
        """
        from transformers import GenerationConfig, LogitsProcessorList  # lazy: transformers is slow to import

        was_training = self.training
        self.eval()
        inputs = self._inputs(view, images, instructions, add_action_start=True)
        allowed = [*self.ids.action_ids, self.ids.action_end]
        # A complete generation config, so that a checkpoint's own defaults (Qwen ships sampling
        # with top-k/top-p and may ship a repetition penalty, which would distort action tokens
        # that legitimately repeat) never leak in.
        gen_config = GenerationConfig(
            max_new_tokens=max_new_tokens or self.max_new_tokens,
            do_sample=do_sample,
            temperature=temperature if do_sample else 1.0,
            top_k=0 if do_sample else None,
            top_p=1.0,
            repetition_penalty=1.0,
            no_repeat_ngram_size=0,
            num_beams=1,
            eos_token_id=self.ids.action_end,
            pad_token_id=self.ids.pad,
            use_cache=True,
        )
        out = self.backbone.generate(
            **inputs, generation_config=gen_config, logits_processor=LogitsProcessorList([_AllowOnly(allowed)])
        )
        self.train(was_training)
        new = out[:, inputs["input_ids"].shape[1]:].tolist()
        tokens, ended = [], []
        lo, hi = self.ids.action_offset, self.ids.action_offset + self.fast.vocab_size
        for row in new:
            stop = row.index(self.ids.action_end) if self.ids.action_end in row else None
            body = row if stop is None else row[:stop]
            ended.append(stop is not None and all(lo <= t < hi for t in body))
            tokens.append([t - lo for t in body])
        chunks, bad = self.fast.decode(tokens)
        malformed = torch.from_numpy(bad | ~np.asarray(ended, dtype=bool))
        return ActionPrediction(torch.from_numpy(chunks), malformed, tokens)

    @torch.no_grad()
    def features(self, view, images, instructions) -> torch.Tensor:
        """The VLM prefix f_vlm: (B, N, D) float32, N = config.feature_tokens, D = hidden size.

        Which states: the LAST-layer hidden states (after the final RMSNorm, i.e. what the LM
        head reads) at the N readout tokens <|feat_0..N-1|> that close the prompt
        [view, image, instruction, feat...]. Why: (1) causal attention lets each readout token
        see the whole view/image/instruction prompt; (2) every target action token attends to
        them, so L_vlm trains them to carry what predicting the whole-body action needs (they
        are "action-aware" by construction, unlike mean-pooled or instruction positions);
        (3) N is fixed whatever the image size or instruction length, so Stage 2 gets a
        fixed-shape prefix. Prompts are left-padded, so the readouts are the last N positions;
        padding is masked and the M-RoPE positions skip it, so a row's features do not depend
        on what it is batched with.

        view: (B,) long (0 ego, 1 exo, 2 exo_depth); images: uint8 (B, H, W, 3) or uint16 depth
        (B, H, W); instructions: B strings.
        """
        was_training = self.training
        self.eval()
        inputs = self._inputs(view, images, instructions)
        hidden = self.backbone.model(**inputs).last_hidden_state  # (B, L, D)
        self.train(was_training)
        return hidden[:, -self.config.feature_tokens:].float()  # (B, N, D)

    @torch.no_grad()
    def evaluate_actions(self, batch: dict, max_new_tokens: int | None = None) -> dict[str, float]:
        """Stage-1 quality: L1 (normalized units) of generated chunks against the batch's ACTION."""
        view, images, tasks = self.batch_views(batch)
        pred = self.generate_actions(view, images, tasks, max_new_tokens=max_new_tokens)
        truth = batch[ACTION].detach().float().cpu()
        return {"action_l1": float((pred.chunks - truth).abs().mean()),
                "malformed_rate": float(pred.malformed.float().mean())}

    def fingerprint(self) -> str:
        """sha256 (16 hex) of the config, both tokenizers and every weight: the feature-cache key."""
        h = hashlib.sha256(json.dumps(_config_dict(self.config), sort_keys=True).encode())
        h.update(self.fast._bpe.to_str().encode())
        h.update(json.dumps([self.fast.min_value, self.fast.max_value, asdict(self.fast.config)]).encode())
        h.update(json.dumps(sorted(self.text_tokenizer.get_vocab().items())).encode())
        h.update(json.dumps(self.processor.image_processor.to_dict(), sort_keys=True, default=str).encode())
        hash_weights(h, self)
        return h.hexdigest()[:16]

    def check_norm_stats(self, norm_stats) -> None:
        """Raise unless `norm_stats` are the stats the FAST tokenizer was fitted under (when it knows)."""
        want = self.fast.norm_stats_fingerprint
        if want is not None and norm_stats.fingerprint() != want:
            raise ValueError(
                f"action VLM: the batch's NormStats ({norm_stats.fingerprint()[:12]}) are not the FAST tokenizer's "
                f"({want[:12]}): its action tokens would describe differently normalized actions"
            )

    def trainable_parameter_names(self) -> list[str]:
        return [n for n, p in self.named_parameters() if p.requires_grad]


# ---------------------------------------------------------------------- helpers
def _synthetic_fast_tokenizer() -> FastTokenizer:
    """A FAST tokenizer fitted on smooth synthetic chunks: a stand-in until a dataset's is given."""
    logger.info("ActionVLM: no FAST tokenizer given; fitting one on synthetic chunks (tests / tiny preset only)")
    return FastTokenizer.fit(smooth_chunks(256, 25, rng=np.random.default_rng(0)),
                             FastTokenizerConfig(horizon=25, vocab_size=512))


def _config_dict(config: ActionVLMConfig) -> dict:
    d = asdict(config)
    d["lora_targets"] = list(config.lora_targets)
    return d
