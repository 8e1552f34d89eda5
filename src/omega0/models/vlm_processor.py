"""Inputs of the whole-body action VLM: special tokens, images, prompts and targets.

Sequence layout (the paper's x = [e^v, o^v, l], then the readout tokens, then the target):

    <|view_ego|> <|vision_start|> <|image_pad|> x n <|vision_end|> instruction...
    <|feat_0|> ... <|feat_{N-1}|>  <|action_start|> <|a_17|> <|a_3|> ... <|action_end|>
    '------------------------- prompt -----------------------------' '------ target ------'

The loss is taken on the target only. The N readout tokens <|feat_i|> are learned
embeddings at the end of the prompt; every target token attends to them, so the Stage-1
loss trains them to gather what predicting the action needs, and their last-layer
hidden states are the VLM prefix features f_vlm for Stages 2-3 (see ActionVLM.features).

Only the image path of transformers' Qwen3-VL preprocessing is used (Qwen3VLProcessor
and the video processors need torchvision, which this environment does not have): the
image processor is `Qwen2VLImageProcessorPil`, the placeholder count per image is
grid_t * grid_h * grid_w / merge_size**2, as in Qwen3VLProcessor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

VIEW_TOKENS = ("<|view_ego|>", "<|view_exo|>", "<|view_exo_depth|>")  # index = view id (0 ego, 1 exo, 2 exo_depth)
ACTION_START = "<|action_start|>"
ACTION_END = "<|action_end|>"
QWEN_SPECIAL = ("<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>", "<|image_pad|>",
                "<|video_pad|>")
DEPTH_MAX_MM = 4000.0  # depth (uint16 mm) clipped to [0, 4 m] -> gray image (same range as the other backbones)
IGNORE_INDEX = -100


def action_token(i: int) -> str:
    return f"<|a_{i}|>"


def feature_token(i: int) -> str:
    return f"<|feat_{i}|>"


@dataclass(frozen=True)
class SpecialIds:
    """Ids of the tokens the VLM adds or relies on, in the text tokenizer's id space."""

    action_ids: tuple[int, ...]  # FAST id i -> action_ids[i]; contiguous
    action_start: int
    action_end: int
    view: tuple[int, int, int]
    feature: tuple[int, ...]
    vision_start: int
    vision_end: int
    image_pad: int
    pad: int

    @property
    def action_offset(self) -> int:
        return self.action_ids[0]


def add_action_tokens(tokenizer, action_vocab: int, feature_tokens: int) -> list[str]:
    """Add the action, view and readout tokens to a HF tokenizer (idempotent). Returns the added strings."""
    new = [action_token(i) for i in range(action_vocab)] + [ACTION_START, ACTION_END, *VIEW_TOKENS]
    new += [feature_token(i) for i in range(feature_tokens)]
    missing = [t for t in new if t not in tokenizer.get_vocab()]
    if missing:
        tokenizer.add_tokens(missing, special_tokens=True)
    return new


def special_ids(tokenizer, action_vocab: int, feature_tokens: int) -> SpecialIds:
    vocab = tokenizer.get_vocab()

    def get(tok: str) -> int:
        if tok not in vocab:
            raise KeyError(f"the VLM tokenizer has no {tok!r} token")
        return vocab[tok]

    actions = tuple(get(action_token(i)) for i in range(action_vocab))
    if actions != tuple(range(actions[0], actions[0] + action_vocab)):
        raise ValueError("the action tokens <|a_i|> must have contiguous ids in the VLM tokenizer")
    pad = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else get("<|endoftext|>")
    return SpecialIds(
        action_ids=actions,
        action_start=get(ACTION_START),
        action_end=get(ACTION_END),
        view=tuple(get(t) for t in VIEW_TOKENS),
        feature=tuple(get(feature_token(i)) for i in range(feature_tokens)),
        vision_start=get("<|vision_start|>"),
        vision_end=get("<|vision_end|>"),
        image_pad=get("<|image_pad|>"),
        pad=pad,
    )


def build_tiny_text_tokenizer():
    """A byte-level tokenizer with Qwen's special tokens, built without any download.

    256 byte symbols and no merges (each UTF-8 byte is one token), the byte-to-unicode
    mapping of GPT-2/Qwen, and the Qwen chat/vision special tokens. For tests and the tiny preset.
    """
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers  # lazy: only where text is tokenized
    from transformers import PreTrainedTokenizerFast  # lazy: transformers is slow to import

    alphabet = sorted(pre_tokenizers.ByteLevel.alphabet())
    bpe = Tokenizer(models.BPE(vocab={c: i for i, c in enumerate(alphabet)}, merges=[]))
    bpe.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=True)
    bpe.decoder = decoders.ByteLevel()
    return PreTrainedTokenizerFast(
        tokenizer_object=bpe,
        bos_token=None,
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
        additional_special_tokens=list(QWEN_SPECIAL),
    )


def build_image_processor(image_size: int, patch_size: int = 16, merge_size: int = 2, temporal_patch_size: int = 2,
                          **kwargs):
    """`Qwen2VLImageProcessorPil` resizing every image to image_size x image_size pixels.

    min_pixels = max_pixels = image_size**2 fixes the grid, so a square image always gives
    (image_size / (patch_size * merge_size))**2 image tokens. Qwen3-VL normalizes with mean = std = 0.5.
    """
    # lazy: transformers is slow to import
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

    factor = patch_size * merge_size
    if image_size % factor:
        raise ValueError(f"image_size {image_size} must be a multiple of patch_size * merge_size = {factor}")
    kwargs.setdefault("image_mean", [0.5, 0.5, 0.5])
    kwargs.setdefault("image_std", [0.5, 0.5, 0.5])
    return Qwen2VLImageProcessorPil(
        patch_size=patch_size,
        merge_size=merge_size,
        temporal_patch_size=temporal_patch_size,
        size={"shortest_edge": image_size * image_size, "longest_edge": image_size * image_size},
        **kwargs,
    )


