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
    """Records the robot's configuration at the video rate during a run (cheap: a copy of qpos) and renders
    the MP4 afterwards in `close()`, with a camera following the robot, so the run's timing is unaffected.

    Shadows and reflections are off: with software OpenGL (Mesa llvmpipe) they make a frame of the G1's
    290k mesh faces take ~0.3 s instead of ~0.09 s (measured at 480×360).
    """

    def __init__(
        self, plant, path: Path, fps: int = 25, size: tuple[int, int] = (480, 360), progress: bool = True
    ):
        self.plant, self.path, self.fps, self.progress = plant, Path(path), fps, progress
        width, height = size
        try:
            self.renderer = mujoco.Renderer(plant.model, height, width)
        except Exception as exc:  # MuJoCo raises FatalError/RuntimeError/AttributeError by backend
            raise VideoUnavailable(f"cannot render video: {exc}; {GL_HINT}") from exc
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE  # its look-at point follows the base (see close)
        self.camera.distance = 2.8
        self.camera.azimuth = 145.0
        self.camera.elevation = -10.0
        self.qpos: list[np.ndarray] = []

    def __call__(self, plant, t: float) -> None:
        self.qpos.append(plant.data.qpos.copy())

    def close(self) -> Path | None:
        """Render the recorded frames and write the MP4; returns its path (None if nothing was recorded)."""
        if not self.qpos:
            self.renderer.close()
            return None
        try:
            import imageio.v2 as imageio
        except ImportError as exc:
            self.renderer.close()
            raise VideoUnavailable(
                "writing MP4 needs imageio and imageio-ffmpeg (pip install imageio-ffmpeg)"
            ) from exc
        model = self.plant.model
        data = mujoco.MjData(model)
        frames = self.qpos
        if self.progress:
            from tqdm import tqdm

            frames = tqdm(frames, desc="rendering video", unit="frame", leave=False)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with imageio.get_writer(self.path, fps=self.fps, codec="libx264", quality=7, macro_block_size=8) as w:
            for qpos in frames:
                data.qpos[:] = qpos
                mujoco.mj_kinematics(model, data)
                self.camera.lookat[:] = [qpos[0], qpos[1], 0.55 * qpos[2] + 0.15]  # mid-body
                mujoco.mj_camlight(model, data)
                self.renderer.update_scene(data, self.camera)
                self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
                self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
                w.append_data(self.renderer.render())  # type: ignore[attr-defined]
        self.renderer.close()
        return self.path
