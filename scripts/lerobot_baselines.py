"""LeRobot's own ACT and Diffusion Policy on omega0's pick_and_place data, evaluated over the wire.

NOT part of CI: the full run trains for hours on a CPU. One script does it all:

    python scripts/lerobot_baselines.py setup            # venv outputs/lerobot_baselines/venv: lerobot==0.4.4
    python scripts/lerobot_baselines.py train --policy act --steps 8000
    python scripts/lerobot_baselines.py train --policy diffusion --steps 8000
    python scripts/lerobot_baselines.py eval --policy act --trials 20     # serve + omega0 eval rollout --policy remote
    python scripts/lerobot_baselines.py all              # setup, both trainings, both evaluations
    python scripts/lerobot_baselines.py smoke            # setup + 5 training steps of each + a 1-trial, 60-step eval

Why a venv of its own: LeRobot 0.4.4 (the newest for Python 3.11) needs torch < 2.11, omega0
pins torch 2.13. The two meet only over omega0's policy protocol (docs/protocol.md): the
`serve` subcommand runs in LeRobot's venv, imports LeRobot and never omega0 (it borrows the wire
format from scripts/example_policy_server.py), and `omega0 eval rollout --policy remote` drives it.

What is LeRobot's own: the dataset loader (`LeRobotDataset`, v3.0, the `pyav` video backend),
the policies (`ACTPolicy`, `DiffusionPolicy`), their processors (normalization with the dataset's
stats) and the training loop (`lerobot-train`, its optimizer and scheduler presets). What is
chosen here, and why:

- inputs: the ego RGB view and the 49-D state (as omega0's ω-0_Ego row reads; the pick_and_place
  view of omega0's sim config). The dataset is shown to LeRobot through a *view* directory,
  outputs/lerobot_baselines/datasets/NAME: its meta/ a copy with info.json listing only those
  features (plus the action), data/ and videos/ symlinks to the dataset (never modified);
- ACT: chunk_size 25, n_action_steps 25 (omega0's horizon H; the executor runs K = 8 of each chunk);
  its ResNet-18 backbone from scratch unless --imagenet (LeRobot's default ImageNet weights are a
  download from outside the package registries, which this workplace cannot reach);
- Diffusion Policy: n_obs_steps 1 (the protocol's "infer" is stateless and the executor asks every
  K = 8 steps, so a 2-frame history 1 step apart cannot be formed), horizon 16, n_action_steps 16,
  10 DDIM inference steps (LeRobot's default of 100 DDPM steps exceeded the client's reply timeout);
- the same executor, seeds, step budget and scoring as omega0's rows (`omega0 eval rollout`,
  seeds 7000-7019, the task's time limit unless --max-steps), latency simulated as 0 control steps.

Datasets: outputs/simpol/data/pick_and_place (default) or ..._jitter12 (--dataset NAME), one per run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / "outputs" / "lerobot_baselines"
VENV = WORK / "venv"
LEROBOT = "lerobot==0.4.4"
ADAPTER_DEPS = ("msgpack==1.2.4", "websockets==17.4")  # the adapter's wire format (as omega0 pins them)
DATA = ROOT / "outputs" / "simpol" / "data"
KEEP_FEATURES = ("observation.images.ego", "observation.state", "action", "timestamp", "frame_index",
                 "episode_index", "index", "task_index")
POLICY_ARGS = {
    # ACT's default ImageNet ResNet-18 weights come from download.pytorch.org at construction; this
    # machine reaches PyPI only, so the backbone trains from scratch (--imagenet restores the default)
    "act": ["--policy.type=act", "--policy.chunk_size=25", "--policy.n_action_steps=25",
            "--policy.pretrained_backbone_weights=null"],
    # 10 DDIM steps at inference (omega0's DiT samples with 10 DDIM steps too): LeRobot's default, 100 DDPM
    # steps, took longer than the client's 30 s reply timeout for one chunk on this CPU
    "diffusion": ["--policy.type=diffusion", "--policy.n_obs_steps=1", "--policy.horizon=16",
                  "--policy.n_action_steps=16", "--policy.noise_scheduler_type=DDIM",
                  "--policy.num_inference_steps=10"],
}
ROW_NAMES = {"act": "ACT (LeRobot 0.4.4)", "diffusion": "Diffusion Policy (LeRobot 0.4.4)"}


def log(msg: str) -> None:
    print(f"[lerobot_baselines] {msg}", flush=True)


def run(cmd: list[str], **kw) -> None:
    log("$ " + " ".join(str(c) for c in cmd))
    subprocess.run([str(c) for c in cmd], check=True, **kw)


def venv_python() -> Path:
    return VENV / "bin" / "python"


def env_threads() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "WANDB_MODE": "disabled",
            "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}


# ----------------------------------------------------------------------------- set-up
def setup(args) -> None:
    if not venv_python().exists():
        run([sys.executable if sys.version_info[:2] == (3, 11) else "python3.11", "-m", "venv", VENV])
        run([venv_python(), "-m", "pip", "install", "-q", "--upgrade", "pip"])
    run([venv_python(), "-m", "pip", "install", "-q", LEROBOT, *ADAPTER_DEPS])
    run([venv_python(), "-c", "import lerobot, torch; print('lerobot', lerobot.__version__, 'torch', "
         "torch.__version__)"])


def dataset_view(name: str) -> Path:
    """A read-only view of omega0's dataset NAME for LeRobot: meta/ copied with only the kept
    features in info.json; data/ and videos/ symlinked (the dataset itself is never touched)."""
    src = DATA / name
    if not (src / "meta" / "info.json").exists():
        raise SystemExit(f"no dataset at {src} (omega0's pick_and_place data; see scripts/train_sim_policy.py)")
    view = WORK / "datasets" / name
    if view.exists():
        shutil.rmtree(view)
    (view / "meta").mkdir(parents=True)
    for item in (src / "meta").iterdir():
        if item.name != "info.json":
            (shutil.copytree if item.is_dir() else shutil.copy2)(item, view / "meta" / item.name)
    info = json.loads((src / "meta" / "info.json").read_text())
    info["features"] = {k: v for k, v in info["features"].items() if k in KEEP_FEATURES}
    (view / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    for sub in ("data", "videos"):
        (view / sub).symlink_to(src / sub, target_is_directory=True)
    log(f"dataset view {view}: {info['total_episodes']} episodes, {info['total_frames']} frames, "
        f"features {sorted(info['features'])}")
    return view


# ----------------------------------------------------------------------------- training
def run_dir(policy: str, tag: str) -> Path:
    return WORK / "runs" / f"{policy}_{tag}"


def train(args) -> Path:
    if not venv_python().exists():
        raise SystemExit("run `python scripts/lerobot_baselines.py setup` first")
    view = dataset_view(args.dataset)
    out = run_dir(args.policy, args.tag)
    if out.exists():
        shutil.rmtree(out)  # lerobot-train refuses an existing output dir unless resuming
    policy_args = POLICY_ARGS[args.policy]
    if args.imagenet:
        policy_args = [a for a in policy_args if not a.startswith("--policy.pretrained_backbone_weights")]
    cmd = [VENV / "bin" / "lerobot-train", f"--dataset.repo_id=omega0/{view.name}", f"--dataset.root={view}",
           "--dataset.video_backend=pyav", *policy_args, "--policy.device=cpu",
           "--policy.push_to_hub=false", f"--output_dir={out}", f"--job_name={args.policy}_{args.tag}",
           f"--steps={args.steps}", f"--batch_size={args.batch_size}", f"--num_workers={args.num_workers}",
           f"--save_freq={args.steps}", f"--log_freq={max(1, min(200, args.steps))}", "--eval_freq=0",
           "--wandb.enable=false", f"--seed={args.seed}"]
    t0 = time.time()
    run(cmd, env=env_threads())
    log(f"trained {args.policy} for {args.steps} steps in {time.time() - t0:.0f} s -> {out}")
    return out


def pretrained_dir(policy: str, tag: str) -> Path:
    ckpts = run_dir(policy, tag) / "checkpoints"
    last = ckpts / "last" / "pretrained_model"
    if last.exists():
        return last
    found = sorted(ckpts.glob("*/pretrained_model"))
    if not found:
        raise SystemExit(f"no checkpoint under {ckpts}: train first")
    return found[-1]


# ----------------------------------------------------------------------------- the adapter (LeRobot's venv)
def serve(args) -> None:
    """Serve a LeRobot checkpoint over omega0's policy protocol. Runs in LeRobot's venv; imports
    LeRobot, never omega0. State arrives normalized with the advertised stats (the dataset's own,
    from meta/stats.json) and is unnormalized before LeRobot's preprocessor normalizes it its way;
    LeRobot's raw actions are normalized with the advertised stats before they are sent."""
    import asyncio

    import numpy as np
    import torch

    sys.path.insert(0, str(ROOT / "scripts"))
    import example_policy_server as wire  # the protocol's wire format and norm stats, no omega0

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    path = Path(args.checkpoint)
    cfg = json.loads((path / "config.json").read_text())
    kind = cfg["type"]
    if kind == "act":
        from lerobot.policies.act.modeling_act import ACTPolicy as Policy
    elif kind == "diffusion":
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy as Policy
    else:
        raise SystemExit(f"unsupported LeRobot policy type {kind!r}")
    from lerobot.policies.factory import make_pre_post_processors

    policy = Policy.from_pretrained(str(path))
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(path))
    image_keys = list(policy.config.image_features)
    stats_src = json.loads((Path(args.dataset_root) / "meta" / "stats.json").read_text())

    def moments(block):
        count = block.get("count", [1])
        return {"count": int(count[0] if isinstance(count, list) else count), "mean": block["mean"],
                "std": block["std"], "min": block["min"], "max": block["max"]}

    stats = wire.canonical_norm_stats({"embodiment": "g1_dex3", "state": moments(stats_src["observation.state"]),
                                       "action": moments(stats_src["action"])})

    def chunk(observation: dict, state: np.ndarray, tasks: list[str]) -> np.ndarray:
        raw_state = wire.unnormalize_state(state.astype(np.float64), stats).astype(np.float32)
        batch = {"observation.state": torch.from_numpy(raw_state), "task": tasks}
        for key in image_keys:
            img = np.asarray(observation[key])
            img = img[None] if img.ndim == 3 else img
            batch[key] = torch.from_numpy(img.copy()).permute(0, 3, 1, 2).float() / 255.0  # (B, 3, H, W) in [0, 1]
        batch = pre(batch)
        with torch.inference_mode():
            if kind == "act":
                actions = policy.predict_action_chunk(batch)
            else:  # n_obs_steps 1: a fresh queue per request, the whole n_action_steps chunk
                policy.reset()
                first = policy.select_action(batch)
                actions = torch.stack([first, *policy._queues["action"]], dim=1)
        actions = post(actions).detach().cpu().numpy().astype(np.float64)  # (B, H, 66) raw
        return wire.normalize_action(actions, stats)

    probe = {k: np.zeros((96, 96, 3), np.uint8) for k in image_keys}
    horizon = chunk(probe, np.full((1, 49), 0.5, np.float32), ["probe"]).shape[1]

    class Adapter:
        def __init__(self) -> None:
            self.horizon, self.fps = horizon, 30.0

        def chunk(self, observation, state, tasks):
            return chunk(observation, state, tasks)

    server = wire.Server(Adapter(), stats, image_keys, max_batch=8)
    log(f"serving LeRobot {kind} from {path} (horizon {horizon}, views {image_keys})")
    asyncio.run(wire.serve("127.0.0.1", args.port, server))


