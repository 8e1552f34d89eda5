"""omega0 reads what LeRobot writes (tests/fixtures/lerobot_v30, made by LeRobot 0.4.4 itself;
see scripts/make_lerobot_fixture.py), and writes the same layout LeRobot reads."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from omega0.data import DatasetError, DatasetMeta, NormStats, OmegaDataset
from omega0.data.keys import ACTION, IMAGE_EGO, STATE
from omega0.data.validate import validate_dataset

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "lerobot_v30"
# The Python of a separate venv with LeRobot 0.4.4 (scripts/make_lerobot_fixture.py sets one up).
LEROBOT_PY = Path(os.environ.get("OMEGA0_LEROBOT_PYTHON", "/work/lerobot-venv/bin/python"))

pytestmark = pytest.mark.skipif(not (FIXTURE / "meta/info.json").exists(), reason="LeRobot fixture absent")


def _fixture_image(episode: int, i: int, size: int = 64) -> np.ndarray:
    """The frame scripts/make_lerobot_fixture.py drew."""
    img = np.zeros((size, size, 3), np.uint8)
    img[..., 0] = 40 + 20 * episode
    c = 8 + (i * 2) % (size - 16)
    img[c : c + 8, 20:28] = (250, 200, 30)
    return img


def test_reads_lerobot_metadata_with_given_embodiment():
    with pytest.raises(DatasetError, match="names no embodiment"):
        DatasetMeta.load(FIXTURE)
    with pytest.raises(DatasetError, match="47 dimensions but embodiment 'g1_dex3' needs 49"):
        DatasetMeta.load(FIXTURE, embodiment="g1_dex3")
    meta = DatasetMeta.load(FIXTURE, embodiment="g1_inspire")
    assert meta.num_episodes == 2 and meta.num_frames == 48 and meta.fps == 30
    assert meta.views == (IMAGE_EGO,)
    assert meta.tasks == ["pick the apple and place it into the basket", "wipe the table"]
    assert [e["task"] for e in meta.episodes] == meta.tasks


def test_reads_lerobot_frames_and_av1_video():
    expected = np.load(FIXTURE / "expected.npz")
    ds = OmegaDataset(FIXTURE, embodiment="g1_inspire", horizon=5, future_frames=3)
    for ep in range(2):
        got = ds.read_episode(ep)
        np.testing.assert_array_equal(got[STATE], expected[f"ep{ep}_state"])
        np.testing.assert_array_equal(got[ACTION], expected[f"ep{ep}_action"])
        want = np.stack([_fixture_image(ep, i) for i in range(24)])
        err = np.abs(got[IMAGE_EGO].astype(int) - want.astype(int))
        assert got[IMAGE_EGO].shape == want.shape and err.mean() < 6, err.mean()
    item = ds[24 + 22]  # episode 1, frame 22: action chunk runs past the end
    assert item["episode_index"] == 1 and item["frame_index"] == 22 and item["task"] == "wipe the table"
    assert item["action_is_pad"].tolist() == [False, False, True, True, True]
    assert validate_dataset(FIXTURE, embodiment="g1_inspire").ok
    ns = NormStats.from_dataset(FIXTURE, embodiment="g1_inspire")
    assert ns.state.count == 48 and ns.embodiment == "g1_inspire"


def test_omega0_layout_matches_lerobot(tiny_dataset):
    """Every key, column and type LeRobot's own files have, ours have too."""
    ours, theirs = (json.loads((r / "meta/info.json").read_text()) for r in (tiny_dataset, FIXTURE))
    assert set(theirs) <= set(ours)
    for k in ("codebase_version", "data_path", "video_path", "chunks_size", "fps"):
        assert ours[k] == theirs[k], k
    assert set(theirs["features"][IMAGE_EGO]["info"]) <= set(ours["features"][IMAGE_EGO]["info"])
    assert (ours["features"][IMAGE_EGO]["info"]["video.codec"] == theirs["features"][IMAGE_EGO]["info"]["video.codec"]
            == "av1")
    for rel in ("data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"):
        a, b = (pq.read_schema(r / rel) for r in (tiny_dataset, FIXTURE))
        for name in b.names:
            if name.startswith("stats/observation.images"):
                continue  # image stats per episode are LeRobot-only
            assert name in a.names, (rel, name)
            ta, tb = a.field(name).type, b.field(name).type
            if name == STATE:  # 49-D (g1_dex3) here, 47-D in the fixture: same kind of column
                assert (pa.types.is_fixed_size_list(ta) and pa.types.is_fixed_size_list(tb)
                        and ta.value_type == tb.value_type)
            else:
                assert ta == tb, (rel, name, ta, tb)
    assert (set(pq.read_schema(FIXTURE / "meta/tasks.parquet").metadata)
            == set(pq.read_schema(tiny_dataset / "meta/tasks.parquet").metadata))


