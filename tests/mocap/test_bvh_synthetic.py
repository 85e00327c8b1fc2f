"""BVH kinematics and format variants on small synthetic files (exact expectations)."""

from __future__ import annotations

import numpy as np
import pytest
from mocap_helpers import MINI_JOINTS, make_bvh, mini_channel_count
from scipy.spatial.transform import Rotation

from wbc.mocap import MocapWarning, load_motion
from wbc.mocap.bvh import forward_kinematics, parse_bvh


def _write(tmp_path, text: str, name: str = "mini.bvh", newline: str | None = None):
    p = tmp_path / name
    p.write_bytes(text.encode("utf-8"))
    return p


def test_fk_matches_scipy_for_mixed_rotation_orders(tmp_path) -> None:
    rng = np.random.default_rng(5)
    orders = {"LeftShoulder": "Xrotation Yrotation Zrotation", "LeftElbow": "Yrotation Zrotation Xrotation"}
    n = mini_channel_count()
    motion = rng.uniform(-60, 60, size=(4, n))
    p = _write(tmp_path, make_bvh(motion=motion, joint_channels=orders))
    data = parse_bvh(p)
    motion = data.motion  # the values as written (6 decimals)
    pos, rot = forward_kinematics(data)
    names = [j.name for j in data.joints]
    # chain Hips > Chest > LeftCollar > LeftShoulder > LeftElbow > LeftWrist, checked by hand with scipy
    offsets = {nm: np.array(o) for nm, _, o in MINI_JOINTS}
    for t in range(4):
        r = Rotation.from_euler("ZXY", motion[t, 3:6], degrees=True)
        x = motion[t, :3].copy()
        for nm in ("Chest", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist"):
            x = x + r.apply(offsets[nm])
            j = data.joints[names.index(nm)]
            ch = [c[0] for c in j.channels]
            r = r * Rotation.from_euler("".join(ch), motion[t, j.column : j.column + 3], degrees=True)
            np.testing.assert_allclose(pos[t, names.index(nm)], x, atol=1e-9)
            np.testing.assert_allclose(rot[t, names.index(nm)], r.as_matrix(), atol=1e-9)


def test_channel_order_is_free(tmp_path) -> None:
    n = mini_channel_count()
    motion = np.random.default_rng(6).uniform(-30, 30, size=(3, n))
    motion[:, :3] = [[0, 95, 0], [1, 95, 0], [2, 94, 1]]
    a = load_motion(_write(tmp_path, make_bvh(motion=motion), "a.bvh"), scale="cm")
    # same motion, positions interleaved with rotations in the root CHANNELS line
    perm_names = "Zrotation Yposition Xrotation Xposition Yrotation Zposition"
    std = ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
    perm = [std.index(c) for c in perm_names.split()]
    m2 = motion.copy()
    m2[:, :6] = motion[:, perm]
    b = load_motion(_write(tmp_path, make_bvh(motion=m2, root_channels=perm_names), "b.bvh"), scale="cm")
    np.testing.assert_allclose(a.joint_positions, b.joint_positions, atol=1e-12)


def test_y_up_to_z_up_units_and_root_offset(tmp_path) -> None:
    n = mini_channel_count()
    motion = np.zeros((3, n))
    motion[:, :3] = [[500.0, 95.0, -300.0], [500.0, 95.0, -290.0], [500.0, 95.0, -280.0]]
    p = _write(tmp_path, make_bvh(motion=motion, root_offset=(500.0, 95.0, -300.0)))
    sk = load_motion(p)
    assert sk.meta["unit"] == "cm"
    assert sk.meta["file_up_axis"] == "y"
    # zero rotations: T-ish rest pose facing +Z in the file -> facing +X; root OFFSET not added
    np.testing.assert_allclose(sk.joint("pelvis")[:, 2], 0.95, atol=1e-12)
    np.testing.assert_allclose(sk.joint("pelvis")[:, 0], [0.0, 0.1, 0.2], atol=1e-12)
    np.testing.assert_allclose(sk.joint("head")[0], [0.0, 0.0, 0.95 + 0.65 + 0.08], atol=1e-12)
    assert sk.joint("left_hip")[0, 1] == pytest.approx(0.09)
    np.testing.assert_allclose(sk.part_orientations[0], np.broadcast_to(np.eye(3), (15, 3, 3)), atol=1e-12)


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"])
def test_line_endings_and_trailing_spaces(tmp_path, newline: str) -> None:
    ref = load_motion(_write(tmp_path, make_bvh(), "ref.bvh"))
    text = make_bvh(newline=newline).replace(newline, "  " + newline)
    mixed = make_bvh().split("\n")
    mixed = "".join(ln + ("\r\n" if i % 3 == 0 else "\n") for i, ln in enumerate(mixed))
    for i, t in enumerate((text, mixed)):
        sk = load_motion(_write(tmp_path, t, f"v{i}.bvh"))
        np.testing.assert_allclose(sk.joint_positions, ref.joint_positions)


def test_segment_naming_convention_maps_clavicle_correctly(tmp_path) -> None:
    rename = {
        "Chest": "Spine1",
        "LeftCollar": "LeftShoulder",
        "LeftShoulder": "LeftArm",
        "LeftElbow": "LeftForeArm",
        "LeftWrist": "LeftHand",
        "RightCollar": "RightShoulder",
        "RightShoulder": "RightArm",
        "RightElbow": "RightForeArm",
        "RightWrist": "RightHand",
        "LeftHip": "LeftUpLeg",
        "LeftKnee": "LeftLeg",
        "LeftAnkle": "LeftFoot",
        "LeftToe": "LeftToeBase",
        "RightHip": "RightUpLeg",
        "RightKnee": "RightLeg",
        "RightAnkle": "RightFoot",
        "RightToe": "RightToeBase",
    }
    ref = load_motion(_write(tmp_path, make_bvh(), "joint_names.bvh"))
    seg = load_motion(_write(tmp_path, make_bvh(rename=rename), "segment_names.bvh"))
    assert seg.meta["joint_map"]["left_shoulder"] == "LeftArm"
    np.testing.assert_allclose(seg.joint_positions, ref.joint_positions)
    prefixed = {k: f"mixamorig:{v}" for k, v in rename.items()}
    mix = load_motion(_write(tmp_path, make_bvh(rename=prefixed), "mixamo.bvh"))
    np.testing.assert_allclose(mix.joint_positions, ref.joint_positions)


def test_header_frame_count_mismatch(tmp_path) -> None:
    text = make_bvh(frames=6, claimed_frames=5)
    with pytest.warns(MocapWarning, match="trusting the header"):
        sk = load_motion(_write(tmp_path, text))
    assert sk.n_frames == 5
    short = make_bvh(frames=4, claimed_frames=6)
    with pytest.warns(MocapWarning, match="loading 4 frames"):
        sk = load_motion(_write(tmp_path, short, "short.bvh"), allow_truncated=True)
    assert sk.n_frames == 4


def test_synthetic_tpose_first_frame_dropped(tmp_path) -> None:
    n = mini_channel_count()
    motion = np.random.default_rng(7).normal(0, 5, size=(5, n))
    motion[:, :3] = [0, 95, 0]
    motion[0, 3:] = 0.0
    motion[0, 10] = -21.0
    sk = load_motion(_write(tmp_path, make_bvh(motion=motion)))
    assert sk.meta["dropped_frames"] == [0] and sk.n_frames == 4
    assert sk.times[0] == pytest.approx(0.01)
    keep = load_motion(_write(tmp_path, make_bvh(motion=motion), "k.bvh"), drop_tpose=False)
    assert keep.n_frames == 5


def test_z_up_file_is_detected(tmp_path) -> None:
    n = mini_channel_count()
    motion = np.zeros((3, n))
    motion[:, :3] = [[0.0, 0.0, 95.0], [0.0, 5.0, 95.0], [0.0, 10.0, 95.0]]  # (z, x, y) of a Y-up walk
    zup = load_motion(_write(tmp_path, make_bvh(motion=motion, z_up=True), "zup.bvh"))
    motion[:, :3] = [[0.0, 95.0, 0.0], [5.0, 95.0, 0.0], [10.0, 95.0, 0.0]]
    yup = load_motion(_write(tmp_path, make_bvh(motion=motion), "yup.bvh"))
    assert zup.meta["file_up_axis"] == "z" and yup.meta["file_up_axis"] == "y"
    np.testing.assert_allclose(zup.joint_positions, yup.joint_positions, atol=1e-12)
    forced = load_motion(_write(tmp_path, make_bvh(motion=motion), "forced.bvh"), up="y")
    np.testing.assert_allclose(forced.joint_positions, yup.joint_positions)
