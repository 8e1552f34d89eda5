"""`omega0 sim fit-controller`: gather the motions, train the codec (and a fine-tuning round on the states
it visits), report its errors, save it."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
import torch

from omega0.data.human_motion import load_motions
from omega0.sim.codec.fit import (
    FitConfig,
    fit_codec,
    freeze_latent,
    reconstruction_error,
    same_latents,
    with_new_decoder,
)
from omega0.sim.codec.motion import synthetic_samples
from omega0.sim.codec.samples import (
    closed_loop_samples,
    expert_codec_samples,
    expert_samples,
    human_samples,
    synthetic_tracking_error,
)
from omega0.sim.collect import tracking_error
from omega0.sim.controller import DEFAULT_DIR, MotionCodec, get_codec_config
from omega0.sim.tasks import TASKS

logger = logging.getLogger(__name__)


SOURCES = ("synthetic", "experts", "mixed")


@dataclass(frozen=True)
class FitControllerConfig:
    """One `omega0 sim fit-controller` run: the training motions, the codec, where it is saved."""

    out: str | None = None  # checkpoint directory (default: the shipped asset dir)
    steps: int = 3000  # optimizer steps of the first round (the fine-tuning round adds half as many)
    preset: str = "sim"  # codec size preset
    source: str = "mixed"  # training motions: synthetic, the task experts' references, or both
    motions: int = 400  # synthetic motions (8 s each)
    closed_loop_motions: int = 40  # synthetic motions tracked through the first codec (fine-tuning round)
    expert_episodes: int = 4  # expert episodes per task for expert motions
    task_episodes: tuple[tuple[str, int], ...] = ()  # (task, episodes): more (or fewer) for some tasks
    tasks: tuple[str, ...] = ()  # tasks for expert motions (default: all)
    track_episodes: int = 2  # expert episodes per task for the tracking report
    seed: int = 0
    joints: str = "absolute"  # absolute joint targets, or relative to the current joints
    latent_noise: float = 0.05  # std of the noise on the latent the decoder sees in training
    temporal_weight: float = 0.005  # weight of the consecutive-frame latent difference
    threads: int = 1  # torch CPU threads
    workers: int = 1  # parallel processes for the expert episodes
    init: str | None = None  # fine-tune this codec checkpoint (its config and normalization kept)
    # Fine-tune its decoder only: the encoder is frozen, so the latents it emits do not change and
    # policies trained on them (and their datasets) stay valid; the decoder learns new motions.
    decoder_only: bool = False
    human: str | None = None  # human motion retargeted to the G1 among the motions: 'holosoma' or .npz file(s)
    human_repeat: int = 4  # each human sample this many times
    wheel: str | None = None  # the holosoma wheel (default: found as `omega0 human` finds it)
    # The decoder's width and depth (default: the preset's, or --init's). With --init and a size other
    # than its decoder's, the decoder starts afresh at this size (with --decoder-only, under its encoder).
    decoder_hidden: int | None = None
    decoder_depth: int | None = None

    def __post_init__(self) -> None:
        if self.decoder_only and not self.init:
            raise ValueError("--decoder-only fine-tunes an existing codec; give it with --init DIR")
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        if self.joints not in ("absolute", "relative"):
            raise ValueError(f"joints must be 'absolute' or 'relative', got {self.joints!r}")
        if self.human_repeat < 1:
            raise ValueError(f"human_repeat must be >= 1, got {self.human_repeat}")


def fit_controller(cfg: FitControllerConfig) -> dict:
    """Gather motions, train, report, save; returns the report."""
    torch.set_num_threads(max(1, cfg.threads))
    # read first: a bad source fails before minutes of expert episodes
    human_raws = load_motions(cfg.human, cfg.wheel) if cfg.human else None
    init, config = _codec_config(cfg)
    fit = FitConfig(steps=cfg.steps, seed=cfg.seed, num_motions=cfg.motions)
    episodes = {"*": cfg.expert_episodes, **dict(cfg.task_episodes)}
    data = _gather(cfg, config, fit, episodes, human_raws)
    logger.info("training the motion codec on %d samples (%s)", len(data.ref), data.sources)
    codec, report = fit_codec(data.ref, data.proprio, config, fit, init=init)
    if cfg.closed_loop_motions > 0 or (data.tasks and cfg.expert_episodes > 0):
        codec, report = _fine_tune(cfg, codec, config, fit, episodes, data)
    report["sources"] = data.sources
    report["preset"] = cfg.preset
    _check(cfg, codec, fit, data, report)
    codec.training_report = report
    out = cfg.out or DEFAULT_DIR
    codec.save(out, report)
    logger.info("saved the motion codec to %s", out)
    return report


@dataclass
class _Samples:
    """The training samples gathered so far, where they came from, and the tasks of the expert motions."""

    ref: np.ndarray
    proprio: np.ndarray
    sources: dict
    tasks: list[str]
    human: tuple[np.ndarray, np.ndarray] | None


def _codec_config(cfg: FitControllerConfig) -> tuple[MotionCodec | None, object]:
    """(the codec to start from or None, the config to train): --init's config (sizes, joints, latent noise)
    is kept and --preset/--joints/... do not apply; a decoder size other than its own starts a new decoder."""
    sizes = {k: v for k, v in (("decoder_hidden", cfg.decoder_hidden), ("decoder_depth", cfg.decoder_depth))
             if v is not None}
    if not cfg.init:
        return None, dataclasses.replace(get_codec_config(cfg.preset), latent_noise=cfg.latent_noise,
                                         temporal_weight=cfg.temporal_weight,
                                         relative_joints=cfg.joints == "relative", **sizes)
    init = MotionCodec.load(cfg.init)
    config = dataclasses.replace(init.config, **sizes)
    if config.decoder_size() != init.config.decoder_size():
        init = with_new_decoder(init, config)
    if cfg.decoder_only:
        freeze_latent(init)
    return init, config


def _gather(cfg: FitControllerConfig, config, fit: FitConfig, episodes: dict, human_raws) -> _Samples:
    """The first round's samples: synthetic motions, the experts' (weighted up by repetition: they are what
    the codec must carry) and human motion (each `human_repeat` times)."""
    parts_r, parts_p, sources = [], [], {}
    if cfg.source in ("synthetic", "mixed"):
        r, p = synthetic_samples(fit.num_motions, fit.motion_length, config.window, fit.seed)
        parts_r.append(r)
        parts_p.append(p)
        sources["synthetic"] = int(len(r))
    tasks: list[str] = []
    if cfg.source in ("experts", "mixed"):
        try:
            tasks = list(cfg.tasks) or sorted(TASKS)
            r, p = expert_samples(tasks, episodes, config.window, fit.seed + 1000, cfg.workers)
            reps = max(1, sources.get("synthetic", 0) // max(1, len(r)))
            parts_r.append(np.concatenate([r] * reps))
            parts_p.append(np.concatenate([p] * reps))
            sources["experts"] = int(len(r))
            sources["expert_repeat"] = reps
        except ImportError as exc:
            if cfg.source == "experts":
                raise ImportError(f"fit-controller: expert motions unavailable ({exc})") from None
            logger.warning("expert motions unavailable (%s); training on synthetic motions only", exc)
            tasks = []
    human = None
    if human_raws is not None:
        human = human_samples(human_raws, config.window, fit.seed + 2000)
        parts_r += [human[0]] * cfg.human_repeat
        parts_p += [human[1]] * cfg.human_repeat
        sources["human"] = int(len(human[0]))
        sources["human_repeat"] = cfg.human_repeat
    return _Samples(np.concatenate(parts_r), np.concatenate(parts_p), sources, tasks, human)


def _fine_tune(cfg: FitControllerConfig, codec: MotionCodec, config, fit: FitConfig, episodes: dict,
               data: _Samples) -> tuple[MotionCodec, dict]:
    """A DAgger-style round: add the states the World visits when tracking through this codec, train on."""
    ref, proprio, sources = data.ref, data.proprio, data.sources
    if cfg.closed_loop_motions > 0:
        r, p = closed_loop_samples(codec, cfg.closed_loop_motions, fit.motion_length, fit.seed + 333)
        sources["closed_loop"] = int(len(r))
        ref, proprio = np.concatenate([ref, r]), np.concatenate([proprio, p])
    if data.tasks and cfg.expert_episodes > 0:
        r, p = expert_codec_samples(codec, data.tasks, episodes, fit.seed + 1000, cfg.workers)
        reps = max(1, sources.get("experts", 0) * sources.get("expert_repeat", 1) // max(1, len(r)))
        sources["closed_loop_experts"] = int(len(r))
        ref, proprio = np.concatenate([ref] + [r] * reps), np.concatenate([proprio] + [p] * reps)
    fine = FitConfig(steps=max(1, fit.steps // 2), seed=fit.seed + 1, lr=fit.lr / 2, num_motions=fit.num_motions)
    codec, report = fit_codec(ref, proprio, config, fine, init=codec)
    report["steps"] = fit.steps + fine.steps
    return codec, report


def _check(cfg: FitControllerConfig, codec: MotionCodec, fit: FitConfig, data: _Samples, report: dict) -> None:
    """The report's held-out checks: reconstruction of other synthetic motions (and of the human ones),
    closed-loop tracking, the experts' tracking; a decoder-only fine-tune must leave the latents as they were."""
    r, p = synthetic_samples(20, fit.motion_length, codec.config.window, fit.seed + 7777)
    report["reconstruction_synthetic_heldout"] = reconstruction_error(codec, r, p)
    if data.human is not None:  # training motions: how well the codec carries them, not a held-out check
        report["reconstruction_human"] = reconstruction_error(codec, *data.human)
        report["human"] = cfg.human
    if cfg.init:
        report["init"] = str(cfg.init)
        report["decoder_only"] = cfg.decoder_only
    if cfg.decoder_only:
        if not same_latents(MotionCodec.load(cfg.init), codec, r, p):
            raise RuntimeError(f"fit-controller: the decoder-only fine-tune changed the latents of {cfg.init}")
        report["latents_unchanged"] = True
    report["tracking_synthetic_heldout"] = synthetic_tracking_error(codec, 10, fit.motion_length, fit.seed + 8888)
    if data.tasks and cfg.track_episodes > 0:
        report["tracking"] = {
            t: tracking_error(codec, t, seeds=[fit.seed + 5000 + i for i in range(cfg.track_episodes)])
            for t in data.tasks
        }


