"""The exported policy update (omega0 export onnx) against PyTorch on the shipped policy:
parity <= 1e-4, through the executor, and the serve/CLI plumbing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from omega0.data.keys import IMAGE_EGO, STATE, TASK

TASKS = ("pick up the apple and place it into the basket", "open the drawer")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The shipped policy exported by the CLI (which also checks its own parity)."""
    from omega0.cli import main
    from omega0.sim.assets import shipped_policy_dir

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("onnx") / "policy"
    assert main(["export", "onnx", "--checkpoint", str(shipped_policy_dir()), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def backends(exported):
    from omega0.export.onnx import OnnxPolicy
    from omega0.models import Omega0Policy
    from omega0.sim.assets import shipped_policy_dir

    return OnnxPolicy(exported, threads=1), Omega0Policy.from_pretrained(shipped_policy_dir()).eval()


def _obs(policy, task, seed):
    g = torch.Generator().manual_seed(seed)
    size = policy.meta["image_size"]
    return {policy.config.view_for_task(task): torch.randint(0, 256, (1, *size, 3), dtype=torch.uint8, generator=g),
            STATE: torch.randn(1, policy.embodiment.state_dim, generator=g), TASK: [task]}


@pytest.mark.parametrize("prefix_len", [0, 5])
@pytest.mark.parametrize("task", TASKS)
def test_update_matches_pytorch(backends, task, prefix_len):
    onnx_policy, torch_policy = backends
    obs = _obs(onnx_policy, task, seed=prefix_len + len(task))
    g = torch.Generator().manual_seed(1)
    noise = torch.randn(1, 25, 66, generator=g)
    prefix = torch.randn(1, prefix_len, 66, generator=g) if prefix_len else None
    a = onnx_policy.sample_actions(obs, prefix=prefix, noise=noise)
    with torch.no_grad():
        b = torch_policy.sample_actions(obs, prefix=prefix, noise=noise)
    assert a.shape == b.shape == (1, 25, 66)
    assert float((a - b).abs().max()) <= 1e-4
    if prefix_len:
        assert torch.equal(a[:, :prefix_len], prefix)  # the RTC prefix is reproduced exactly


def test_batched_request_runs_per_example(backends):
    onnx_policy, torch_policy = backends
    one = [_obs(onnx_policy, t, seed=i) for i, t in enumerate(TASKS)]
    key = onnx_policy.config.view_for_task(TASKS[0])
    assert all(onnx_policy.config.view_for_task(t) == key for t in TASKS)
    obs = {key: torch.cat([o[key] for o in one]), STATE: torch.cat([o[STATE] for o in one]), TASK: list(TASKS)}
    noise = torch.randn(2, 25, 66, generator=torch.Generator().manual_seed(2))
    a = onnx_policy.sample_actions(obs, noise=noise)
    with torch.no_grad():
        b = torch_policy.sample_actions(obs, noise=noise)
    assert float((a - b).abs().max()) <= 1e-4


def test_executor_runs_the_onnx_policy(backends):
    from omega0.runtime.executor import ExecutorConfig, RecedingHorizonExecutor

    onnx_policy, torch_policy = backends
    task = TASKS[0]
    rng = np.random.default_rng(0)
    frames = [{IMAGE_EGO: rng.integers(0, 256, (*onnx_policy.meta["image_size"], 3), dtype=np.uint8),
               STATE: rng.normal(size=onnx_policy.embodiment.state_dim).astype(np.float32)} for _ in range(20)]
    outs = []
    for policy in (onnx_policy, torch_policy):
        ex = RecedingHorizonExecutor(policy, ExecutorConfig(simulated_delay=3), seed=3)  # not wall-clock
        ex.reset(task)
        outs.append(np.stack([ex.act(f) for f in frames]))
        ex.close()
    assert outs[0].shape == (20, 66)
    np.testing.assert_allclose(outs[0], outs[1], atol=1e-3, rtol=0)


def test_wrong_steps_and_image_size_are_refused(backends):
    onnx_policy, _ = backends
    obs = _obs(onnx_policy, TASKS[0], seed=0)
    with pytest.raises(ValueError, match="DDIM steps"):
        onnx_policy.sample_actions(obs, steps=int(onnx_policy.meta["steps"]) + 1)
    obs[onnx_policy.config.view_for_task(TASKS[0])] = torch.zeros(1, 17, 17, 3, dtype=torch.uint8)
    with pytest.raises(ValueError, match="image-size"):
        onnx_policy.sample_actions(obs)


def test_serve_parser_takes_the_backend(exported):
    from omega0.cli import build_parser

    args = build_parser().parse_args(["serve", "policy", "--checkpoint", str(exported), "--backend", "onnx"])
    assert args.backend == "onnx"
    assert build_parser().parse_args(["serve", "policy", "--checkpoint", str(exported)]).backend == "torch"


def test_policy_server_serves_the_onnx_policy(backends):
    """PolicyServer over the ONNX backend (what `omega0 serve policy --backend onnx` starts)."""
    from omega0.runtime.client import PolicyClient
    from omega0.runtime.server import PolicyServer, ServerConfig

    onnx_policy, torch_policy = backends
    task = TASKS[0]
    obs = _obs(onnx_policy, task, seed=7)
    noise = np.random.default_rng(0).standard_normal((1, 25, 66)).astype(np.float32)
    with PolicyServer(onnx_policy, ServerConfig(port=0)) as srv, PolicyClient(srv.url) as client:
        remote = client.infer({k: (v[0].numpy() if torch.is_tensor(v) else v[0]) for k, v in obs.items()},
                              noise=noise)
    with torch.no_grad():
        local = torch_policy.sample_actions(obs, noise=torch.from_numpy(noise))
    assert float(np.abs(remote - local.numpy()).max()) <= 1e-4
