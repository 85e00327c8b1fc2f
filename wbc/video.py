"""MP4 videos of a run, rendered offscreen by MuJoCo.

Needs an OpenGL backend. On a headless Linux machine: EGL with Mesa, Debian packages
`libegl1 libegl-mesa0 libgl1-mesa-dri` (`MUJOCO_GL=egl`, which `wbc` sets when there is no display), or
OSMesa (`libosmesa6`, `MUJOCO_GL=osmesa`). Frames are encoded with imageio-ffmpeg (ffmpeg ships in its wheel).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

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


PHASE_NAMES = {0: "double support", 1: "left foot", 2: "right foot"}
RGBA_ZMP = (0.9, 0.1, 0.1, 1.0)
RGBA_POLYGON = (0.1, 0.75, 0.2, 1.0)
RGBA_HUMAN = (0.2, 0.45, 0.95, 0.9)
# An infinite plane is drawn as a grid out to the far clip plane; llvmpipe pays for its vertices on every frame.
# The video draws it as a square of this half-size and grid spacing [m] instead, which MuJoCo moves with the
# camera as it does an infinite plane (the model's size is infinite again once the context is made); the
# physics' plane stays infinite.
FLOOR_HALF_SIZE_M = 20.0
FLOOR_GRID_M = 0.5
# Sphere and capsule tessellation (MuJoCo's default 28 slices / 16 stacks): the skeleton's ~40 capsules and
# spheres cost as much to rasterize as the robot's meshes at the default; at this size they look the same.
SLICES, STACKS = 16, 8


# H.264 at constant quality, every video. x264's `veryfast` preset: its threads share the cores with the software
# rasterizer, and at this quality its files are no larger than the default `medium`'s (the default job's video:
# 1.58 against 1.59 MB, in 6.0-6.2 s against 7.5-8.9 s of rendering; CHANGELOG).
_H264 = {"codec": "libx264", "quality": 7, "macro_block_size": 8}
_H264_PRESET = ["-preset", "veryfast"]


def _writer(imageio, path: Path, fps: int):
    """An H.264 MP4 writer of RGB frames (imageio's)."""
    return imageio.get_writer(path, fps=fps, ffmpeg_params=_H264_PRESET, **_H264)


class _FrameWriter:
    """Encodes BGRA frames (rows bottom-up) to an H.264 MP4 in a thread, so that the next frame is rendered while
    ffmpeg reads this one from the pipe. The frames come from a ring of buffers (`next_buffer`), which the
    queue's bound keeps from being overwritten before they are sent."""

    QUEUE = 2

    def __init__(self, path: Path, fps: int, width: int, height: int):
        import queue
        import threading

        import imageio_ffmpeg

        self._gen = imageio_ffmpeg.write_frames(
            str(path),
            (width, height),
            pix_fmt_in="bgra",
            fps=fps,
            output_params=[*_H264_PRESET, "-vf", "vflip"],
            **_H264,
        )
        self._gen.send(None)
        self._ring = [np.zeros((height, width, 4), np.uint8) for _ in range(self.QUEUE + 2)]
        self._n = 0
        self._queue: Any = queue.Queue(self.QUEUE)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="video-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (frame := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._gen.send(frame)
                except BaseException as exc:  # (raised in the caller's thread: write/close)
                    self._error = exc

    def next_buffer(self) -> np.ndarray:
        self._n += 1
        return self._ring[self._n % len(self._ring)]

    def write(self, frame: np.ndarray) -> None:
        if self._error is not None:
            raise VideoUnavailable(f"the MP4 encoder failed: {self._error}") from self._error
        self._queue.put(frame)

    def __enter__(self) -> _FrameWriter:
        return self

    def __exit__(self, *exc) -> None:
        self._queue.put(None)
        self._thread.join()
        try:
            self._gen.close()
        except Exception as e:
            if exc[0] is None and self._error is None:
                self._error = e
        if exc[0] is None and self._error is not None:
            raise VideoUnavailable(f"the MP4 encoder failed: {self._error}") from self._error


class VideoRecorder:
    """Records the robot's configuration and the overlays' data at the video rate during a run (cheap: a copy of
    qpos and a few numbers) and renders the MP4 afterwards in `close()`, so the run's timing is unaffected.

    The camera follows the robot's base, smoothed (time constant `follow_seconds`). With `overlays`: the
    measured ZMP as a red dot and the measured support polygon as green lines on the floor, the retarget
    source's human skeleton (capsules, from the motion reference) beside the robot at the motion time played,
    and the time, the support phase and λ as text. Shadows and reflections are off: with software OpenGL (Mesa
    llvmpipe) they make a frame of the G1's 290k mesh faces take ~0.3 s instead of ~0.09 s (480×360).
    `samples`: the offscreen buffer's multisampling (MuJoCo's default 4); 0 by default, as llvmpipe rasterizes
    every sample (the default job's frames take half the time) and H.264 blurs the edges it would smooth.
    """

    def __init__(
        self,
        plant,
        path: Path,
        fps: int = 25,
        size: tuple[int, int] = (1280, 720),
        progress: bool = True,
        overlays: bool = True,
        motion=None,
        follow_seconds: float = 0.5,
        samples: int = 0,
    ):
        self.plant, self.path, self.fps, self.progress = plant, Path(path), fps, progress
        self.overlays, self.motion, self.follow_seconds = overlays, motion, follow_seconds
        self.samples = samples
        width, height = size
        vis = (
            plant.model.vis.global_
        )  # the offscreen framebuffer must hold the frame (MuJoCo's default: 640×480)
        vis.offwidth, vis.offheight = max(vis.offwidth, width), max(vis.offheight, height)
        model = plant.model
        quality = model.vis.quality  # read when the renderer makes its GL context, as the planes' sizes are
        quality.offsamples, quality.numslices, quality.numstacks = samples, SLICES, STACKS
        planes = np.flatnonzero(
            (model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE) & (model.geom_size[:, :2] == 0).any(axis=1)
        )
        sizes = model.geom_size[planes].copy()
        model.geom_size[planes] = (FLOOR_HALF_SIZE_M, FLOOR_HALF_SIZE_M, FLOOR_GRID_M)
        try:
            self.renderer = mujoco.Renderer(model, height, width)
        except Exception as exc:  # MuJoCo raises FatalError/RuntimeError/AttributeError by backend
            raise VideoUnavailable(f"cannot render video: {exc}; {GL_HINT}") from exc
        finally:
            model.geom_size[planes] = sizes
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE  # its look-at point follows the base (see close)
        self.camera.distance = 3.4
        self.camera.azimuth = 135.0
        self.camera.elevation = -12.0
        self.qpos: list[np.ndarray] = []
        self.info: list[dict] = []
        self.render_seconds = 0.0
        self._font: Any = None  # PIL font, loaded on the first frame

    def __call__(self, plant, t: float, runlog=None) -> None:
        self.qpos.append(plant.data.qpos.copy())
        if runlog is not None and runlog.t:
            self.info.append(
                {
                    "t": float(runlog.t[-1]),
                    "t_motion": float(runlog.t_motion[-1]),
                    "phase": int(runlog.phase[-1]),
                    "lam": float(runlog.lam[-1]),
                    "zmp": runlog.zmp[-1],
                    "polygon": runlog.polygon[-1],
                }
            )
        else:
            self.info.append({"t": float(t)})

    # -- overlays ----------------------------------------------------------------------------------

    @staticmethod
    def _geom(scene) -> object | None:
        if scene.ngeom >= scene.maxgeom:
            return None
        g = scene.geoms[scene.ngeom]
        scene.ngeom += 1
        return g

    def _sphere(self, scene, pos, radius: float, rgba) -> None:
        g = self._geom(scene)
        if g is not None:
            mujoco.mjv_initGeom(
                g,
                mujoco.mjtGeom.mjGEOM_SPHERE,
                np.array([radius, 0, 0]),
                np.asarray(pos, float),
                np.eye(3).ravel(),
                np.asarray(rgba, np.float32),
            )

    def _capsule(self, scene, a, b, radius: float, rgba) -> None:
        g = self._geom(scene)
        if g is not None:
            mujoco.mjv_initGeom(
                g,
                mujoco.mjtGeom.mjGEOM_CAPSULE,
                np.zeros(3),
                np.zeros(3),
                np.zeros(9),
                np.asarray(rgba, np.float32),
            )
            mujoco.mjv_connector(
                g, mujoco.mjtGeom.mjGEOM_CAPSULE, radius, np.asarray(a, float), np.asarray(b, float)
            )

    def _draw(self, scene, info: dict, human) -> None:
        zmp = info.get("zmp")
        if zmp is not None and np.all(np.isfinite(zmp)):
            self._sphere(scene, (zmp[0], zmp[1], 0.004), 0.018, RGBA_ZMP)
        poly = info.get("polygon")
        if poly is not None:
            for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
                self._capsule(scene, (a[0], a[1], 0.002), (b[0], b[1], 0.002), 0.004, RGBA_POLYGON)
        if human is not None:
            pts, pairs = human
            for a, b in pairs:
                self._capsule(scene, pts[a], pts[b], 0.022, RGBA_HUMAN)
            for p in pts:
                self._sphere(scene, p, 0.03, RGBA_HUMAN)

    def _text(self, frame: np.ndarray, info: dict) -> np.ndarray:
        """Writes the text, white with a black shadow, into the frame's top-left corner in place: PIL draws the
        lines once into a small coverage mask, composited with numpy (drawing on the whole frame cost more than
        the rest of the overlays)."""
        from PIL import Image, ImageDraw, ImageFont

        size = max(12, frame.shape[0] // 28)
        if self._font is None:
            self._font = ImageFont.load_default(size=size)
        lines = [f"t = {info['t']:.2f} s"]
        if "phase" in info:
            lam = info["lam"]
            lines.append(f"support: {PHASE_NAMES.get(info['phase'], '?')}")
            lines.append(
                "lambda = -" if not np.isfinite(lam) else f"lambda = {lam:.2f}"
            )  # (λ: not in the font)
        h, w = min(frame.shape[0] - 1, 5 * size), min(frame.shape[1] - 1, 20 * size)
        mask = Image.new("L", (w, h), 0)
        draw = ImageDraw.Draw(mask)
        x, y = size // 2, size // 2
        for line in lines:
            draw.text((x, y), line, fill=255, font=self._font)
            y += int(size * 1.3)
        box = mask.getbbox()
        if box is None:
            return frame
        x0, y0, x1, y1 = box
        cover = np.asarray(mask.crop(box), dtype=np.float32)[:, :, None] * (1.0 / 255.0)
        shadow = frame[y0 + 1 : y1 + 1, x0 + 1 : x1 + 1]
        shadow[:] = shadow * (1.0 - cover)
        text = frame[y0:y1, x0:x1]
        text[:] = text * (1.0 - cover) + 255.0 * cover
        return frame

    def _read_frame(self, out: np.ndarray) -> None:
        """Renders the scene into `out` (H, W, 4): BGRA, rows bottom-up, as OpenGL stores them (the writer flips
        them; Mesa reads BGRA without converting: MuJoCo's RGB read and flip cost ~3 ms a 1280×720 frame)."""
        r = self.renderer
        if self.samples:  # a multisampled buffer is resolved by MuJoCo's own read
            out[::-1, :, 2::-1] = r.render()
            return
        from OpenGL import GL  # (PyOpenGL: a dependency of mujoco's renderer)

        if r._gl_context:
            r._gl_context.make_current()
        mujoco.mjr_render(r._rect, r.scene, r._mjr_context)
        # (PyOpenGL writes into a numpy array in place; its stubs do not list numpy)
        GL.glReadPixels(0, 0, r.width, r.height, GL.GL_BGRA, GL.GL_UNSIGNED_BYTE, out)  # type: ignore[arg-type]

    def close(self) -> Path | None:
        """Render the recorded frames and write the MP4; returns its path (None if nothing was recorded)."""
        import time

        if not self.qpos:
            self.renderer.close()
            return None
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as exc:
            self.renderer.close()
            raise VideoUnavailable("writing MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg)") from exc
        t0 = time.perf_counter()
        model = self.plant.model
        data = mujoco.MjData(model)
        humans = None
        if self.overlays and self.motion is not None and len(self.info) == len(self.qpos):
            from wbc.record import BONES, human_at

            got = human_at(self.motion, np.array([i.get("t_motion", i["t"]) for i in self.info]))
            if got is not None:
                pts, names = got
                pairs = [(names.index(a), names.index(b)) for a, b in BONES if a in names and b in names]
                humans = [(p, pairs) for p in pts]
        frames = range(len(self.qpos))
        if self.progress:
            from tqdm import tqdm

            frames = tqdm(frames, desc="rendering video", unit="frame", leave=False)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        a = 1.0 - np.exp(-1.0 / (self.fps * max(self.follow_seconds, 1e-6)))
        lookat = None
        with _FrameWriter(self.path, self.fps, self.renderer.width, self.renderer.height) as w:
            for n in frames:
                qpos = self.qpos[n]
                data.qpos[:] = qpos
                mujoco.mj_kinematics(model, data)
                target = np.array([qpos[0], qpos[1], 0.55 * qpos[2] + 0.15])  # mid-body
                lookat = target if lookat is None else lookat + a * (target - lookat)
                if humans is not None:  # keep the human in view too: look between the two
                    lookat_h = 0.5 * (lookat + np.r_[humans[n][0][:, :2].mean(axis=0), lookat[2]])
                    self.camera.lookat[:] = lookat_h
                else:
                    self.camera.lookat[:] = lookat
                mujoco.mj_camlight(model, data)
                self.renderer.update_scene(data, self.camera)
                scene = self.renderer.scene
                scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
                scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
                info = self.info[n] if n < len(self.info) else {"t": 0.0}
                if self.overlays:
                    self._draw(scene, info, humans[n] if humans is not None else None)
                frame = w.next_buffer()
                self._read_frame(frame)
                if self.overlays:
                    self._text(frame[::-1], info)  # (rows bottom-up, as OpenGL reads them)
                w.write(frame)
        self.renderer.close()
        self.render_seconds = time.perf_counter() - t0
        return self.path


def side_by_side(
    videos: dict[str, Path], path: Path, fps: int = 25, size: tuple[int, int] = (1280, 720)
) -> Path:
    """One MP4 of several runs' videos ({label: path}) in a grid of `size` (2 columns from 2 runs on), each
    panel labelled; a run that ended early (a fall) holds its last frame."""
    import imageio.v2 as imageio
    from PIL import Image, ImageDraw, ImageFont

    labels = list(videos)
    cols = 1 if len(labels) == 1 else 2
    rows = (len(labels) + cols - 1) // cols
    width, height = size
    pw, ph = width // cols - (width // cols) % 2, height // rows - (height // rows) % 2
    clips = {c: [np.asarray(f) for f in imageio.mimread(videos[c], memtest=False)] for c in labels}
    n = max(len(v) for v in clips.values())
    font = ImageFont.load_default(size=max(12, ph // 16))
    path = Path(path)
    with _writer(imageio, path, fps) as w:
        for k in range(n):
            canvas = Image.new("RGB", (pw * cols, ph * rows))
            for i, c in enumerate(labels):
                frames = clips[c]
                if not frames:
                    continue
                panel = Image.fromarray(frames[min(k, len(frames) - 1)]).resize((pw, ph))
                ImageDraw.Draw(panel).text((pw - 10, ph - 10), c, fill=(255, 255, 0), font=font, anchor="rb")
                canvas.paste(panel, ((i % cols) * pw, (i // cols) * ph))
            w.append_data(np.asarray(canvas))  # type: ignore[attr-defined]
    return path