def _lerobot_available() -> bool:
    if not LEROBOT_PY.exists():
        return False
    r = subprocess.run([str(LEROBOT_PY), "-c", "import lerobot"], capture_output=True, timeout=120)
    return r.returncode == 0


@pytest.mark.skipif(not _lerobot_available(),
                    reason=f"no LeRobot at {LEROBOT_PY} (set OMEGA0_LEROBOT_PYTHON to a venv's python with lerobot)")
def test_lerobot_reads_omega0_output(tiny_dataset):
    """LeRobot's own metadata and frame-table reader on omega0's output (its video decoding does not
    work in that venv: torchvision 0.29 dropped VideoReader and torchcodec does not load)."""
    script = f"""
import json
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.datasets.utils import load_nested_dataset, get_hf_features_from_features
from pathlib import Path
root = Path({str(tiny_dataset)!r})
meta = LeRobotDatasetMetadata("omega0/tiny", root=root)
hf = load_nested_dataset(root / "data", features=get_hf_features_from_features(meta.features))
row = hf[21]
print(json.dumps({{"episodes": meta.total_episodes, "frames": meta.total_frames, "fps": meta.fps,
    "tasks": list(meta.tasks.index), "video_keys": meta.video_keys, "rows": len(hf),
    "ep1_from": int(meta.episodes[1]["dataset_from_index"]), "state21": [float(x) for x in row["observation.state"]],
    "from_ts": float(meta.episodes[1]["videos/observation.images.ego/from_timestamp"])}}))
"""
    r = subprocess.run([str(LEROBOT_PY), "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    meta = DatasetMeta.load(tiny_dataset)
    ds = OmegaDataset(tiny_dataset, views=())
    assert out["episodes"] == 3 and out["frames"] == meta.num_frames and out["rows"] == meta.num_frames
    assert out["tasks"] == meta.tasks
    assert set(out["video_keys"]) == set(meta.views)
    assert out["ep1_from"] == 20 and out["from_ts"] == pytest.approx(20 / 30)
    np.testing.assert_array_equal(np.array(out["state21"], np.float32), ds.read_episode(1, [STATE])[STATE][1])


def _to_image_mode(root: Path, key: str) -> None:
    """Rewrite one view of an omega0 dataset the way LeRobot stores it with use_videos=False:
    PNG bytes in the frame table (HF datasets' struct<bytes, path>), dtype "image"."""
    import io
    import shutil

    from PIL import Image

    ds = OmegaDataset(root, views=(key,), load_future=False)
    frames = np.concatenate([ds.read_episode(e, [key])[key] for e in range(ds.meta.num_episodes)])
    blobs = []
    for f in frames:
        buf = io.BytesIO()
        Image.fromarray(f).save(buf, format="PNG")
        blobs.append(buf.getvalue())
    path = root / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    col = pa.StructArray.from_arrays([pa.array(blobs, pa.binary()), pa.array([None] * len(blobs), pa.string())],
                                     ["bytes", "path"])
    pq.write_table(table.append_column(key, col), path)
    info = json.loads((root / "meta/info.json").read_text())
    info["features"][key] = {"dtype": "image", "shape": info["features"][key]["shape"],
                             "names": ["height", "width", "channel"]}
    (root / "meta/info.json").write_text(json.dumps(info))
    shutil.rmtree(root / "videos" / key)
    return frames


def test_reads_image_features_stored_in_parquet(tiny_copy):
    frames = _to_image_mode(tiny_copy, IMAGE_EGO)
    meta = DatasetMeta.load(tiny_copy)
    assert IMAGE_EGO in meta.views and IMAGE_EGO in meta.image_keys and IMAGE_EGO not in meta.video_keys
    ds = OmegaDataset(tiny_copy, views=None, horizon=3, future_frames=2)
    item = ds[21]
    np.testing.assert_array_equal(item[IMAGE_EGO].numpy(), frames[21])  # PNG: exact
    np.testing.assert_array_equal(item[f"future.{IMAGE_EGO}"].numpy(), frames[22:24])
    assert validate_dataset(tiny_copy).ok
