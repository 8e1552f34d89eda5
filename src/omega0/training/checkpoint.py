"""Training checkpoints: one directory per step, written under a temporary name and renamed.

    RUN/step-00001000/
        model.safetensors, config.json, norm_stats.json   the policy (save_pretrained; EMA
                                                          weights when EMA is on) -> from_pretrained
        train_model.safetensors    the raw (non-EMA) trained parameters, for resuming
        ema.safetensors            the EMA shadow weights (when EMA is on)
        optimizer.safetensors      AdamW state tensors;  optimizer.json: the rest of its state
        rng.safetensors            torch CPU (and CUDA) generator states
        trainer_state.json         step, scheduler, data position, python/numpy RNG, metrics,
                                   and the full training config (train_config)

Nothing is pickled: tensors go to safetensors, everything else to JSON. A SIGKILL during a
write leaves only a `.tmp-*` directory beside the previous complete checkpoints, which
`latest_checkpoint` ignores (and the next save sweeps away).

Re-saving a step that exists swaps two directories in two renames:

    step-N -> .tmp-old-step-N-PID      (1)
    .tmp-step-N-PID -> step-N          (2)

A kill between (1) and (2) leaves step-N only under `.tmp-*` names, both complete. Neither
copy is lost: `list_checkpoints` counts the newer complete one as step N (the new write, else
the old one), and the next save puts it back under its name (`recover_swaps`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import random
import re
import shutil
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from omega0.errors import CheckpointError  # the models' error too: one `except` catches both
from omega0.fileio import atomic_write_json, replace_dir

log = logging.getLogger(__name__)

STEP_RE = re.compile(r"^step-(\d{8})$")
NEW_RE = re.compile(r"^\.tmp-step-(\d{8})-\d+$")  # a write in progress (complete once STATE_FILE exists)
OLD_RE = re.compile(r"^\.tmp-old-step-(\d{8})-\d+$")  # a checkpoint moved aside to be replaced
STATE_FILE = "trainer_state.json"


def step_dir_name(step: int) -> str:
    return f"step-{step:08d}"


def _complete(p: Path) -> bool:
    return p.is_dir() and (p / STATE_FILE).is_file()


def _by_step(run_dir: Path, pattern: re.Pattern) -> dict[int, Path]:
    """Complete directories whose name matches `pattern`, by step (the newest-modified per step)."""
    out: dict[int, Path] = {}
    for p in run_dir.iterdir():
        m = pattern.match(p.name)
        if m and _complete(p):
            step = int(m.group(1))
            if step not in out or p.stat().st_mtime > out[step].stat().st_mtime:
                out[step] = p
    return out


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """Complete checkpoints of a run, oldest first.

    A step whose `step-N` directory is missing because a re-save was killed between its two
    renames is listed under its `.tmp-*` name: the finished new write, else the old copy.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    found = _by_step(run_dir, STEP_RE)
    new, old = _by_step(run_dir, NEW_RE), _by_step(run_dir, OLD_RE)
    for step in old:  # only a swap cut short leaves an old copy behind
        if step not in found:
            found[step] = new.get(step, old[step])
    return [found[s] for s in sorted(found)]


