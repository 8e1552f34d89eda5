"""Thread and GL defaults for the scripts beside the package (benchmarks/, experiments/, scripts/).

Call `pin_threads` before numpy, torch or mujoco load: their thread pools and GL backend read the
environment once, at import. A value already set in the environment wins, so a run can still ask for
more threads (`OMP_NUM_THREADS=2 python benchmarks/training.py`). Two jobs on this project's 2-core
machines run ~10x slower when each takes both cores; one thread each is the default here.
"""

from __future__ import annotations

import os

BLAS_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def pin_threads(threads: int | None = 1, *, gl: bool = False, blas: bool = False) -> None:
    """Default OMP_NUM_THREADS to `threads` (None: leave it), with `blas` the OpenBLAS and MKL pools too,
    and with `gl` MUJOCO_GL to egl (offscreen rendering)."""
    if threads is not None:
        os.environ.setdefault("OMP_NUM_THREADS", str(threads))
        if blas:
            for var in BLAS_VARS:
                os.environ.setdefault(var, str(threads))
    if gl:
        os.environ.setdefault("MUJOCO_GL", "egl")
