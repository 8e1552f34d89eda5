"""Serve a tiny Omega0Policy, connect a client, run a simulator episode through the remote executor."""

import numpy as np
import pytest

from omega0.data.keys import IMAGE_EGO
from omega0.embodiment import LATENT_DIM
from omega0.runtime.cli import register
from omega0.runtime.client import PolicyClient, RemotePolicy
from omega0.runtime.controllers import Controller
from omega0.runtime.executor import ExecutorConfig, RecedingHorizonExecutor
from omega0.runtime.server import PolicyServer, ServerConfig

from .conftest import make_real_norm_stats, observation


@pytest.fixture(scope="module")
def tiny_policy():
    from omega0 import models
    return models.Omega0Policy(models.get_config("tiny"), make_real_norm_stats("g1_dex3")).eval()


def test_served_policy_runs_one_sim_episode(tiny_policy):
    import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)

    from omega0.sim import env as env_mod

    env = env_mod.HouseholdEnv("pick_and_place", seed=0, views=(IMAGE_EGO,), max_steps=18)
    with PolicyServer(tiny_policy, ServerConfig(port=0)) as server, PolicyClient(server.url) as client:
        assert client.metadata["norm_stats_hash"] == tiny_policy.norm_stats.fingerprint()
        assert client.metadata["views"] == [IMAGE_EGO]
        executor = RecedingHorizonExecutor(RemotePolicy(client), ExecutorConfig(prefix=3, overlap=2, steps=2), seed=0)
        obs = env.reset()
        assert isinstance(env.controller, Controller)  # the simulator's latent controller, structurally
        executor.reset(obs["task"])
        actions, done = [], False
        while not done:
            action = executor.act(obs)
            actions.append(action)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
    env.close()
    actions = np.stack(actions)
    assert len(actions) == 18 and truncated
    assert [u.obs_step for u in executor.updates] == [0, 8, 16]
    assert [u.prefix_len for u in executor.updates] == [0, 3, 3]
    assert np.all(np.isfinite(actions))
    assert np.all((actions[:, LATENT_DIM:] >= 0) & (actions[:, LATENT_DIM:] <= 1))
    assert len(info["stages"]) == len(env.stage_names)


def test_serve_loads_a_checkpoint(tiny_policy, tmp_path):
    """The path `omega0 serve policy --checkpoint DIR` takes: from_pretrained, then serve."""
    from omega0.models import Omega0Policy

    loaded = Omega0Policy.from_pretrained(tiny_policy.save_pretrained(tmp_path / "tiny")).eval()
    with PolicyServer(loaded, ServerConfig(port=0)) as server, PolicyClient(server.url) as client:
        assert client.metadata["norm_stats_hash"] == tiny_policy.norm_stats.fingerprint()
        assert client.infer(observation(0, (32, 32)), steps=1).shape == (1, 25, 66)


def test_remote_tiny_policy_keeps_the_prefix(tiny_policy):
    with PolicyServer(tiny_policy, ServerConfig(port=0)) as server, PolicyClient(server.url) as client:
        rng = np.random.default_rng(0)
        prefix = rng.standard_normal((1, 4, 66)).astype(np.float32)
        noise = rng.standard_normal((1, 25, 66)).astype(np.float32)
        obs = observation(0, (32, 32))
        a = client.infer(obs, prefix=prefix, noise=noise, steps=2)
        b = client.infer(obs, prefix=prefix, noise=noise, steps=2)
    np.testing.assert_array_equal(a[0, :4], prefix[0])  # the RTC prefix survives the round trip exactly
    np.testing.assert_array_equal(a, b)  # deterministic given the noise


def test_serve_cli(tmp_path, capsys):
    import argparse

    parser = argparse.ArgumentParser(prog="omega0")
    sub = parser.add_subparsers(dest="command")
    register(sub, "serve", "serve a policy over WebSocket")
    args = parser.parse_args(["serve", "policy", "--checkpoint", str(tmp_path / "missing")])
    assert (args.host, args.port) == ("127.0.0.1", 8765)
    assert args.func(args) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser.parse_args(["serve", "policy"])  # --checkpoint is required
    (tmp_path / "empty").mkdir()
    args = parser.parse_args(["serve", "policy", "--checkpoint", str(tmp_path / "empty")])
    assert args.func(args) == 2
    assert "missing 'config.json'" in capsys.readouterr().err  # a loud failure, never a silent default
