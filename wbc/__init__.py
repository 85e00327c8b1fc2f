"""wbc: human motion capture to dynamically stable humanoid motion."""

import os as _os

# MuJoCo picks its OpenGL backend when it is first imported; on a machine without a display, offscreen
# rendering (videos) needs EGL. Set before anything in this package imports mujoco; a user's choice wins.
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"

__version__ = "0.1.0"