# ----------------------------------------------------------------------------- evaluation
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def evaluate(args) -> dict:
    ckpt = pretrained_dir(args.policy, args.tag)
    port = _free_port()
    server = subprocess.Popen([venv_python(), __file__, "serve", "--checkpoint", ckpt, "--port", str(port),
                               "--dataset-root", WORK / "datasets" / args.dataset], env=env_threads())
    try:
        deadline = time.time() + 300
        while True:
            if server.poll() is not None:
                raise SystemExit(f"the adapter exited with {server.returncode}")
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.time() > deadline:
                    raise SystemExit("the adapter did not start in 300 s") from None
                time.sleep(1)
        out = WORK / "eval" / f"{args.policy}_{args.tag}"
        omega0 = ROOT / ".venv" / "bin" / "omega0"
        cmd = [omega0, "eval", "rollout", "--policy", "remote", "--url", f"ws://127.0.0.1:{port}", "--tasks",
               "pick_and_place", "--trials", str(args.trials), "--seed", str(args.eval_seed), "--out", out,
               "--allow-stops", "--json"]
        if args.max_steps:
            cmd += ["--max-steps", str(args.max_steps)]
        t0 = time.time()
        run(cmd, env=env_threads())
        report = json.loads((out / "report.json").read_text())
        row = report["tasks"]["pick_and_place"]
        summary = {"row": ROW_NAMES[args.policy], "trials": row["trials"], "success_rate": row["success_rate"],
                   "score": row["score"], "progress": row["progress"], "stopped": row.get("stopped", 0),
                   "eval_s": round(time.time() - t0, 1), "checkpoint": str(ckpt)}
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        log(f"{summary}")
        return summary
    finally:
        server.terminate()
        try:
            server.wait(20)
        except subprocess.TimeoutExpired:
            server.kill()


