"""What a run shows: the video (size, frames, overlays), the rerun recording, clean output folders."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wbc.cli import main
from wbc.closed_loop import ImitationConfig
from wbc.errors import ConfigError
from wbc.mocap.prepare import load_reference
from wbc.pipeline import compare, imitate

SIZE = (320, 240)


def _frames(path):
    import imageio.v2 as imageio

    return [np.asarray(f) for f in imageio.mimread(path, memtest=False)]


@pytest.fixture(scope="module")
def default_motion(g1):
    return load_reference(g1, None, 500.0)


def test_video_size_frames_and_overlays(g1, default_motion, tmp_path):
    """The MP4 decodes to the configured size, one frame per 1/fps of the run, and the overlays (ZMP, support
    polygon, human skeleton, text) change the pixels against a run with them off."""
    cfg = ImitationConfig(seconds=1.0, video=True, video_size=SIZE)
    on = imitate(g1, default_motion, cfg, tmp_path / "on", progress=False)
    off = imitate(
        g1,
        default_motion,
        ImitationConfig(**{**cfg.__dict__, "video_overlays": False}),
        tmp_path / "off",
        progress=False,
    )
    a, b = _frames(on["video"]), _frames(off["video"])
    assert a[0].shape == (SIZE[1], SIZE[0], 3)
    expected = int(np.floor(on["motion_seconds"] * cfg.video_fps)) + 1  # the logged ticks at 1/fps [s]
    assert len(a) == len(b) == on["video_frames"] == expected
    diff = np.abs(a[len(a) // 2].astype(int) - b[len(b) // 2].astype(int)).sum(axis=2) > 60
    assert diff[: SIZE[1] // 5, : SIZE[0] // 3].mean() > 0.01  # the text, top left
    assert diff.mean() > 0.01  # and the skeleton, the ZMP and the polygon
    assert on["render_seconds"] > 0.0


def test_the_video_leaves_the_simulation_as_it_was(robot, tmp_path):
    """The video draws the floor as a finite square (set in the model while its GL context is made): the
    model's geom sizes come back bitwise, the floor stays an infinite plane, and a run's trajectories with a
    video equal those without."""
    from wbc.sim import Plant
    from wbc.video import VideoRecorder

    plant = Plant(robot, visual=True, mesh_fraction=0.1)
    before = plant.model.geom_size.copy()
    VideoRecorder(plant, tmp_path / "v.mp4", size=SIZE, progress=False).renderer.close()
    assert np.array_equal(plant.model.geom_size, before)
    assert np.all(before[plant.model.geom("floor").id, :2] == 0)
    motion = load_reference(robot, None, 500.0)
    cfg = ImitationConfig(seconds=0.3, video=True, video_size=SIZE)
    imitate(robot, motion, cfg, tmp_path / "on", progress=False)
    imitate(
        robot, motion, ImitationConfig(**{**cfg.__dict__, "video": False}), tmp_path / "off", progress=False
    )
    on, off = np.load(tmp_path / "on" / "trajectories.npz"), np.load(tmp_path / "off" / "trajectories.npz")
    assert np.array_equal(on["q"], off["q"]) and np.array_equal(on["zmp"], off["zmp"], equal_nan=True)


def test_the_drawn_floor_follows_a_robot_far_from_the_origin(g1, tmp_path):
    """The video's floor is a 20-m square drawn about the camera: 30 m from the origin the bottom of the frame is
    floor (grey), not the empty background (black)."""
    from wbc.sim import Plant
    from wbc.video import VideoRecorder

    plant = Plant(g1, visual=True, mesh_fraction=0.1)
    recorder = VideoRecorder(plant, tmp_path / "v.mp4", size=SIZE, progress=False, overlays=False)
    plant.data.qpos[0] = 30.0
    for _ in range(5):
        recorder(plant, 0.0)
    last = _frames(recorder.close())[-1].astype(float)
    assert last[-SIZE[1] // 5 :].mean() > 15.0 and last[: SIZE[1] // 10].mean() < 5.0


def test_rerun_recording_has_the_entities_and_every_tick(g1, default_motion, tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    path = tmp_path / "run.rrd"
    metrics = imitate(g1, default_motion, ImitationConfig(seconds=0.5), tmp_path / "run", False, record=path)
    assert metrics["record"] == str(path)
    store = RrdReader(path).store()
    paths = set(store.schema().entity_paths())
    for entity in ("/balance/zmp", "/balance/support_polygon", "/balance/cog", "/balance/cog_target",
                   "/human/joints", "/human/bones", "/robot/points", "/robot/bones", "/plots/lambda"):  # fmt: skip
        assert entity in paths, entity
    assert f"/robot/links/{g1.model.names[1]}" in paths
    assert f"/plots/joints/{g1.joint_names[0]}/measured" in paths
    ticks: set[int] = set()
    for chunk in store.stream():
        if chunk.entity_path == "/plots/lambda":
            ticks |= set(chunk.to_record_batch().column("tick").to_pylist())
    n = len(np.load(tmp_path / "run" / "trajectories.npz")["time"])
    assert len(ticks) == n and min(ticks) == 0 and max(ticks) == n - 1


def test_a_second_run_leaves_nothing_of_the_first(g1, default_motion, tmp_path):
    """Into a folder with a run: refused without --overwrite; with it, no file of the first run is left that
    the second did not write (the first had a video and an export, the second has neither)."""
    out = tmp_path / "run"
    imitate(
        g1,
        default_motion,
        ImitationConfig(seconds=0.5, video=True, video_size=SIZE),
        out,
        False,
        export=out / "m.csv",
    )
    first = {p.relative_to(out) for p in out.rglob("*") if p.is_file()}
    assert {"video.mp4", "m.csv", "metrics.json"} <= {str(p) for p in first}
    (out / "notes.txt").write_text("mine")  # not a run's: kept
    with pytest.raises(
        ConfigError, match=r"holds the outputs of a previous run; pass --overwrite to replace them"
    ):
        imitate(g1, default_motion, ImitationConfig(seconds=0.5), out, False)
    imitate(g1, default_motion, ImitationConfig(seconds=0.5), out, False, overwrite=True)
    second = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()}
    manifest = set(json.loads((out / ".wbc-outputs.json").read_text())["files"])
    assert not (out / "video.mp4").exists() and not (out / "m.csv").exists()
    assert second == manifest | {"notes.txt", ".wbc-outputs.json"}
    assert (out / "notes.txt").read_text() == "mine"


def test_compare_writes_one_video_of_the_controllers_side_by_side(g1, default_motion, tmp_path, capsys):
    cfg = ImitationConfig(seconds=0.5, video=True, video_size=SIZE)
    compare(g1, default_motion, ["direct", "qp"], tmp_path / "cmp", cfg)
    frames = _frames(tmp_path / "cmp" / "compare.mp4")
    each = _frames(tmp_path / "cmp" / "qp" / "video.mp4")
    assert frames[0].shape == (SIZE[1], SIZE[0], 3) and len(frames) == len(each)
    assert (
        main(
            [
                "compare",
                "--robot",
                "g1",
                "--seconds",
                "0.2",
                "--no-video",
                "--controllers",
                "qp",
                "--out",
                str(tmp_path / "cmp"),
            ]
        )
        == 2
    )
    assert "--overwrite" in capsys.readouterr().err


@pytest.mark.parametrize("samples", [0, 4])
def test_the_video_frames_are_the_renderers_pictures(g1, tmp_path, samples):
    """The video's frames are MuJoCo's rendered pictures, upright and in RGB, read without (0) or with (4)
    multisampling: the decoded frame is within H.264's error of `Renderer.render()` of the same scene, and far
    from it flipped or with red and blue swapped."""
    import mujoco

    from wbc.sim import Plant
    from wbc.video import VideoRecorder

    plant = Plant(g1, visual=True, mesh_fraction=0.1)
    mujoco.mj_forward(plant.model, plant.data)
    reference = VideoRecorder(plant, tmp_path / "r.mp4", size=SIZE, progress=False, overlays=False)
    q = plant.data.qpos
    reference.camera.lookat[:] = (q[0], q[1], 0.55 * q[2] + 0.15)  # the video's first look-at point
    mujoco.mj_camlight(plant.model, plant.data)
    reference.renderer.update_scene(plant.data, reference.camera)
    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
        reference.renderer.scene.flags[flag] = 0
    picture = reference.renderer.render().astype(float)
    reference.renderer.close()
    recorder = VideoRecorder(
        plant, tmp_path / "v.mp4", size=SIZE, progress=False, overlays=False, samples=samples
    )
    for _ in range(3):
        recorder(plant, 0.0)
    frame = _frames(recorder.close())[0].astype(float)
    error = np.abs(frame - picture).mean()
    assert error < 3.0
    assert np.abs(frame[::-1] - picture).mean() > 4 * error
    assert np.abs(frame[:, :, ::-1] - picture).mean() > 2 * error


def test_a_failing_encoder_is_a_clear_error(g1, tmp_path):
    from wbc.sim import Plant
    from wbc.video import VideoRecorder, VideoUnavailable

    plant = Plant(g1, visual=True, mesh_fraction=0.1)
    (tmp_path / "v.mp4").mkdir()  # ffmpeg cannot write a file where a folder is
    recorder = VideoRecorder(plant, tmp_path / "v.mp4", size=SIZE, progress=False, overlays=False)
    for _ in range(30):
        recorder(plant, 0.0)
    with pytest.raises(VideoUnavailable, match="the MP4 encoder failed"):
        recorder.close()
