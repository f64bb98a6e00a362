"""EgoEngine: egocentric human manipulation videos -> dexterous robot demonstrations.

``engine`` is the pure library (no Prefect). Importing it picks a headless OpenGL
backend for MuJoCo when none is configured and no display is present (EGL; set
``MUJOCO_GL=osmesa`` to use Mesa's software OSMesa instead).
"""

import os as _os

if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"
    _os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

__version__ = "0.1.0"
