import importlib.util
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

# Tests run on one thread: timings on 2 shared cores are noisy, and determinism matters more.
torch.set_num_threads(1)
os.environ.setdefault("MUJOCO_GL", "egl")

# pytest runs with --import-mode=importlib (test files of the same name live in several
# folders); helper modules beside the tests (e.g. tests/models/model_fixtures.py) are
# imported by name, so their folders go on sys.path.
for _folder in sorted(p for p in Path(__file__).parent.iterdir() if p.is_dir() and not p.name.startswith((".", "_"))):
    if str(_folder) not in sys.path:
        sys.path.append(str(_folder))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def load_script():
    """load_script("NAME") -> scripts/NAME.py imported as a module (the scripts are not a package)."""

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load
