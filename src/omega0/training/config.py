"""Training configurations: one frozen dataclass, named presets per stage, command-line overrides.

A preset ("tiny", "sim", "full") is looked up by name for a stage ("stage1", "stage2",
"stage3"); any field can then be overridden with `key=value` strings (from the command line).
Keys prefixed `model.` override fields of the model's own config (`omega0.models.get_config`, a
baseline's or Stage 1's action VLM's): each value is typed against its field once, by
`omega0.overrides.parse_overrides`, and kept typed in `model_overrides` up to the model.

What each stage trains and keeps frozen is declared once, in `STAGES`, as the paper says:

  stage1  the whole-body action VLM (full fine-tune or LoRA) on FAST tokens.
  stage2  joint video-action latent predictor, state encoder, condition fusion, action DiT;
          V-JEPA, Wan, T5 and the action VLM frozen; data: replayed human/public motion plus
          the non-evaluated ω-HOME tasks (a weighted dataset mixture).
  stage3  as stage2, initialized from a Stage-2 checkpoint, on the robot data, with
          training-time RTC.
"""

from __future__ import annotations

import dataclasses
import difflib
import logging
import typing
from collections.abc import Mapping
from dataclasses import dataclass

from omega0.data.keys import VIEW_KEYS
from omega0.models.baselines import ACTConfig, DPConfig
from omega0.models.config import Omega0Config
from omega0.models.vlm_config import ActionVLMConfig
from omega0.overrides import OverrideError, parse_overrides, split_override

log = logging.getLogger(__name__)

STAGE_NAMES = ("stage1", "stage2", "stage3")
# What stages 2-3 train: the ω-0 policy, or a baseline (omega0.models.baselines) from scratch.
POLICY_NAMES = ("omega0", "act", "dp")


@dataclass(frozen=True)
class StageSpec:
    """What a stage trains and what it keeps frozen (module-name prefixes of the model)."""

    name: str
    description: str
    model: str  # "vlm" (omega0.models.vlm.ActionVLM) or "policy" (Omega0Policy)
    frozen: tuple[str, ...]  # prefixes of parameter names kept frozen; everything else trains
    data: str  # what the stage is meant to be fed
    init: str  # where its weights start


STAGES: dict[str, StageSpec] = {
    "stage1": StageSpec(
        name="stage1",
        description="whole-body action VLM pretraining: next-token loss on FAST action tokens",
        model="vlm",
        frozen=(),  # full fine-tune; with lora=true only the LoRA adapters train (peft freezes the rest)
        data="public human video + motion datasets (any ω-HOME-format dataset with actions)",
        init="pretrained VLM (local Qwen3-VL dir) or a tiny random config",
    ),
    "stage2": StageSpec(
        name="stage2",
        description="human-to-humanoid action-latent pretraining: L_action + λ_video L_video",
        model="policy",
        # V-JEPA, T5, Wan and the action VLM all live under `policy.encoders`.
        frozen=("encoders.",),
        data="replayed human/public motion + the non-evaluated ω-HOME tasks (weighted mixture)",
        init="random predictor / state encoder / fusion / DiT; frozen encoders (and Stage-1 VLM)",
    ),
    "stage3": StageSpec(
        name="stage3",
        description="fine-tuning on robot data: L_RTC + λ_video L_video (training-time RTC)",
        model="policy",
        frozen=("encoders.",),
        data="robot loco-manipulation episodes of the evaluated tasks",
        init="a Stage-2 checkpoint (init_from=DIR)",
    ),
}


