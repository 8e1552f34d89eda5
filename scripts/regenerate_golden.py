"""Regenerate tests/models/golden/tiny_policy.safetensors (seeded loss terms + sampled actions).

    .venv/bin/python scripts/regenerate_golden.py [--check]

When regenerating is allowed: ONLY after a deliberate change to the model's numerics — its
architecture, initialization, the noise schedule, the sampler, preprocessing, or a pinned
dependency (torch / transformers / diffusers) whose random init changed — and the commit
message must say which change moved the numbers. Never regenerate to make a failing golden
test pass without knowing why it failed: that is exactly the silent drift the test exists to
catch. ``--check`` compares without writing (exit 1 on a mismatch).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "models"))

from model_fixtures import GOLDEN_FILE, golden_case  # noqa: E402

GOLDEN = ROOT / "tests" / "models" / "golden" / GOLDEN_FILE


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare with the stored file, write nothing")
    args = parser.parse_args()
    torch.set_num_threads(1)
    case = golden_case()
    if args.check:
        stored = load_file(str(GOLDEN))
        ok = all(torch.allclose(stored[k], v, rtol=1e-4, atol=1e-5) for k, v in case.items())
        print("golden numbers match" if ok else "golden numbers DIFFER")
        return 0 if ok else 1
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=GOLDEN.parent, suffix=".tmp")
    os.close(fd)
    save_file({k: v.contiguous() for k, v in case.items()}, tmp)
    os.chmod(tmp, 0o644)
    os.replace(tmp, GOLDEN)
    print(f"wrote {GOLDEN.relative_to(ROOT)}: " + ", ".join(f"{k} {tuple(v.shape)}" for k, v in case.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
