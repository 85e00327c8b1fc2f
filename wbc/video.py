"""MP4 videos of a run, rendered offscreen by MuJoCo.

Needs an OpenGL backend. On a headless Linux machine: EGL with Mesa, Debian packages
`libegl1 libegl-mesa0 libgl1-mesa-dri` (`MUJOCO_GL=egl`, which `wbc` sets when there is no display), or
OSMesa (`libosmesa6`, `MUJOCO_GL=osmesa`). Frames are encoded with imageio-ffmpeg (ffmpeg ships in its wheel).
"""

from __future__ import annotations

import logging
from pathlib import Path

import mujoco
import numpy as np

from wbc.errors import WbcError

log = logging.getLogger(__name__)

GL_HINT = (
    "offscreen rendering needs an OpenGL backend: on a headless Debian/Ubuntu machine install "
    "`libegl1 libegl-mesa0 libgl1-mesa-dri` and set MUJOCO_GL=egl (the default when there is no display), "
    "or install `libosmesa6` and set MUJOCO_GL=osmesa"
)


class VideoUnavailable(WbcError):
    """No OpenGL backend for offscreen rendering, or no MP4 encoder."""


class VideoRecorder:
    """Collects frames from a plant with a camera following the robot; `close()` writes the MP4."""

    def __init__(self, plant, path: Path, fps: int = 30, size: tuple[int, int] = (640, 480)):
        self.plant, self.path, self.fps = plant, Path(path), fps
        width, height = size
        try:
            self.renderer = mujoco.Renderer(plant.model, height, width)
        except Exception as exc:  # MuJoCo raises FatalError/RuntimeError/AttributeError by backend
            raise VideoUnavailable(f"cannot render video: {exc}; {GL_HINT}") from exc
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.camera.trackbodyid = plant.root_body
        self.camera.distance = 2.6
        self.camera.azimuth = 150.0
        self.camera.elevation = -12.0
        self.frames: list[np.ndarray] = []

    def __call__(self, plant, t: float) -> None:
        self.renderer.update_scene(plant.data, self.camera)
        self.frames.append(self.renderer.render().copy())

    def close(self) -> Path | None:
        self.renderer.close()
        if not self.frames:
            return None
        try:
            import imageio.v2 as imageio
        except ImportError as exc:
            raise VideoUnavailable(
                "writing MP4 needs imageio and imageio-ffmpeg (pip install imageio-ffmpeg)"
            ) from exc
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with imageio.get_writer(self.path, fps=self.fps, codec="libx264", quality=7, macro_block_size=8) as w:
            for f in self.frames:
                w.append_data(f)  # type: ignore[attr-defined]
        return self.path
