"""Write tests/fixtures/lerobot_v30/: a small dataset made by LeRobot itself.

omega0's reader is tested on it (tests/data/test_lerobot_compat.py), so that datasets
written by another source with LeRobot's own writer keep loading. Its info.json has
no `embodiment`: the reader is told `g1_inspire` (47-D state, 66-D action).

This script does not run in omega0's environment: `lerobot` cannot be installed beside
it (0.4.4, the newest for Python 3.11, pins torch<2.11). Make a separate venv:

    python3 -m venv /work/lerobot-venv
    /work/lerobot-venv/bin/pip install torch==2.14.1 torchvision==0.29.1
    /work/lerobot-venv/bin/pip install --no-deps lerobot==0.4.4
    /work/lerobot-venv/bin/pip install pillow 'datasets<5' 'huggingface-hub<0.36' jsonlines \
        'packaging<26' draccus==0.10.0 deepdiff termcolor accelerate 'av<16' einops pandas pyarrow
    /work/lerobot-venv/bin/python scripts/make_lerobot_fixture.py

The data are deterministic (seeded) so that regenerating gives the same parquet
values; the AV1 video bytes may differ with the encoder's version.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np

STATE_DIM, ACTION_DIM = 47, 66
EPISODES, FRAMES, SIZE = 2, 24, 64


def frames_for(episode: int, rng: np.random.Generator):
    t = np.arange(FRAMES)[:, None] / 30.0
    phase = rng.uniform(0, 2 * np.pi, size=(1, STATE_DIM + ACTION_DIM))
    freq = rng.uniform(0.2, 1.0, size=(1, STATE_DIM + ACTION_DIM))
    wave = np.sin(2 * np.pi * freq * t + phase).astype(np.float32)
    state = 0.5 + 0.4 * wave[:, :STATE_DIM]
    action = wave[:, STATE_DIM:].copy()
    action[:, 64:] = 0.5 + 0.5 * action[:, 64:]  # hand commands in [0, 1]
    for i in range(FRAMES):
        img = np.zeros((SIZE, SIZE, 3), np.uint8)
        img[..., 0] = 40 + 20 * episode
        c = 8 + (i * 2) % (SIZE - 16)
        img[c : c + 8, 20:28] = (250, 200, 30)  # a moving square
        yield img, state[i], action[i]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "tests/fixtures/lerobot_v30"))
    args = ap.parse_args()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    features = {
        "observation.images.ego": {"dtype": "video", "shape": (SIZE, SIZE, 3),
                                   "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": [f"s{i}" for i in range(STATE_DIM)]},
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": [f"a{i}" for i in range(ACTION_DIM)]},
    }
    ds = LeRobotDataset.create(repo_id="omega0/lerobot_fixture", fps=30, features=features, root=out,
                               robot_type="unitree_g1", use_videos=True)
    rng = np.random.default_rng(0)
    tasks = ["pick the apple and place it into the basket", "wipe the table"]
    for ep in range(EPISODES):
        for img, state, action in frames_for(ep, rng):
            ds.add_frame({"observation.images.ego": img, "observation.state": state, "action": action,
                          "task": tasks[ep]})
        ds.save_episode()
    ds.finalize()
    # Keep the expected numbers beside the data so the reader's test can compare bit-exactly.
    rng = np.random.default_rng(0)
    expect = {}
    for ep in range(EPISODES):
        columns = zip(*[(s, a) for _, s, a in frames_for(ep, rng)], strict=True)  # (states, actions)
        expect.update({f"ep{ep}_{k}": v for k, v in zip(("state", "action"), map(np.stack, columns), strict=True)})
    np.savez_compressed(out / "expected.npz", **expect)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
