"""Human-motion replay: the filter keeps a motion the controller can follow and discards an
impossible one; `omega0 human replay` writes a dataset that validates."""

from __future__ import annotations

import json

import mink  # noqa: F401 (pinned in the sim extra: missing, it fails)
import numpy as np
import pytest

from omega0.data.human_motion import KEYPOINTS, SKELETONS, RawMotion, find_holosoma_wheel, save_npz
from omega0.sim.controller import MotionCodec
from omega0.sim.human_replay import ReplayConfig, replay_retargeted, split_windows, window_frames
from omega0.sim.retarget import Retargeted, Retargeter
from omega0.sim.robot import STAND_HEIGHT, STAND_JOINTS

J = {n: i for i, n in enumerate(__import__("omega0.embodiment", fromlist=["G1_BODY_JOINTS"]).G1_BODY_JOINTS)}


@pytest.fixture(scope="module")
def codec():
    return MotionCodec.load_default()


@pytest.fixture(scope="module")
def retargeter():
    return Retargeter()


def arm_wave(T: int = 61) -> tuple[np.ndarray, np.ndarray]:
    """(joints (T, 29), base (T, 4)): standing, the left arm raised and lowered once, slowly."""
    a = 0.5 - 0.5 * np.cos(np.linspace(0.0, 2 * np.pi, T))
    joints = np.tile(STAND_JOINTS, (T, 1))
    joints[:, J["left_shoulder_roll_joint"]] += 0.5 * a
    joints[:, J["left_elbow_joint"]] -= 0.4 * a
    return joints, np.tile([0.0, 0.0, 0.0, STAND_HEIGHT], (T, 1))


def as_retargeted(rt: Retargeter, joints: np.ndarray, base: np.ndarray, name: str) -> Retargeted:
    kp = rt.keypoints(joints, base)
    T = len(joints)
    return Retargeted(name, "test", 30.0, joints, base, np.ones((T, 2), bool), kp, kp, np.zeros((T, 2)))


def test_windows_and_reference_padding():
    assert split_windows(250, 120, 60) == [(0, 120), (120, 240)]
    assert split_windows(300, 120, 60) == [(0, 120), (120, 240), (240, 300)]
    ref = np.arange(5 * 33, dtype=np.float32).reshape(5, 33)
    win = window_frames(ref, 2, 4)
    np.testing.assert_array_equal(win[:2], ref[3:5])
    np.testing.assert_array_equal(win[2:, :29], ref[[4, 4], :29])
    assert np.all(win[2:, 29:32] == 0) and np.all(win[2:, 32] == ref[4, 32])


@pytest.mark.slow
def test_filter_keeps_a_feasible_motion_and_discards_impossible_ones(codec, retargeter):
    cfg = ReplayConfig(window_s=2.0, image_size=(32, 32))
    joints, base = arm_wave()
    ok = replay_retargeted(as_retargeted(retargeter, joints, base, "wave"), codec, cfg)
    assert len(ok) == 1 and ok[0].kept, ok[0].summary()
    assert ok[0].states.shape == (59, 49) and ok[0].actions.shape == (59, 66)  # 60 frames, 59 steps
    assert ok[0].images["observation.images.ego"].shape == (59, 32, 32, 3)

    climb = base.copy()
    climb[:, 3] += np.linspace(0.0, 0.5, len(base))  # the pelvis rises 50 cm with the feet where they are
    up = replay_retargeted(as_retargeted(retargeter, joints, climb, "climb"), codec, cfg)
    assert len(up) == 1 and not up[0].kept
    assert up[0].height_error > 0.4  # the World keeps the feet on the floor: the pelvis cannot rise

    thrash = joints.copy()
    t = np.arange(len(joints))
    thrash[:, J["left_knee_joint"]] = 1.2 + 1.0 * np.sign(np.sin(2 * np.pi * 5 * t / 30.0))  # 5 Hz, 2 rad steps
    fast = replay_retargeted(as_retargeted(retargeter, thrash, base, "thrash"), codec, cfg)
    assert [w.reason for w in fast] == ["joint_error"]
    assert fast[0].states is None  # discarded windows are not recorded


@pytest.mark.slow
def test_replay_with_the_inverted_decoder_tracks_closer(codec, retargeter):
    """latent_source="invert" (the default): each step's latent from MotionCodec.invert_numpy; the wave is
    tracked closer than through the encoder's latent."""
    joints, base = arm_wave()
    rt = as_retargeted(retargeter, joints, base, "wave")
    assert ReplayConfig().latent_source == "invert"  # the default: the codec never saw human motion
    enc = replay_retargeted(rt, codec, ReplayConfig(window_s=2.0, image_size=(32, 32), latent_source="encode"))[0]
    inv = replay_retargeted(rt, codec, ReplayConfig(window_s=2.0, image_size=(32, 32)))[0]
    assert enc.kept and inv.kept
    assert inv.joint_rms < enc.joint_rms, (inv.joint_rms, enc.joint_rms)
    assert not np.array_equal(inv.actions, enc.actions)
    with pytest.raises(ValueError, match="latent_source"):
        ReplayConfig(latent_source="decode")