def format_report(report: dict) -> str:
    """The report's reconstruction and tracking errors, as lines for a terminal."""
    lines = []
    rec = report["reconstruction_holdout"]
    lines.append("motion codec reconstruction (held-out samples, decoded next target vs reference):")
    lines.append(f"  joints MAE {rec['joint_mae_rad']:.4f} rad (p99 {rec['joint_p99_rad']:.4f}), base velocity MAE "
                 f"{rec['base_velocity_mae_mps']:.4f} m/s, yaw rate MAE {rec['yaw_rate_mae_radps']:.4f} rad/s, "
                 f"height MAE {rec['height_mae_m']:.4f} m")
    tr = report.get("tracking_synthetic_heldout")
    if tr:
        lines.append("  closed-loop tracking in the World (held-out synthetic motions): joints MAE "
                     f"{tr['joint_mae_rad']:.4f} rad "
                     f"(p99 {tr['joint_p99_rad']:.4f}), base velocity MAE {tr['base_velocity_mae_mps']:.4f} m/s")
    hr = report.get("reconstruction_human")
    if hr:
        lines.append(f"  human motion ({report.get('human')}, training motions): joints MAE "
                     f"{hr['joint_mae_rad']:.4f} rad (p99 {hr['joint_p99_rad']:.4f})")
    for task, tr in report.get("tracking", {}).items():
        lines.append(f"  tracking {task}: joints MAE {tr['joint_mae_rad']:.4f} rad, base position drift "
                     f"{tr['base_pos_err_m']:.4f} m, expert success {tr['success_rate']:.2f}")
    return "\n".join(lines)
