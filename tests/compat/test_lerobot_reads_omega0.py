"""LeRobot itself reads what omega0 writes (optional: needs the separate LeRobot venv).

The venv is described in scripts/make_lerobot_fixture.py; point OMEGA0_LEROBOT_PYTHON at
its python (default /work/lerobot-venv/bin/python). Skipped where it is absent.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

LEROBOT_PYTHON = Path(os.environ.get("OMEGA0_LEROBOT_PYTHON", "/work/lerobot-venv/bin/python"))
SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "lerobot_read_check.py"


@pytest.mark.skipif(not LEROBOT_PYTHON.exists(), reason="the separate LeRobot venv is absent")
def test_lerobot_reads_an_omega0_dataset(tmp_path):
    from omega0.cli import main
    from omega0.data import DatasetMeta, OmegaDataset

    root = tmp_path / "ds"
    assert main(["data", "synth", "--out", str(root), "--episodes", "2", "--frames", "20"]) == 0
    out = subprocess.run([str(LEROBOT_PYTHON), str(SCRIPT), str(root)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    seen = json.loads(out.stdout.strip().splitlines()[-1])

    meta = DatasetMeta.load(root)
    assert seen["codebase_version"] == "v3.0"
    assert seen["fps"] == meta.fps
    assert seen["total_episodes"] == meta.num_episodes == 2
    assert seen["total_frames"] == seen["num_rows"] == meta.num_frames
    assert set(seen["video_keys"]) >= {"observation.images.ego", "observation.images.exo"}
    ds = OmegaDataset(root, views=(), load_future=False)
    state = np.concatenate([ds.read_episode(e, keys=["observation.state"])["observation.state"] for e in range(2)])
    action = np.concatenate([ds.read_episode(e, keys=["action"])["action"] for e in range(2)])
    assert seen["state_sum"] == pytest.approx(float(state.astype(np.float64).sum()), rel=1e-9)
    assert seen["action_sum"] == pytest.approx(float(action.astype(np.float64).sum()), rel=1e-9)
    for ep, e in zip(seen["episodes"], meta.episodes):
        assert ep["length"] == e["length"]
        for key, v in ep["videos"].items():
            assert (root / v["path"]).is_file(), key
            assert v["to_timestamp"] - v["from_timestamp"] == pytest.approx(e["length"] / meta.fps, abs=1e-6)
