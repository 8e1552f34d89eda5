"""The embedded MuJoCo household benchmark: the Unitree G1 (Dex3) in rooms built in code.

Parts: ``types`` (WholeBodyTarget), ``assets`` (robot files, license, low-poly cache), ``robot``
(the G1 spec and index maps), ``scene`` (furniture/object primitives), ``world`` (kinematic
whole-body execution + object physics + grasping), ``render`` (ego/exo RGB-D), ``env``
(the gymnasium-style HouseholdEnv), ``tasks``/``experts``/``motion`` (task suite and scripted
experts), ``controller`` (the SONIC-shaped latent motion codec).

Submodules are imported lazily (``from omega0.sim.world import World``): mujoco and GL load
only when the simulator is used.
"""

import os as _os

# Headless by default: offscreen EGL (software llvmpipe where there is no GPU). Must be set before
# mujoco picks its GL backend; export MUJOCO_GL=osmesa (or glfw) to choose another.
_os.environ.setdefault("MUJOCO_GL", "egl")