def images_to_uint8_list(images) -> list[np.ndarray]:
    """uint8 RGB (B, H, W, 3) or uint16 depth mm (B, H, W) (tensor or array) -> list of (H, W, 3) uint8.

    Depth is clipped to DEPTH_MAX_MM and shown as a gray image: a simplification (Qwen3-VL has
    no depth input), the view token <|view_exo_depth|> tells the model what it is looking at.
    """
    a = images.detach().cpu().numpy() if torch.is_tensor(images) else np.asarray(images)
    if a.ndim == 3 and a.dtype != np.uint8:  # depth (B, H, W) in mm
        g = (np.clip(a.astype(np.float32), 0, DEPTH_MAX_MM) / DEPTH_MAX_MM * 255.0).round().astype(np.uint8)
        a = np.repeat(g[..., None], 3, axis=-1)  # (B, H, W, 3)
    if a.ndim != 4 or a.shape[-1] != 3:
        raise ValueError(f"VLM images must be uint8 (B, H, W, 3) or uint16 depth (B, H, W); got shape {a.shape}")
    if a.dtype != np.uint8:
        if np.issubdtype(a.dtype, np.floating) and a.max(initial=0) <= 1.0:
            a = (a * 255.0).round()
        a = np.clip(a, 0, 255).astype(np.uint8)
    return list(a)


class ActionVLMProcessor:
    """Builds model inputs (prompts, images, targets) for ActionVLM; no weights."""

    def __init__(self, text_tokenizer, image_processor, ids: SpecialIds) -> None:
        self.tokenizer = text_tokenizer
        self.image_processor = image_processor
        self.ids = ids
        self.merge_size = int(image_processor.merge_size)

    def _prompt_ids(self, view: int, n_image: int, instruction: str) -> list[int]:
        if not 0 <= view < len(self.ids.view):
            raise ValueError(f"view id {view} out of range (0 ego, 1 exo, 2 exo_depth)")
        text = self.tokenizer(instruction, add_special_tokens=False)["input_ids"]
        return [
            self.ids.view[view],
            self.ids.vision_start,
            *([self.ids.image_pad] * n_image),
            self.ids.vision_end,
            *text,
            *self.ids.feature,
        ]

    def __call__(
        self,
        view,
        images,
        instructions: list[str],
        targets: list[list[int]] | None = None,
        add_action_start: bool = False,
    ) -> dict[str, torch.Tensor]:
        """Model inputs for a batch.

        view: (B,) ints; images: see images_to_uint8_list; instructions: B strings.
        targets: FAST id lists -> the target `<|action_start|> a... <|action_end|>` is appended,
        sequences are RIGHT-padded and "labels" holds the target ids (IGNORE_INDEX elsewhere).
        Without targets, prompts are LEFT-padded (for generation / features): the N readout
        tokens are then the last N positions of every row (the (N+1) last with add_action_start).
        """
        views = [int(v) for v in (view.tolist() if torch.is_tensor(view) else np.asarray(view).reshape(-1).tolist())]
        imgs = images_to_uint8_list(images)
        b = len(instructions)
        if not (len(views) == len(imgs) == b):
            raise ValueError(f"VLM batch: {len(views)} views, {len(imgs)} images, {b} instructions")
        if targets is not None and len(targets) != b:
            raise ValueError(f"VLM batch: {len(targets)} targets for {b} instructions")
        vis = self.image_processor(imgs, return_tensors="pt")
        grid = vis["image_grid_thw"]  # (B, 3)
        n_image = (grid.prod(-1) // self.merge_size**2).tolist()
        seqs, labels = [], []
        for i in range(b):
            p = self._prompt_ids(views[i], n_image[i], instructions[i])
            if targets is not None:
                t = [self.ids.action_start, *[self.ids.action_offset + int(a) for a in targets[i]], self.ids.action_end]
                seqs.append(p + t)
                labels.append([IGNORE_INDEX] * len(p) + t)
            else:
                seqs.append(p + ([self.ids.action_start] if add_action_start else []))
        length = max(len(s) for s in seqs)
        input_ids = torch.full((b, length), self.ids.pad, dtype=torch.long)
        attention = torch.zeros((b, length), dtype=torch.long)
        out_labels = torch.full((b, length), IGNORE_INDEX, dtype=torch.long) if targets is not None else None
        for i, s in enumerate(seqs):
            sl = slice(0, len(s)) if targets is not None else slice(length - len(s), length)  # right / left pad
            input_ids[i, sl] = torch.tensor(s)
            attention[i, sl] = 1
            if out_labels is not None:
                out_labels[i, sl] = torch.tensor(labels[i])
        batch = {
            "input_ids": input_ids,
            "attention_mask": attention,
            "mm_token_type_ids": (input_ids == self.ids.image_pad).to(torch.int32),  # 1 image, 0 text
            "pixel_values": vis["pixel_values"],
            "image_grid_thw": grid,
        }
        if out_labels is not None:
            batch["labels"] = out_labels
        return batch
