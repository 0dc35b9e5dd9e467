"""safety_sim: a MuJoCo testbed for braking-aware human-robot workspace sharing."""

import os

# First thing, before any submodule imports numba: the kernels' cache folder (kernel_cache.py).
from safety_sim import kernel_cache as _kernel_cache

_kernel_cache.configure()

# dm_control picks an OpenGL backend at import; on headless machines GLFW only warns and nothing
# here needs OpenGL (the depth camera ray-casts). Users who want the OpenGL renderer set it.
os.environ.setdefault("MUJOCO_GL", "disable")

__version__ = "0.1.0"
