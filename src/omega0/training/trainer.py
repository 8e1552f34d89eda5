"""The trainer: one loop for the three stages, on one CPU or many GPUs (torchrun).

What varies by stage lives in a `Recipe` (omega0.training.recipes): how to build or load the
model, which datasets feed it, how to save it, and any extra validation metric. The loop here:

    for step in range(start, steps):
        batch -> [bf16 autocast on CUDA] loss, metrics = model.compute_loss(batch)
        backward -> clip grad norm -> AdamW step -> warm-up/cosine lr -> EMA update
        log (tqdm: loss, samples/s; TensorBoard: every loss term, lr, grad norm, samples/s)
        validate on held-out episodes every val_every steps (EMA weights)
        checkpoint every save_every steps (and on SIGINT/SIGTERM, then stop)

Exact resume: a checkpoint stores the raw weights, the optimizer, the scheduler, the EMA,
the python/numpy/torch RNG states and the data position (= steps x per-rank batch); the
DataLoader gets its own generator so that creating an iterator never draws from the global
torch RNG. On CPU with deterministic settings, N steps + resume + N steps reproduce 2N steps.
Resuming with another `steps`, `lr`, `warmup_steps` or `min_lr_ratio` lays the schedule out
again from the new config (with a warning): from the resumed step on, the lr is a fresh run's.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from omega0.training import checkpoint as ckpt_io
from omega0.training.config import TrainConfig
from omega0.training.distributed import DistEnv, all_mean, any_rank, unwrap, wrap
from omega0.training.model_prep import (  # noqa: F401 (freeze, set_fast_step ... are used from here too)
    COMPILED,
    FAST_SWITCHES,
    compile_for_training,
    freeze,
    seed_everything,
    set_fast_step,
    swapped_in,
    to_device,
)
from omega0.training.optim import EMA, build_optimizer, build_scheduler, optimizer_kernel, relay_schedule
from omega0.training.sampler import MixtureSampler

log = logging.getLogger(__name__)


@dataclass
class Recipe:
    """What a stage plugs into the trainer.

    build_model(): the model to train (a fresh one, or initialized from an earlier stage),
        with `compute_loss(batch) -> (loss, metrics)`.
    load_model(dir): the model as saved in a checkpoint directory (used to resume).
    save_model(model, dir): write the policy files (save_pretrained).
    train_dataset: one Dataset concatenating the mixture's members; `sizes` their lengths.
    val_dataset: held-out items (or None); `collate` builds batches of both.
    validate_extra(model, batch) -> dict of extra validation metrics (e.g. sampled-action MSE).
    frozen: parameter-name prefixes that never train.
    """

    build_model: Callable[[], nn.Module]
    load_model: Callable[[Path], nn.Module]
    save_model: Callable[[nn.Module, Path], None]
    train_dataset: Dataset
    sizes: list[int]
    weights: tuple[float, ...] | None = None
    val_dataset: Dataset | None = None
    collate: Callable | None = None
    validate_extra: Callable | None = None
    frozen: tuple[str, ...] = ()
    strategy: str = "ddp"  # distributed strategy: "ddp" or "fsdp"
    # How many terms the loss averages on this rank (e.g. target tokens), given (metrics, batch).
    # Under DDP/FSDP each rank's loss is rescaled by count * world / global count, so that the
    # all-reduced gradient is the gradient of the global mean (as on one process).
    loss_count: Callable | None = None
    describe: dict = field(default_factory=dict)  # extra facts for the log/config (norm stats hash ...)


@dataclass
class TrainResult:
    losses: list[float]  # global mean training loss per step taken in this call
    val_history: list[dict]  # {"step": s, "loss": ..., <metric>: ...}
    checkpoint: Path | None
    step: int
    interrupted: bool = False


def _full(t: torch.Tensor) -> torch.Tensor:
    """A full CPU tensor from a (possibly FSDP-sharded DTensor) tensor."""
    if hasattr(t, "full_tensor"):
        t = t.full_tensor()
    return t.detach().cpu()


def _like(param: torch.Tensor, full: torch.Tensor) -> torch.Tensor:
    """`full` placed like `param` (sharded the same way when `param` is a DTensor)."""
    if hasattr(param, "device_mesh"):
        from torch.distributed.tensor import distribute_tensor  # lazy: torch only where tensors are needed

        return distribute_tensor(full.to(param.dtype), param.device_mesh, param.placements)
    return full.to(device=param.device, dtype=param.dtype)


class _StopFlag:
    """SIGINT/SIGTERM set a flag; the loop saves a checkpoint at the end of the step and stops."""

    def __init__(self) -> None:
        self.raised = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, signum, frame) -> None:
        if self.raised:  # a second signal: stop now
            raise KeyboardInterrupt
        log.warning("signal %d: finishing this step, writing a checkpoint, then stopping", signum)
        self.raised = True

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


class Trainer:
    def __init__(self, cfg: TrainConfig, recipe: Recipe, out_dir: str | Path, env: DistEnv | None = None) -> None:
        self.cfg, self.recipe, self.out = cfg, recipe, Path(out_dir)
        self.env = env or DistEnv()
        if cfg.batch_size % self.env.world_size:
            raise ValueError(f"batch_size {cfg.batch_size} is not divisible by the world size {self.env.world_size}")
        self.per_rank = cfg.batch_size // self.env.world_size
        self.use_amp = cfg.bf16 and self.env.device.type == "cuda"

    # ------------------------------------------------------------------ setup

    def _setup(self, resume: Path | None) -> None:
        cfg, env, recipe = self.cfg, self.env, self.recipe
        if cfg.deterministic:
            torch.use_deterministic_algorithms(True)
        state = None
        if resume is not None:
            resume = ckpt_io.latest_checkpoint(resume)
            state = ckpt_io.load_trainer_state(resume)
        model = self._model(resume, state)
        model.to(env.device)
        set_fast_step(model, cfg.fast_step)
        self.strategy = recipe.strategy if env.distributed else "none"
        self.wrapped = wrap(model, self.strategy, env)
        self.model = unwrap(self.wrapped)
        self._cpu_copy = None
        if self.strategy == "fsdp" and env.is_main:  # full weights are gathered into this copy to save
            self._cpu_copy = recipe.load_model(resume) if resume is not None else recipe.build_model()
        self._compiled = compile_for_training(self.model) if cfg.compile and cfg.fast_step and \
            self.strategy == "none" else {}
        named = dict(self.model.named_parameters())
        self.trained = [(n, named[n]) for n in self.trained_names]
        self.optimizer = build_optimizer(self.trained, cfg)
        self.scheduler = build_scheduler(self.optimizer, cfg)
        self.ema = EMA(self.trained, cfg.ema_decay) if cfg.ema else None
        self.step = 0
        if resume is not None:
            self._restore(resume, state)
        self._loader(seed_everything_after=resume is None)
        self._outputs()

    def _model(self, resume: Path | None, state: dict | None) -> nn.Module:
        """A new model, or the checkpoint's with its trained parameters (the run's settings must match);
        sets trained_names."""
        cfg, recipe = self.cfg, self.recipe
        if resume is None:
            model = recipe.build_model()
            self.trained_names = freeze(model, recipe.frozen)
            return model
        saved = TrainConfig.from_dict(state["train_config"])
        for key in ("seed", "batch_size", "stage", "policy", "datasets", "dataset_weights", "views"):
            if getattr(saved, key) != getattr(cfg, key):
                raise ckpt_io.CheckpointError(
                    f"cannot resume {resume}: {key} was {getattr(saved, key)!r}, now {getattr(cfg, key)!r}")
        model = recipe.load_model(resume)
        raw = ckpt_io.load_tensors(resume / "train_model.safetensors")
        params = dict(model.named_parameters())
        missing = sorted(set(raw) - set(params))
        if missing:
            raise ckpt_io.CheckpointError(f"{resume}: trained parameters not in the model: {missing[:5]}")
        with torch.no_grad():
            for n, t in raw.items():
                params[n].copy_(t)
        self.trained_names = freeze(model, recipe.frozen)
        if set(self.trained_names) != set(raw):
            raise ckpt_io.CheckpointError(f"{resume}: the trained parameter set differs from the checkpoint's")
        return model

    def _loader(self, seed_everything_after: bool) -> None:
        """The rank's mixture sampler (at the current step) and data loader."""
        cfg, env, recipe = self.cfg, self.env, self.recipe
        seed_rank = cfg.seed * 1000 + env.rank
        self.sampler = MixtureSampler(recipe.sizes, recipe.weights, seed=cfg.seed, rank=env.rank,
                                      world_size=env.world_size)
        self.sampler.set_position(self.step * self.per_rank)
        self.loader = DataLoader(
            recipe.train_dataset, batch_size=self.per_rank, sampler=self.sampler, collate_fn=recipe.collate,
            num_workers=cfg.num_workers, generator=torch.Generator().manual_seed(seed_rank),
            persistent_workers=cfg.num_workers > 0, pin_memory=env.device.type == "cuda",
        )
        if seed_everything_after:
            seed_everything(seed_rank)  # the loss's noise / timesteps / RTC prefixes draw from here

    def _outputs(self) -> None:
        """TensorBoard (main rank, when on) and the run's train_config.json."""
        cfg, env = self.cfg, self.env
        self.writer = None
        if env.is_main and cfg.tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter  # lazy: tensorboard loads only when logging is on

                self.writer = SummaryWriter(str(self.out / "tb"))
            except ImportError as exc:  # tensorboard is a pinned dependency; say so if it is absent
                log.warning("TensorBoard logging off: %s", exc)
        if env.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            ckpt_io.write_json(self.out / "train_config.json", {"train_config": cfg.to_dict(), **self.recipe.describe})

    def _restore(self, ckpt: Path, state: dict) -> None:
        opt = ckpt_io.load_optimizer_state(ckpt)
        if self.strategy == "fsdp":
            # lazy: torch only where tensors are needed
            from torch.distributed.checkpoint.state_dict import StateDictOptions, set_optimizer_state_dict

            set_optimizer_state_dict(self.wrapped, self.optimizer, optim_state_dict=opt,
                                     options=StateDictOptions(full_state_dict=True))
        else:
            self.optimizer.load_state_dict(opt)
        kernel = optimizer_kernel(self.trained, self.cfg)  # this run's, not the saved run's fast_step
        for group in self.optimizer.param_groups:
            group.update({"fused": None, "foreach": None, **kernel})
        self.scheduler.load_state_dict(state["scheduler"])
        before = self.scheduler.get_last_lr()[0]
        changes = relay_schedule(self.scheduler, self.cfg)
        if changes and self.env.is_main:
            log.warning("%s: the learning-rate schedule is laid out again for this run (%s): from step %d "
                        "on the lr follows a fresh run with these settings (lr at step %d: %.3g -> %.3g)",
                        ckpt, ", ".join(changes), int(state["step"]), int(state["step"]), before,
                        self.scheduler.get_last_lr()[0])
        if self.ema is not None:
            shadow = ckpt_io.load_tensors(ckpt / "ema.safetensors")
            named = dict(self.trained)
            self.ema.load_state_dict({n: _like(named[n], t).float() for n, t in shadow.items() if n in named},
                                     state["ema_updates"])
        self.step = int(state["step"])
        own = ckpt_io.restore_rng(ckpt, state, self.env.rank, self.env.world_size)
        if not own:  # saved at another world size: a fresh, distinct stream per rank
            log.warning("%s: saved with world size %s; reseeding the per-rank RNG", ckpt, state.get("world_size"))
            torch.manual_seed(int(state["rank_seed_offset"]) + self.env.rank + self.step)
        log.info("resumed from %s at step %d", ckpt, self.step)

    # ------------------------------------------------------------------ checkpoint

    def save(self, val: dict | None = None) -> Path | None:
        """Collective under FSDP (every rank gathers); rank 0 writes."""
        env = self.env
        trained = {n: _full(p) for n, p in self.trained}
        ema = {n: _full(t) for n, t in self.ema.shadow.items()} if self.ema is not None else None
        if self.strategy == "fsdp":
            from torch.distributed.checkpoint.state_dict import (  # lazy: torch only where tensors are needed
                StateDictOptions,
                get_model_state_dict,
                get_optimizer_state_dict,
            )

            opts = StateDictOptions(full_state_dict=True, cpu_offload=True)
            full_model = get_model_state_dict(self.wrapped, options=opts)
            opt_sd = get_optimizer_state_dict(self.wrapped, self.optimizer, options=opts)
        else:
            full_model, opt_sd = None, self.optimizer.state_dict()
        rank_rng = _gather_rng(env)
        if not env.is_main:
            _barrier(env)  # the checkpoint exists on every rank's return
            return None

        def save_model(d: Path) -> None:
            if self.strategy == "fsdp":
                sd = {k[len("model."):] if k.startswith("model.") else k: v for k, v in full_model.items()}
                if ema is not None:
                    sd.update(ema)
                self._cpu_copy.load_state_dict(sd, strict=False)
                self.recipe.save_model(self._cpu_copy, d)
            elif self.ema is not None:
                with self.ema.applied(self.trained):
                    self.recipe.save_model(self.model, d)
            else:
                self.recipe.save_model(self.model, d)

        state = {
            "scheduler": self.scheduler.state_dict(),
            "ema_updates": self.ema.num_updates if self.ema is not None else 0,
            "data_position": {"per_rank_samples_seen": self.step * self.per_rank,
                              "global_samples_seen": self.step * self.cfg.batch_size,
                              "epoch_len": self.sampler.epoch_len},
            "rank_seed_offset": self.cfg.seed * 1000,
            "world_size": env.world_size,
            "train_config": self.cfg.to_dict(),
            "val": val or {},
            **self.recipe.describe,
        }
        path = ckpt_io.save_checkpoint(self.out, self.step, save_model=save_model, trained=trained, ema=ema,
                                       optimizer_state=opt_sd, trainer_state=state, keep_last=self.cfg.keep_last,
                                       rank_rng=rank_rng)
        _barrier(env)
        return path

    # ------------------------------------------------------------------ validation

    @torch.no_grad()
    def validate(self) -> dict:
        """Mean loss terms (and extra metrics) over the held-out batches, with the EMA weights.

        The RNG is forked and reseeded, so every validation sees the same noise and it does not
        disturb training's random stream.
        """
        ds = self.recipe.val_dataset
        if ds is None or len(ds) == 0:
            return {}
        n = min(len(ds), self.cfg.val_batches * self.per_rank)
        idx = np.linspace(0, len(ds) - 1, n).round().astype(int)
        loader = DataLoader(torch.utils.data.Subset(ds, idx.tolist()), batch_size=self.per_rank,
                            collate_fn=self.recipe.collate, num_workers=0)
        self.model.eval()
        sums: dict[str, float] = {}
        count = 0
        ctx = self.ema.applied(self.trained) if self.ema is not None else nullcontext()
        devices = [self.env.device.index or 0] if self.env.device.type == "cuda" else []
        with ctx, torch.random.fork_rng(devices=devices):
            torch.manual_seed(self.cfg.seed + 10_007)
            for batch in loader:
                batch = to_device(batch, self.env.device)
                with torch.autocast("cuda", dtype=torch.bfloat16, enabled=self.use_amp):
                    loss, metrics = self.model.compute_loss(batch)
                    extra = self.recipe.validate_extra(self.model, batch) if self.recipe.validate_extra else {}
                vals = {"loss": float(loss), **{k: float(v) for k, v in metrics.items()}, **extra}
                for k, v in vals.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
        self.model.train()
        return {k: v / count for k, v in sums.items()}

    # ------------------------------------------------------------------ loop

    def fit(self, resume: str | Path | None = None, steps: int | None = None) -> TrainResult:
        """Train until `steps` (default cfg.steps) total steps; returns losses and validation history."""
        self._setup(Path(resume) if resume is not None else None)
        total = self.cfg.steps if steps is None else steps
        cfg, env = self.cfg, self.env
        losses, val_history = [], []
        last_ckpt, interrupted = None, False
        try:
            from tqdm import tqdm  # lazy: progress bars only here

            bar = tqdm(total=total, initial=self.step, desc=f"{cfg.stage}", disable=not env.is_main,
                       dynamic_ncols=True, leave=True)
            it = iter(self.loader)
            rate = None
            if cfg.val_at_start and self.step == 0:
                self._validate_into(val_history)
            with _StopFlag() as stop:
                while self.step < total:
                    t0 = time.perf_counter()
                    loss, metrics, gnorm = self._train_step(next(it))
                    losses.append(loss)
                    sps = cfg.batch_size / max(time.perf_counter() - t0, 1e-9)
                    rate = sps if rate is None else 0.9 * rate + 0.1 * sps
                    bar.update(1)
                    bar.set_postfix(loss=f"{loss:.4f}", samples_s=f"{rate:.1f}")
                    self._log_train(loss, metrics, gnorm, sps)
                    done = self.step >= total
                    val = None
                    if (cfg.val_every and self.step % cfg.val_every == 0) or done:
                        val = self._validate_into(val_history)
                    stopping = any_rank(stop.raised, env)
                    if (cfg.save_every and self.step % cfg.save_every == 0) or done or stopping:
                        last_ckpt = self.save(val) or last_ckpt
                    if stopping:
                        interrupted = True
                        break
            bar.close()
        finally:
            self.close()
        return TrainResult(losses=losses, val_history=val_history, checkpoint=last_ckpt, step=self.step,
                           interrupted=interrupted)

    def _train_step(self, batch) -> tuple[float, dict[str, float], float]:
        """One optimizer step on `batch`; -> (loss, metrics, grad norm), loss and metrics averaged over ranks."""
        cfg, env = self.cfg, self.env
        batch = to_device(batch, env.device)
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=self.use_amp), swapped_in(self.model, self._compiled):
            loss, metrics = self.wrapped(batch)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite loss {float(loss)} at step {self.step}")
        if self.recipe.loss_count is not None and env.distributed:
            n = float(self.recipe.loss_count(metrics, batch))
            n_all = all_mean([n], env)[0] * env.world_size
            loss = loss * (n * env.world_size / max(n_all, 1e-12))
        loss.backward()
        params = [p for _, p in self.trained]
        gnorm = torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip if cfg.grad_clip > 0 else math.inf)
        gnorm = float(_full(gnorm)) if torch.is_tensor(gnorm) else float(gnorm)
        self.optimizer.step()
        self.scheduler.step()
        self.optimizer.zero_grad(set_to_none=True)
        if self.ema is not None:
            self.ema.update(self.trained)
        self.step += 1
        keys = sorted(metrics)
        vals = all_mean([float(loss.detach())] + [float(metrics[k]) for k in keys], env)
        return vals[0], dict(zip(keys, vals[1:], strict=True)), gnorm

    def _log_train(self, loss: float, metrics: dict[str, float], gnorm: float, samples_per_s: float) -> None:
        if self.writer is None or self.step % max(self.cfg.log_every, 1) != 0:
            return
        self.writer.add_scalar("train/loss", loss, self.step)
        for k, v in metrics.items():
            self.writer.add_scalar(f"train/{k}", v, self.step)
        self.writer.add_scalar("train/lr", self.scheduler.get_last_lr()[0], self.step)
        self.writer.add_scalar("train/grad_norm", gnorm, self.step)
        self.writer.add_scalar("train/samples_per_s", samples_per_s, self.step)

    def _validate_into(self, history: list[dict]) -> dict | None:
        """Validate now; a result is appended to `history` (with the step) and logged."""
        val = self.validate()
        if val:
            history.append({"step": self.step, **val})
            self._log_val(val)
        return val

    def _log_val(self, val: dict) -> None:
        if not self.env.is_main:
            return
        log.info("step %d validation: %s", self.step, json.dumps({k: round(v, 6) for k, v in val.items()}))
        if self.writer is not None:
            for k, v in val.items():
                self.writer.add_scalar(f"val/{k}", v, self.step)

    def close(self) -> None:
        """Release the model, optimizer and loader (before the process group is destroyed)."""
        if getattr(self, "writer", None) is not None:
            self.writer.close()
            self.writer = None
        for name in ("loader", "optimizer", "scheduler", "ema", "wrapped", "model", "trained", "_cpu_copy",
                     "_compiled"):
            if hasattr(self, name):
                setattr(self, name, None)


def _gather_rng(env: DistEnv) -> dict[str, torch.Tensor] | None:
    """Every rank's torch generator state (a uint8 tensor; all_gather, nothing pickled)."""
    if not env.distributed:
        return None
    import torch.distributed as dist  # lazy: torch only where tensors are needed

    out = {}
    kinds = [("torch", torch.get_rng_state)]
    if env.device.type == "cuda":
        kinds.append(("cuda", lambda: torch.cuda.get_rng_state(env.device)))
    for name, get in kinds:
        mine = get()
        dev = env.device if env.device.type == "cuda" else torch.device("cpu")
        parts = [torch.empty_like(mine, device=dev) for _ in range(env.world_size)]
        dist.all_gather(parts, mine.to(dev))
        out.update({f"{name}.rank{r}": p.cpu() for r, p in enumerate(parts)})
    return out


def _barrier(env: DistEnv) -> None:
    if env.distributed:
        import torch.distributed as dist  # lazy: torch only where tensors are needed

        dist.barrier()