def recover_swaps(run_dir: str | Path) -> list[Path]:
    """Finish re-saves cut short between their two renames: put the complete copy (the new write,
    else the old one) back under `step-N`, drop the other. Returns the checkpoints recovered."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    recovered = []
    new = _by_step(run_dir, NEW_RE)
    for p in sorted(run_dir.iterdir()):
        m = OLD_RE.match(p.name)
        if not m:
            continue
        step = int(m.group(1))
        final = run_dir / step_dir_name(step)
        if not _complete(final) and _complete(p):
            source = new.pop(step, p)
            if final.exists():
                shutil.rmtree(final, ignore_errors=True)
            os.replace(source, final)
            log.warning("recovered checkpoint %s from %s (a re-save was cut short)", final, source.name)
            recovered.append(final)
        if p.exists():
            shutil.rmtree(p, ignore_errors=True)
    if recovered:
        _fsync_dir(run_dir)
    return recovered


def latest_checkpoint(path: str | Path) -> Path:
    """`path` itself if it is a checkpoint, else the newest complete checkpoint of the run `path`."""
    path = Path(path)
    if (path / STATE_FILE).is_file():
        return path
    if not path.exists():
        raise CheckpointError(f"{path} does not exist (give a run directory or one of its step-XXXXXXXX checkpoints)")
    found = list_checkpoints(path)
    if not found:
        raise CheckpointError(f"no complete checkpoint (a step-XXXXXXXX dir with {STATE_FILE}) in {path}")
    return found[-1]


def resolve_checkpoint(path: str | Path) -> Path:
    """`path` if it holds a policy (config.json, e.g. the shipped one), else the latest complete
    checkpoint of the run `path`."""
    path = Path(path)
    return path if (path / "config.json").is_file() else latest_checkpoint(path)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_json(path: Path, obj) -> None:
    atomic_write_json(path, obj, indent=2, sort_keys=True)


def save_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    """safetensors.save_file on contiguous CPU copies (shared storage is not allowed there)."""
    save_file({k: v.detach().cpu().contiguous().clone() for k, v in tensors.items()}, str(path))


# --------------------------------------------------------------------------- optimizer state


def optimizer_to_flat(sd: dict) -> tuple[dict[str, torch.Tensor], dict]:
    """Split an optimizer state_dict into tensors (safetensors) and JSON-able metadata."""
    tensors, meta_state = {}, {}
    for pid, st in sd["state"].items():
        entry = {}
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{pid}.{k}"] = v
                entry[k] = {"tensor": f"{pid}.{k}"}
            else:
                entry[k] = {"value": v}
        meta_state[str(pid)] = entry
    return tensors, {"state": meta_state, "param_groups": sd["param_groups"]}


def optimizer_from_flat(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state = {}
    for pid, entry in meta["state"].items():
        state[int(pid)] = {k: tensors[v["tensor"]] if "tensor" in v else v["value"] for k, v in entry.items()}
    return {"state": state, "param_groups": meta["param_groups"]}


# --------------------------------------------------------------------------- RNG state


def rng_state() -> tuple[dict, dict[str, torch.Tensor]]:
    py = random.getstate()
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    np_state = [name, [int(k) for k in keys], int(pos), int(has_gauss), float(gauss)]
    meta = {"python": [py[0], list(py[1]), py[2]], "numpy": np_state}
    tensors = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        tensors["cuda"] = torch.cuda.get_rng_state()
    return meta, tensors


def set_rng_state(meta: dict, tensors: dict[str, torch.Tensor]) -> None:
    v, internal, gauss = meta["python"]
    random.setstate((v, tuple(internal), gauss))
    name, keys, pos, has_gauss, gauss = meta["numpy"]
    np.random.set_state((name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, gauss))
    torch.set_rng_state(tensors["torch"])
    if "cuda" in tensors and torch.cuda.is_available():
        torch.cuda.set_rng_state(tensors["cuda"])


# --------------------------------------------------------------------------- save / load


def save_checkpoint(
    run_dir: str | Path,
    step: int,
    *,
    save_model,
    trained: dict[str, torch.Tensor],
    ema: dict[str, torch.Tensor] | None,
    optimizer_state: dict,
    trainer_state: dict,
    keep_last: int,
    rank_rng: dict[str, torch.Tensor] | None = None,
    latent_space: dict | None = None,
) -> Path:
    """Write RUN/step-XXXXXXXX atomically and prune to the newest `keep_last` checkpoints.

    `save_model(dir)` writes the policy files (model.safetensors, config.json, norm_stats.json).
    `rank_rng`: every rank's torch generator state ("torch.rank{r}"), gathered by the trainer.
    `latent_space`: the controller whose latent the policy predicts (`latent_space(kind, fp)`); else
    trainer_state["latent_space"], else $OMEGA0_LATENT_SPACE; written as latent_space.json.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    recover_swaps(run_dir)  # a re-save killed between its renames: its complete copy back under step-N
    for stale in run_dir.glob(".tmp-step-*"):  # leftovers of a killed write
        shutil.rmtree(stale, ignore_errors=True)
    final = run_dir / step_dir_name(step)
    tmp = run_dir / f".tmp-{final.name}-{os.getpid()}"
    tmp.mkdir()
    save_model(tmp)
    _save_latent_space(tmp, latent_space, trainer_state)
    save_tensors(tmp / "train_model.safetensors", trained)
    if ema is not None:
        save_tensors(tmp / "ema.safetensors", ema)
    opt_tensors, opt_meta = optimizer_to_flat(optimizer_state)
    save_tensors(tmp / "optimizer.safetensors", opt_tensors)
    write_json(tmp / "optimizer.json", opt_meta)
    rng_meta, rng_tensors = rng_state()
    rng_tensors.update(rank_rng or {})
    save_tensors(tmp / "rng.safetensors", rng_tensors)
    write_json(tmp / STATE_FILE, {**trainer_state, "rng": rng_meta, "step": step})  # last: marks complete
    _fsync_dir(tmp)
    # a step saved again (e.g. a signal right after a periodic save) replaces the first
    replace_dir(tmp, final, run_dir / f".tmp-old-{final.name}-{os.getpid()}")
    _fsync_dir(run_dir)
    for old in list_checkpoints(run_dir)[:-keep_last]:
        shutil.rmtree(old, ignore_errors=True)
    log.info("saved checkpoint %s", final)
    return final