@dataclass(frozen=True)
class TrainConfig:
    """Every knob of a training run. Presets below; override with `key=value`."""

    name: str = "tiny"
    stage: str = "stage3"
    policy: str = "omega0"  # stages 2-3: "omega0", or the baseline "act" | "dp" (same data and recipe)
    model: str = "tiny"  # omega0.models preset (or omega0.models.vlm / baselines preset)
    # Data. Several datasets are mixed with `dataset_weights` (empty: proportional to size).
    datasets: tuple[str, ...] = ()
    dataset_weights: tuple[float, ...] = ()
    # Views: empty = as the model's view mode picks (ego: the ego camera; omni: the view per
    # task); otherwise every (frame, view) pair of the listed views is one training example.
    views: tuple[str, ...] = ()
    val_episodes: int = 1  # the last N episodes of every dataset are held out for validation
    use_cache: bool = True  # stages 2-3: read frozen features from caches (never run encoders)
    build_caches: bool = False  # stages 2-3: build missing caches before training (else: error + command)
    num_workers: int = 0
    # Initialization.
    init_from: str | None = None  # stage3: a Stage-2 checkpoint directory
    vlm_checkpoint: str | None = None  # stages 2-3: a Stage-1 action-VLM checkpoint directory
    vision_init: str | None = None  # stages 2-3: random-init V-JEPA weights from `omega0 train vision` (sim)
    lora: bool = False  # stage1: LoRA adapters instead of a full fine-tune
    lora_rank: int = 16
    fast_tokenizer: str | None = None  # stage1: a fitted FAST tokenizer dir (None: fit one on the data)
    vlm_backbone: str | None = None  # stage1: a local Qwen3-VL dir (None: the preset's random backbone)
    val_generate_tokens: int = 0  # stage1: validate generated chunks' L1 (0 off, -1 no cap, N max tokens)
    # Objective.
    lambda_video: float = 1.0
    rtc: bool = True  # stage3 only: training-time RTC (clean random-length prefix)
    # Optimization: AdamW, linear warm-up then cosine decay to min_lr_ratio * lr.
    batch_size: int = 4  # global batch (split over ranks)
    steps: int = 4
    lr: float = 1e-3
    min_lr_ratio: float = 0.1
    warmup_steps: int = 1
    weight_decay: float = 0.01
    betas: tuple[float, ...] = (0.9, 0.95)
    grad_clip: float = 1.0  # 0 disables clipping
    ema: bool = True  # EMA of the trained weights; used for validation and the saved policy
    ema_decay: float = 0.999
    bf16: bool = True  # bf16 autocast; only ever enabled on CUDA
    # Bookkeeping.
    seed: int = 0
    init_seed: int = 0  # seeds model construction, so random frozen encoders match their caches
    log_every: int = 1
    val_every: int = 0  # 0: validate only at the end
    val_at_start: bool = False  # also validate the initial weights (step 0 baseline)
    val_batches: int = 2
    save_every: int = 0  # 0: save only at the end
    keep_last: int = 3
    deterministic: bool = False  # torch.use_deterministic_algorithms (CPU exact-resume tests)
    # The fast training step (same losses to float tolerance, tests/training/test_fast_step.py):
    # fused AdamW, foreach EMA, RoPE as one fused rotation, the predictor's input-independent
    # query stacks run once per batch. false: the first-written reference step
    # (benchmarks/training.py times both).
    fast_step: bool = True
    # torch.compile the predictor, fusion and DiT for the training step (fast_step, one process;
    # validation and sampling stay eager). On this 2-core CPU a ~45 s compile, then ~17 % faster
    # at batch 32: pays from a few hundred steps. Off by default (benchmarks/training.py --compile).
    compile: bool = False
    tensorboard: bool = True
    # The model config's fields set by model.KEY=VALUE: ((key, typed value), ...), e.g. (("dit.depth", 4),);
    # built from KEY=VALUE strings or a {key: value} mapping too (typed_model_overrides).
    model_overrides: tuple[tuple[str, typing.Any], ...] = ()

    def __post_init__(self) -> None:
        errors = []
        if self.stage not in STAGE_NAMES:
            errors.append(f"stage must be one of {STAGE_NAMES}, got {self.stage!r}")
        if self.policy not in POLICY_NAMES:
            errors.append(f"policy must be one of {POLICY_NAMES}, got {self.policy!r}")
        elif self.policy != "omega0" and self.stage == "stage1":
            errors.append(f"policy={self.policy} trains in stage2/stage3 (stage1 is the ω-0 action VLM)")
        errors += self._data_errors()
        bad_views = [v for v in self.views if v not in VIEW_KEYS]
        if bad_views:
            errors.append(f"views {bad_views} are not view keys; known: {list(VIEW_KEYS)}")
        for name in ("batch_size", "steps", "val_batches", "keep_last", "lora_rank"):
            if getattr(self, name) < 1:
                errors.append(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("warmup_steps", "val_episodes", "num_workers", "val_every", "save_every", "log_every"):
            if getattr(self, name) < 0:
                errors.append(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.lr <= 0 or not 0 <= self.min_lr_ratio <= 1:
            errors.append(f"need lr > 0 and 0 <= min_lr_ratio <= 1, got {self.lr}, {self.min_lr_ratio}")
        if not 0 <= self.ema_decay < 1:
            errors.append(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        if len(self.betas) != 2:
            errors.append(f"betas must be two numbers, got {self.betas}")
        if self.grad_clip < 0 or self.lambda_video < 0 or self.weight_decay < 0:
            errors.append("grad_clip, lambda_video and weight_decay must be >= 0")
        if errors:
            raise ValueError("invalid TrainConfig: " + "; ".join(errors))
        typed = typed_model_overrides(self.model_overrides, self.stage, self.policy)
        object.__setattr__(self, "model_overrides", typed)

    def _data_errors(self) -> list[str]:
        """What is wrong with the dataset weights (one per dataset, >= 0, a positive sum)."""
        errors = []
        if self.dataset_weights and len(self.dataset_weights) != len(self.datasets):
            errors.append(
                f"dataset_weights has {len(self.dataset_weights)} entries for {len(self.datasets)} datasets"
            )
        if any(w < 0 for w in self.dataset_weights) or (
            self.dataset_weights and sum(self.dataset_weights) <= 0
        ):
            errors.append(f"dataset_weights must be >= 0 with a positive sum, got {self.dataset_weights}")
        return errors

    @property
    def spec(self) -> StageSpec:
        return STAGES[self.stage]

    def to_dict(self) -> dict:
        """JSON-ready; `model_overrides` as a {key: value} object (TrainConfig.from_dict reads it back)."""
        return {**dataclasses.asdict(self), "model_overrides": dict(self.model_overrides)}

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """A stored train_config: every field coerced to its type (omega0.overrides). `model_overrides`
        is the {key: value} object stored now or the ["key=value", ...] list stored before."""
        d = dict(d)
        given = d.pop("model_overrides", ())
        if d.get("stage") == "stage1" and given and not isinstance(given, Mapping):
            log.warning("stage1 train_config: model_overrides %s were not applied when it trained; dropped", given)
            given = ()
        return cls(**parse_overrides(d, cls), model_overrides=given)


# --------------------------------------------------------------------------- presets

_BASE: dict[str, dict] = {
    # tests: every stage trains in seconds on one CPU thread.
    "tiny": dict(model="tiny", batch_size=4, steps=4, lr=1e-3, warmup_steps=1, val_batches=1,
                 ema_decay=0.9, log_every=1, keep_last=2),
    # the embedded benchmark on this CPU (the simulator's datasets, cached features).
    "sim": dict(model="sim", batch_size=32, steps=3000, lr=3e-4, warmup_steps=100, val_every=250,
                val_batches=4, save_every=500, log_every=10, ema_decay=0.999, num_workers=0),
    # the paper's scale: 8 GPUs (global batch split over ranks), bf16 autocast.
    "full": dict(model="full", batch_size=256, steps=100_000, lr=1e-4, warmup_steps=2000,
                 val_every=2000, val_batches=8, save_every=5000, log_every=50, ema_decay=0.9999,
                 num_workers=8, weight_decay=0.05),
}

# Stage-specific departures from the base preset.
_STAGE: dict[str, dict[str, dict]] = {
    "tiny": {"stage1": dict(lr=1e-3), "stage2": {}, "stage3": {}},
    "sim": {"stage1": dict(lr=1e-4, steps=1000, val_generate_tokens=256), "stage2": {},
            "stage3": dict(steps=2000, lr=2e-4)},
    "full": {
        "stage1": dict(lr=2e-5, steps=30_000, batch_size=128, lora=False, val_generate_tokens=-1),
        "stage2": dict(steps=100_000),
        "stage3": dict(steps=30_000, lr=5e-5),
    },
}

CONFIG_NAMES = tuple(_BASE)


def get_train_config(name: str, stage: str = "stage3") -> TrainConfig:
    """The preset `name` for `stage`; unknown names raise with the closest match."""
    return TrainConfig(**_preset(name, stage))


def _preset(name: str, stage: str) -> dict:
    if name not in _BASE:
        raise KeyError(f"unknown training config {name!r}{_did_you_mean(name, CONFIG_NAMES)}; "
                       f"known: {', '.join(CONFIG_NAMES)}")
    if stage not in STAGE_NAMES:
        raise KeyError(f"unknown stage {stage!r}{_did_you_mean(stage, STAGE_NAMES)}")
    return {"name": name, "stage": stage, **_BASE[name], **_STAGE[name][stage]}


# --------------------------------------------------------------------------- overrides


def _did_you_mean(word: str, options) -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


MODEL_PREFIX = "model."


def model_schema(stage: str, policy: str) -> type | None:
    """The config class a run's `model.*` overrides are typed against: Stage 1's action VLM, a
    baseline's, or the ω-0 policy's (None for an unknown policy, which TrainConfig refuses)."""
    if stage == "stage1":
        return ActionVLMConfig
    return {"omega0": Omega0Config, "act": ACTConfig, "dp": DPConfig}.get(policy)


def typed_model_overrides(given, stage: str, policy: str) -> tuple[tuple[str, typing.Any], ...]:
    """`model_overrides` as ((key, typed value), ...) for the run's model config (`model_schema`).

    `given` is what a TrainConfig is built with: `KEY=VALUE` strings (the command line, and the
    list that train_config.json files stored until now), a {key: value} mapping (what it stores
    now), or the typed pairs themselves. Every value goes through `omega0.overrides` once.
    """
    if not given:
        return ()
    schema = model_schema(stage, policy)
    if schema is None:
        return tuple(dict(given).items()) if isinstance(given, Mapping) else tuple(given)
    if not isinstance(given, Mapping):
        given = [g if isinstance(g, str) else tuple(g) for g in given]
        if not all(isinstance(g, str) for g in given):
            given = dict(given)  # typed pairs
    return tuple(parse_overrides(given, schema, prefix=MODEL_PREFIX).items())


def split_model_items(items) -> tuple[list[str], list[str]]:
    """`KEY=VALUE` strings -> (the training config's, the model config's with `model.` dropped)."""
    train, model = [], []
    for item in items:
        key, text = split_override(item)
        if key.startswith(MODEL_PREFIX):
            model.append(f"{key[len(MODEL_PREFIX):]}={text}")
        elif key == "model_overrides":
            raise OverrideError("model_overrides: set the model's fields as model.KEY=VALUE")
        else:
            train.append(f"{key}={text}")
    return train, model


def resolve_config(name: str, stage: str, overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """Preset + `KEY=VALUE` overrides, each typed against its field (`model.KEY=VALUE` against the model's
    config, kept typed in `model_overrides`); the TrainConfig is built, and so validated, once."""
    train_items, model_items = split_model_items(overrides)
    kw = {**_preset(name, stage), **parse_overrides(train_items, TrainConfig)}
    return TrainConfig(**kw, model_overrides=tuple(model_items))
