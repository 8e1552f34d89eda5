"""Read an omega0-written dataset with LeRobot itself and print what it saw, as JSON.

Runs in the separate LeRobot venv (see scripts/make_lerobot_fixture.py for how to make
it), never in omega0's. tests/compat/test_lerobot_reads_omega0.py calls it. LeRobot's
metadata and frame-table reader work there; its video decoding does not (torchvision
0.29 dropped VideoReader and torchcodec does not load beside torch 2.14), so videos
are checked through the episode index it builds (file and timestamps per episode).
"""

from __future__ import annotations

import json
import sys

import numpy as np


def main(root: str) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("omega0/check", root=root)
    ds = LeRobotDataset("omega0/check", root=root, download_videos=False)
    table = ds.hf_dataset.with_format("numpy")
    state = np.stack(table["observation.state"])
    action = np.stack(table["action"])
    episodes = []
    for ep in range(meta.total_episodes):
        row = meta.episodes[ep]
        videos = {}
        for key in meta.video_keys:
            videos[key] = {
                "path": str(meta.get_video_file_path(ep, key)),
                "from_timestamp": float(row[f"videos/{key}/from_timestamp"]),
                "to_timestamp": float(row[f"videos/{key}/to_timestamp"]),
            }
        episodes.append({"length": int(row["length"]), "tasks": list(row["tasks"]), "videos": videos})
    print(json.dumps({
        "codebase_version": meta.info["codebase_version"],
        "fps": meta.fps,
        "total_episodes": meta.total_episodes,
        "total_frames": meta.total_frames,
        "video_keys": list(meta.video_keys),
        "features": sorted(meta.features),
        "num_rows": len(ds.hf_dataset),
        "state_sum": float(state.astype(np.float64).sum()),
        "action_sum": float(action.astype(np.float64).sum()),
        "episodes": episodes,
    }))


if __name__ == "__main__":
    main(sys.argv[1])