def load_trainer_state(ckpt: Path) -> dict:
    try:
        with open(ckpt / STATE_FILE) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"cannot read {ckpt / STATE_FILE}: {exc}") from exc


def load_tensors(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise CheckpointError(f"checkpoint file missing: {path}")
    return load_file(str(path))


def load_optimizer_state(ckpt: Path) -> dict:
    with open(ckpt / "optimizer.json") as f:
        meta = json.load(f)
    return optimizer_from_flat(load_tensors(ckpt / "optimizer.safetensors"), meta)


def restore_rng(ckpt: Path, state: dict, rank: int = 0, world_size: int = 1) -> bool:
    """Restore the RNG states; under DDP/FSDP this rank's own torch state when it was saved
    at the same world size. Returns whether the torch state is this rank's."""
    tensors = load_tensors(ckpt / "rng.safetensors")
    set_rng_state(state["rng"], tensors)
    if world_size == 1:
        return True
    own = tensors.get(f"torch.rank{rank}")
    if own is not None and int(state.get("world_size", 1)) == world_size:
        torch.set_rng_state(own)
        if f"cuda.rank{rank}" in tensors and torch.cuda.is_available():
            torch.cuda.set_rng_state(tensors[f"cuda.rank{rank}"])
        return True
    return False


# --------------------------------------------------------------------------- latent-space identity
# A policy predicts latents of one controller: the simulator's motion codec, or one SONIC
# release's decoder. Each has its own latent space, so a checkpoint records which one in
# `latent_space.json` beside its config:
#     {"kind": "sim-codec", "fingerprint": "<16 hex>"}   the codec's encoder + FSQ grid
#     {"kind": "sonic", "fingerprint": "<16 hex>"}       sha256 of SONIC's model_decoder.onnx
# A checkpoint saved without the file (the ones shipped before it existed) reads as the
# simulator codec's space when its config is the `sim` preset, else as unknown.
LATENT_SPACE_FILE = "latent_space.json"
LATENT_SPACE_ENV = "OMEGA0_LATENT_SPACE"  # "sim" or "sonic:<sha256 of model_decoder.onnx>", read at save time
SIM_CODEC, SONIC, UNKNOWN = "sim-codec", "sonic", "unknown"
_SIM_CODEC_DIR = Path(__file__).resolve().parents[1] / "sim" / "assets" / "controller"
# the codec's parts that define its latent: the encoder and its input normalization (not the decoder,
# which can be refitted under a frozen encoder without moving a latent)
_SIM_LATENT_PARTS = ("encoder.", "proprio_mean", "proprio_std", "rel_mean", "rel_std")
_SIM_LATENT_CONFIG = ("window", "frame_dim", "proprio_dim", "tokens", "token_dim", "levels", "relative_joints")


def sim_codec_fingerprint(controller_dir: str | Path | None = None) -> str:
    """16 hex digits identifying a simulator codec's latent space (default: the shipped codec)."""
    from safetensors.numpy import load_file as load_np  # lazy: torch only where tensors are needed

    d = Path(controller_dir) if controller_dir else _SIM_CODEC_DIR
    try:
        cfg = json.loads((d / "config.json").read_text())["config"]
        tensors = load_np(str(d / "model.safetensors"))
    except (OSError, KeyError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"cannot read the simulator codec in {d}: {exc}") from exc
    h = hashlib.sha256(json.dumps({k: cfg.get(k) for k in _SIM_LATENT_CONFIG}, sort_keys=True).encode())
    for name in sorted(tensors):
        if name.startswith(_SIM_LATENT_PARTS):
            arr = np.ascontiguousarray(tensors[name])
            h.update(f"{name}:{arr.dtype.str}:{arr.shape}".encode())
            h.update(arr.tobytes())
    return h.hexdigest()[:16]


def sonic_decoder_fingerprint(decoder: str | Path) -> str:
    """16 hex digits of the sha256 of a SONIC model_decoder.onnx (the file's bytes)."""
    path = Path(decoder)
    if not path.is_file():
        raise CheckpointError(f"SONIC decoder {path} not found (gear_sonic_deploy/policy/release/model_decoder.onnx)")
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def latent_space(kind: str, fingerprint: str) -> dict:
    if kind not in (SIM_CODEC, SONIC):
        raise ValueError(f"latent space kind must be {SIM_CODEC!r} or {SONIC!r}, got {kind!r}")
    fp = str(fingerprint).strip().lower()
    if len(fp) < 16 or any(c not in "0123456789abcdef" for c in fp):
        raise ValueError(f"latent space fingerprint must be >= 16 hex digits, got {fingerprint!r}")
    return {"kind": kind, "fingerprint": fp[:16]}


def describe_latent_space(space: dict) -> str:
    if space.get("kind") == UNKNOWN:
        return "an unrecorded latent space"
    name = "the simulator codec" if space["kind"] == SIM_CODEC else "the SONIC decoder"
    return f"{name}'s latent space ({space['kind']}:{space['fingerprint']})"


def latent_space_from_spec(spec: str) -> dict:
    """'sim' | 'sim-codec:<hex>' | 'sonic:<hex>' | 'sonic:<path to model_decoder.onnx>'."""
    spec = spec.strip()
    if spec in ("sim", SIM_CODEC):
        return latent_space(SIM_CODEC, sim_codec_fingerprint())
    kind, sep, rest = spec.partition(":")
    if not sep:
        raise ValueError(f"{LATENT_SPACE_ENV}={spec!r}: give 'sim', 'sim-codec:HEX' or 'sonic:HEX|DECODER.onnx'")
    if kind == SONIC and rest.endswith(".onnx"):
        return latent_space(SONIC, sonic_decoder_fingerprint(rest))
    return latent_space(kind, rest)


def write_latent_space(ckpt_dir: str | Path, space: dict) -> Path:
    path = Path(ckpt_dir) / LATENT_SPACE_FILE
    write_json(path, latent_space(space["kind"], space["fingerprint"]))
    return path


def read_latent_space(ckpt_dir: str | Path) -> dict:
    """The checkpoint's latent space; for a file-less `sim` checkpoint the shipped codec's."""
    d = Path(ckpt_dir)
    path = d / LATENT_SPACE_FILE
    if path.is_file():
        try:
            rec = json.loads(path.read_text())
            return latent_space(rec["kind"], rec["fingerprint"])
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{path} is malformed: {exc}") from exc
    try:
        preset = json.loads((d / "config.json").read_text()).get("config", {}).get("name")
    except (OSError, json.JSONDecodeError, AttributeError):
        preset = None
    if preset == "sim":
        return {**latent_space(SIM_CODEC, sim_codec_fingerprint()), "inferred": True}
    return {"kind": UNKNOWN, "fingerprint": None}


def check_latent_space(ckpt_dir: str | Path, expected: dict, user: str, allow_unknown: bool = False) -> dict:
    """Raise CheckpointError naming both latent spaces unless the checkpoint speaks `expected`."""
    have = read_latent_space(ckpt_dir)
    if have["kind"] == UNKNOWN:
        if allow_unknown:
            log.warning("%s: %s does not record its latent space; assuming %s", user, ckpt_dir,
                        describe_latent_space(expected))
            return have
        raise CheckpointError(
            f"{ckpt_dir} does not record which latent space it predicts, and this controller speaks "
            f"{describe_latent_space(expected)}; record it with `omega0 deploy stamp --checkpoint {ckpt_dir} "
            f"--sonic-decoder model_decoder.onnx` (or --sim) if you know it")
    if have["kind"] != expected["kind"] or have["fingerprint"] != expected["fingerprint"]:
        raise CheckpointError(
            f"{ckpt_dir} predicts {describe_latent_space(have)}, but this controller speaks "
            f"{describe_latent_space(expected)}; its latents would be meaningless here")
    return have


def _save_latent_space(tmp: Path, latent: dict | None, trainer_state: dict) -> None:
    """At save time: the explicit record, else trainer_state['latent_space'], else $OMEGA0_LATENT_SPACE."""
    if latent is None and isinstance(trainer_state.get("latent_space"), dict):
        latent = trainer_state["latent_space"]
    if latent is None and os.environ.get(LATENT_SPACE_ENV, "").strip():
        latent = latent_space_from_spec(os.environ[LATENT_SPACE_ENV])
    if latent is not None:
        write_latent_space(tmp, latent)


def check_sim_latent_space(checkpoint: str | Path, controller_dir: str | Path | None, user: str) -> dict:
    """A policy checkpoint (or run) driven through the simulator codec in `controller_dir`."""
    expected = latent_space(SIM_CODEC, sim_codec_fingerprint(controller_dir))
    return check_latent_space(resolve_checkpoint(checkpoint), expected, user, allow_unknown=True)
