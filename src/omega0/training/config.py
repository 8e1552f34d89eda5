"""Training configurations: one frozen dataclass, named presets per stage, command-line overrides.

A preset ("tiny", "sim", "full") is looked up by name for a stage ("stage1", "stage2",
"stage3"); any field can then be overridden with `key=value` strings (from the command line).
Keys prefixed `model.` override fields of the model's own config (`omega0.models.get_config`).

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
import types
import typing
from dataclasses import dataclass

from omega0.data.keys import VIEW_KEYS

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
    model_overrides: tuple[str, ...] = ()  # "key=value" for the model's config (from model.key=value)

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
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown TrainConfig fields {unknown}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kw)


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
    if name not in _BASE:
        raise KeyError(f"unknown training config {name!r}{_did_you_mean(name, CONFIG_NAMES)}; "
                       f"known: {', '.join(CONFIG_NAMES)}")
    if stage not in STAGE_NAMES:
        raise KeyError(f"unknown stage {stage!r}{_did_you_mean(stage, STAGE_NAMES)}")
    kw = {**_BASE[name], **_STAGE[name][stage]}
    return TrainConfig(name=name, stage=stage, **kw)


# --------------------------------------------------------------------------- overrides


def _did_you_mean(word: str, options) -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _coerce(text: str, tp, key: str):
    """Parse `text` as a value of the annotated type `tp` (bool, int, float, str, optional, tuple)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if text.lower() in ("none", "null", ""):
            if type(None) in args:
                return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(text, inner[0], key)
    if origin is tuple:
        inner = args[0] if args else str
        parts = [p.strip() for p in text.split(",") if p.strip()]
        return tuple(_coerce(p, inner, key) for p in parts)
    if tp is bool:
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{key}: expected a boolean (true/false), got {text!r}")
    if tp in (int, float):
        try:
            return tp(text)
        except ValueError:
            if tp is int:
                try:
                    f = float(text)  # accept 1e3
                except ValueError:
                    f = None
                if f is not None and f == int(f):
                    return int(f)
            raise ValueError(f"{key}: expected {tp.__name__}, got {text!r}") from None
    return text


def parse_overrides(items: list[str] | tuple[str, ...]) -> dict[str, str]:
    """`["lr=1e-4", "model.horizon=16"]` -> {"lr": "1e-4", "model.horizon": "16"}."""
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not of the form key=value")
        k, v = item.split("=", 1)
        k = k.strip().lstrip("-")
        if not k:
            raise ValueError(f"override {item!r} has an empty key")
        out[k] = v
    return out


def apply_overrides(obj, overrides: dict[str, str], *, what: str = "TrainConfig"):
    """dataclasses.replace(obj, ...) with string values coerced to each field's type.

    Unknown keys raise a ValueError with a did-you-mean suggestion.
    """
    if not overrides:
        return obj
    hints = typing.get_type_hints(type(obj))
    names = [f.name for f in dataclasses.fields(obj)]
    kw = {}
    for key, text in overrides.items():
        if key not in names:
            raise ValueError(f"unknown {what} field {key!r}{_did_you_mean(key, names)}")
        kw[key] = _coerce(text, hints[key], key)
    return dataclasses.replace(obj, **kw)


def coerce_nested(obj, key: str, text: str):
    """Coerce `text` for the (possibly dotted, e.g. 'dit.depth') field `key` of dataclass `obj`."""
    head, _, rest = key.partition(".")
    names = [f.name for f in dataclasses.fields(obj)]
    if head not in names:
        raise ValueError(f"unknown {type(obj).__name__} field {head!r}{_did_you_mean(head, names)}")
    if rest:
        sub = getattr(obj, head)
        if not dataclasses.is_dataclass(sub):
            raise ValueError(f"{type(obj).__name__}.{head} has no sub-fields (got {key!r})")
        return coerce_nested(sub, rest, text)
    return _coerce(text, typing.get_type_hints(type(obj))[head], key)


def with_model_overrides(model_config, overrides: tuple[str, ...] | list[str]):
    """A model config (ω-0's or a baseline's) with a run's `model.*` overrides ("dit.depth=4", ...) applied,
    each value coerced to its field's type (the one place they are)."""
    user = parse_overrides(overrides)
    if not user:
        return model_config
    return model_config.replace(**{k: coerce_nested(model_config, k, v) for k, v in user.items()})


def split_model_overrides(overrides: dict[str, str]) -> tuple[dict[str, str], dict[str, str]]:
    """Separate `model.x=...` keys (for the model config) from the training config's keys."""
    train, model = {}, {}
    for k, v in overrides.items():
        if k.startswith("model."):
            model[k[len("model."):]] = v
        else:
            train[k] = v
    return train, model


def resolve_config(name: str, stage: str, overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """Preset + `key=value` overrides; `model.key=value` ones are kept in `model_overrides`."""
    train_kv, model_kv = split_model_overrides(parse_overrides(overrides))
    cfg = apply_overrides(get_train_config(name, stage), train_kv)
    if model_kv:
        merged = dict(parse_overrides(cfg.model_overrides))
        merged.update(model_kv)
        cfg = dataclasses.replace(cfg, model_overrides=tuple(f"{k}={v}" for k, v in merged.items()))
    return cfg
