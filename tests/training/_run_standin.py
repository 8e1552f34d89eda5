"""Child process for the signal tests: train the stand-in; optionally slow checkpoint writes.

usage: _run_standin.py OUT STEPS SLOW_WRITES(0/1)

test_trainer.py runs it as a script, so Python puts this folder first on sys.path and
`standin` beside it imports by name.
"""

import sys
import time
from pathlib import Path

import torch

torch.set_num_threads(1)  # before the training modules load

from omega0.training import checkpoint as ckpt_io  # noqa: E402
from omega0.training.config import TrainConfig  # noqa: E402
from omega0.training.trainer import Trainer  # noqa: E402

from standin import standin_recipe  # noqa: E402

out, steps, slow = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
recipe = standin_recipe()
if slow:  # the third checkpoint write stops after the model files (and says so), so a kill lands mid-write
    inner = recipe.save_model
    saves = []

    def save_model(m, d):
        inner(m, d)
        saves.append(d)
        if len(saves) == 3:
            (out / "writing").write_text(str(d))
            time.sleep(120)

    recipe.save_model = save_model
else:  # make steps slow enough that a signal arrives mid-run
    inner_build = recipe.build_model

    def build():
        m = inner_build()
        f = m.compute_loss

        def slow_loss(batch):
            time.sleep(0.01)
            return f(batch)

        m.compute_loss = slow_loss
        return m

    recipe.build_model = build
cfg = TrainConfig(stage="stage2", batch_size=8, steps=steps, save_every=1 if slow else 0, keep_last=3,
                  tensorboard=False, deterministic=True)
out.mkdir(parents=True, exist_ok=True)
(out / "started").write_text("1")
res = Trainer(cfg, recipe, out).fit()
print("stopped at", res.step, "interrupted", res.interrupted, flush=True)
assert ckpt_io.latest_checkpoint(out)
