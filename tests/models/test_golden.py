"""Seeded numbers of the tiny preset. If this fails, find out why before touching the file;
scripts/regenerate_golden.py says when regenerating is allowed."""

from pathlib import Path

import torch
from safetensors.torch import load_file

from model_fixtures import GOLDEN_FILE, golden_case

GOLDEN = Path(__file__).parent / "golden" / GOLDEN_FILE


def test_golden_loss_and_actions():
    stored = load_file(str(GOLDEN))
    case = golden_case()
    assert set(stored) == set(case)
    for k, v in case.items():
        assert torch.allclose(v, stored[k], rtol=1e-4,
                              atol=1e-5), f"golden {k} moved: {v.flatten()[:4]} vs {stored[k].flatten()[:4]}"
    assert stored["actions"].abs().sum() > 0  # a real sample, not the zero-init output
    assert torch.equal(stored["actions"][:, :3], case["actions"][:, :3])  # the RTC prefix, exact