def write_wave_npz(path, retargeter) -> None:
    """The arm wave as a human joint-position file (smpl joint names, a 1.32 m subject)."""
    joints, base = arm_wave()
    kp = retargeter.keypoints(joints, base)
    names = [n for k, n in SKELETONS["smpl"].items()]
    pos = np.stack([kp[:, KEYPOINTS.index(k)] for k in SKELETONS["smpl"]], axis=1)
    save_npz(path, RawMotion("wave", "npz", pos, tuple(names), 30.0, "z", 1.32))


@pytest.mark.slow
def test_cli_replay_writes_a_dataset_that_validates(tmp_path, capsys, retargeter):
    from omega0.cli import main
    from omega0.data.validate import validate_dataset

    write_wave_npz(tmp_path / "wave.npz", retargeter)
    out = tmp_path / "human"
    rc = main(["human", "replay", "--source", str(tmp_path / "wave.npz"), "--out", str(out), "--window-s", "2",
               "--json"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0
    for key in ("sequences", "windows", "kept", "discarded", "frames", "keypoint_error_cm", "tracking_error_rad"):
        assert key in summary
    assert summary["sequences"] == 1 and summary["kept"] == 1 and summary["frames"] == 59
    assert summary["keypoint_error_cm"] < 2.0
    report = validate_dataset(out)
    assert report.ok, [str(p) for p in report.problems]
    assert json.loads((out / "meta" / "human_replay.json").read_text())["per_window"][0]["kept"]
    assert main(["human", "replay", "--source", str(tmp_path / "wave.npz"), "--out", str(out)]) == 2  # exists


def test_cli_refuses_bad_sources(tmp_path, capsys):
    from omega0.cli import main

    assert main(["human", "replay", "--source", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 2
    (tmp_path / "bad.npz").write_bytes(b"junk")
    assert main(["human", "retarget", "--source", str(tmp_path / "bad.npz")]) == 2
    assert "not a readable" in capsys.readouterr().err


@pytest.mark.skipif(find_holosoma_wheel() is None, reason="holosoma-retargeting wheel not downloaded (make human-data)")
def test_holosoma_slice_retargets_within_centimetres(retargeter):
    from omega0.data.human_motion import HolosomaData, canonicalize

    data = HolosomaData.open()
    raws = data.motions(max_frames=120)  # 1 s of each climb, 4 s of each OMOMO sequence
    for raw in (raws[0], raws[5]):  # a climb and sub10 (sub3 bends over the box from its first frame)
        m = canonicalize(raw).slice(0, 30)
        out = retargeter.retarget(m)
        assert out.keypoint_error.mean() < 0.06, (raw.name, out.keypoint_error_cm())
        assert out.foot_slip.max() < 0.01


@pytest.mark.slow
def test_fit_controller_takes_human_motion_among_its_motions(tmp_path, retargeter):
    """--human: the retargeted reference's windows join the training motions, counted in the report."""
    from omega0.data.human_motion import canonicalize, load_motions
    from omega0.sim.codec import FitControllerConfig, fit_controller, human_samples

    folder = tmp_path / "motions"
    folder.mkdir()
    with pytest.raises(FileNotFoundError, match="no .npz files"):
        load_motions(str(folder))
    with pytest.raises(FileNotFoundError, match="neither 'holosoma'"):
        load_motions(str(tmp_path / "missing.npz"))
    write_wave_npz(folder / "wave.npz", retargeter)
    ref, pro = human_samples(load_motions(str(folder)), 10, seed=0)
    want = retargeter.retarget(canonicalize(load_motions(str(folder))[0])).reference()
    assert ref.shape == (len(want) - 1, 10, 33) and pro.shape == (len(want) - 1, 33)
    np.testing.assert_allclose(ref[0], want[1:11], atol=1e-6)  # the window after the first frame
    report = fit_controller(FitControllerConfig(out=str(tmp_path / "codec"), preset="tiny", source="synthetic",
                                                motions=2, closed_loop_motions=0, steps=5, track_episodes=0,
                                                human=str(folder), human_repeat=3))
    assert report["sources"]["human"] == len(ref) and report["sources"]["human_repeat"] == 3
    assert report["reconstruction_human"]["num_samples"] == len(ref)
    with pytest.raises(FileNotFoundError, match="missing"):  # before any motion is gathered
        fit_controller(FitControllerConfig(out=str(tmp_path / "x"), human=str(tmp_path / "missing")))
    with pytest.raises(ValueError, match="human_repeat"):
        FitControllerConfig(human="holosoma", human_repeat=0)