def all_(args) -> None:
    setup(args)
    rows = []
    for policy in ("act", "diffusion"):
        args.policy = policy
        train(args)
        rows.append(evaluate(args))
    (WORK / "table.json").write_text(json.dumps(rows, indent=2))
    for r in rows:
        print(f"| {r['row']} | {r['success_rate']:.1f} | {r['score']:.2f} | {r['progress']:.1f} |")


def smoke(args) -> None:
    setup(args)
    args.steps, args.tag, args.trials, args.max_steps = 5, "smoke", 1, args.max_steps or 60
    for policy in ("act", "diffusion"):
        args.policy = policy
        train(args)
        evaluate(args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(p, policy=True):
        if policy:
            p.add_argument("--policy", choices=sorted(POLICY_ARGS), required=True)
        p.add_argument("--dataset", default="pick_and_place",
                       help="omega0 dataset under outputs/simpol/data (default pick_and_place; or "
                       "pick_and_place_jitter12)")
        p.add_argument("--tag", default="main", help="run name suffix")
        p.add_argument("--steps", type=int, default=8000)
        p.add_argument("--batch-size", type=int, default=8)
        p.add_argument("--imagenet", action="store_true",
                       help="ACT: LeRobot's default ImageNet backbone weights (downloaded by torchvision)")
        p.add_argument("--num-workers", type=int, default=0)
        p.add_argument("--seed", type=int, default=1000, help="training seed")
        p.add_argument("--trials", type=int, default=20)
        p.add_argument("--eval-seed", type=int, default=7000, help="first rollout seed (the main table's: 7000)")
        p.add_argument("--max-steps", type=int, default=None, help="rollout step cap (default the task's limit)")

    sub.add_parser("setup").set_defaults(func=setup)
    for name, fn in (("train", train), ("eval", evaluate)):
        p = sub.add_parser(name)
        common(p)
        p.set_defaults(func=fn)
    for name, fn in (("all", all_), ("smoke", smoke)):
        p = sub.add_parser(name)
        common(p, policy=False)
        p.set_defaults(func=fn)
    s = sub.add_parser("serve", help="(internal, LeRobot's venv) serve a checkpoint over the protocol")
    s.add_argument("--checkpoint", required=True)
    s.add_argument("--port", type=int, required=True)
    s.add_argument("--dataset-root", required=True)
    s.set_defaults(func=serve)
    args = ap.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
