"""`omega0 eval rollout --policy remote`: the shipped policy served by `omega0 serve policy` on
127.0.0.1 gives the same trials (and the same commands, step by step) as `--policy checkpoint`;
the external example server (scripts/example_policy_server.py, no omega0) is evaluated too."""

import csv
import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from omega0.cli import main
from omega0.eval.rollout import check_remote_metadata, checkpoint_driver, connect_remote, load_checkpoint_policy
from omega0.sim.assets import shipped_policy_dir

ROOT = Path(__file__).resolve().parents[2]
POLICY = shipped_policy_dir()
EXAMPLE = ROOT / "scripts" / "example_policy_server.py"
STEPS = 90  # --max-steps: a few chunks per trial, seconds per run
pytestmark = pytest.mark.skipif(not POLICY.is_dir(), reason="no shipped policy")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_ready(proc: subprocess.Popen, port: int, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}: {proc.stdout.read()}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1):
                return
        except OSError:
            time.sleep(0.3)
    raise TimeoutError(f"server on port {port} not ready in {timeout} s")


def _serve(argv: list[str]):
    port = _free_port()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen([sys.executable, *argv, "--port", str(port)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_ready(proc, port)
    except BaseException:
        proc.kill()
        proc.wait(10)
        raise
    return proc, f"ws://127.0.0.1:{port}"


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)


@pytest.fixture(scope="module")
def omega0_server():
    proc, url = _serve(["-c", "import sys; from omega0.cli import main; sys.exit(main())", "serve", "policy",
                        "--checkpoint", str(POLICY), "--host", "127.0.0.1", "--threads", "1"])
    port = int(url.rsplit(":", 1)[1])
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=10) as r:
        assert r.read().strip() == b"ok"
    yield url
    _stop(proc)


@pytest.fixture(scope="module")
def example_server():
    proc, url = _serve([str(EXAMPLE), "--host", "127.0.0.1", "--norm-stats", str(POLICY / "norm_stats.json"),
                        "--hand", "0.25"])
    yield url
    _stop(proc)


def _rollout(tmp_path: Path, name: str, *args: str) -> tuple[int, Path]:
    out = tmp_path / name
    rc = main(["eval", "rollout", "--tasks", "pick_and_place", "--trials", "2", "--seed", "3",
               "--max-steps", str(STEPS), "--out", str(out), *args])
    return rc, out


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_example_server_does_not_import_omega0():
    text = EXAMPLE.read_text()
    assert "import omega0" not in text and "from omega0" not in text


@pytest.mark.slow
def test_remote_gives_the_checkpoints_trials(tmp_path, omega0_server):
    rc_local, local = _rollout(tmp_path, "checkpoint", "--policy", "checkpoint", "--checkpoint", str(POLICY))
    rc_remote, remote = _rollout(tmp_path, "remote", "--policy", "remote", "--url", omega0_server)
    assert rc_local == rc_remote == 0
    assert _rows(remote / "trials.csv") == _rows(local / "trials.csv")
    assert _rows(remote / "trial_status.csv") == _rows(local / "trial_status.csv")
    rep_l, rep_r = (json.loads((d / "report.json").read_text()) for d in (local, remote))
    assert rep_r["policy"] == "remote" and rep_r["seed"] == rep_l["seed"] == 3
    for key in ("success_rate", "score", "progress", "mean_steps", "stopped"):
        assert rep_r["tasks"]["pick_and_place"][key] == rep_l["tasks"]["pick_and_place"][key]
    assert (remote / "videos" / "pick_and_place.mp4").stat().st_size > 0


@pytest.mark.slow
def test_remote_commands_equal_local_step_by_step(omega0_server):
    """Stronger than the scores: every command of an episode is the same, bit for bit."""
    from omega0.sim.collect import make_env

    def episode(policy, horizon=None):
        env = make_env("pick_and_place", max_steps=STEPS, lazy_images=True)
        act, close = checkpoint_driver(policy, seed=5, horizon=horizon)
        obs, actions, states = env.reset(seed=5), [], []
        try:
            for _ in range(STEPS):
                a = act(obs)
                actions.append(a)
                obs, *_ = env.step(a)
                states.append(np.array(obs["observation.state"]))
        finally:
            close()
            env.close()
        return np.stack(actions), np.stack(states)

    local_a, local_s = episode(load_checkpoint_policy(str(POLICY)))
    remote = connect_remote(omega0_server)
    try:
        assert remote.metadata["protocol"] == 2 and remote.image_keys("x") == ("observation.images.ego",)
        remote_a, remote_s = episode(remote, horizon=remote.metadata["horizon"])
    finally:
        remote.client.close()
    np.testing.assert_array_equal(remote_a, local_a)
    np.testing.assert_array_equal(remote_s, local_s)
    assert np.abs(np.diff(local_a[:, :64], axis=0)).max() > 0  # the policy moves: not a trivial match


@pytest.mark.slow
def test_example_server_commands_and_rollout(tmp_path, example_server):
    remote = connect_remote(example_server)
    try:
        assert not remote.send_noise  # it advertises no sample_noise_scale: its own (no) noise
        stats = json.loads((POLICY / "norm_stats.json").read_text())
        want = np.concatenate([np.asarray(stats["action"]["mean"][:64]), [0.25, 0.25]]).astype(np.float32)
        act, close = checkpoint_driver(remote, seed=0, horizon=remote.metadata["horizon"])
        obs = {"observation.state": np.zeros(49, np.float32), "task": "pick up the apple"}
        try:
            cmds = np.stack([act(obs) for _ in range(30)])  # crosses several chunks
        finally:
            close()
        np.testing.assert_allclose(cmds, np.broadcast_to(want, cmds.shape), atol=1e-5)
    finally:
        remote.client.close()
    rc, out = _rollout(tmp_path, "example", "--policy", "remote", "--url", example_server)
    assert rc == 0
    rows = _rows(out / "trials.csv")
    assert {r["trial"] for r in rows} == {"0", "1"}
    assert all(r["status"] == "ok" for r in _rows(out / "trial_status.csv"))
    assert (out / "videos" / "pick_and_place.mp4").exists()


def test_unreachable_server_is_a_usage_error(tmp_path, capsys):
    rc, _ = _rollout(tmp_path, "none", "--policy", "remote", "--url", f"ws://127.0.0.1:{_free_port()}")
    assert rc == 2
    assert "cannot use the policy server" in capsys.readouterr().err
    rc, _ = _rollout(tmp_path, "nourl", "--policy", "remote")
    assert rc == 2


def test_metadata_of_another_robot_is_refused():
    good = {"embodiment": "g1_dex3", "action_dim": 66, "state_dim": 49, "fps": 30.0, "horizon": 25,
            "views": ["observation.images.ego"], "image_size": None}
    check_remote_metadata(good, "ws://x")
    for field, bad in (("embodiment", "other"), ("fps", 50.0), ("state_dim", 48), ("horizon", 0),
                       ("views", ["observation.images.top"]), ("image_size", [224, 224])):
        with pytest.raises(ValueError, match=field):
            check_remote_metadata({**good, field: bad}, "ws://x")
