"""The built-in "waving while squatting" motion: plausible human, double support throughout, and smooth
in-limit robot angles with the knees bending during the squats."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.errors import MocapFormatError
from wbc.mocap import DOUBLE, JOINTS, infer_support
from wbc.mocap.default_motion import SQUAT_DEPTH, default_motion
from wbc.mocap.retarget import Retargeter
from wbc.model import RobotModel

KNEES = {"g1": ("left_knee_joint", "right_knee_joint"), "talos": ("leg_left_4_joint", "leg_right_4_joint")}
RIGHT_ELBOW = {"g1": "right_elbow_joint", "talos": "arm_right_4_joint"}


@pytest.fixture(scope="module")
def motion():
    return default_motion()


def test_shape_times_and_world_frame(motion) -> None:
    assert motion.joint_names == JOINTS
    assert motion.n_frames == 301 and motion.duration == pytest.approx(10.0)
    np.testing.assert_allclose(np.diff(motion.times), 1 / 30.0)
    assert motion.rate == 30.0 and motion.meta["format"] == "synthetic"
    np.testing.assert_allclose(motion.joint("pelvis")[0, :2], 0.0, atol=1e-12)
    assert 1.6 < motion.stature() < 1.8
    # facing +X: the pelvis x axis points forward at the start
    assert motion.part("pelvis")[0, 0, 0] > 0.99
    assert default_motion(seconds=4.0, rate=100.0).n_frames == 401


def test_plausible_bones_and_fixed_feet(motion) -> None:
    for a, b, length in (
        ("left_hip", "left_knee", 0.42),
        ("right_knee", "right_ankle", 0.42),
        ("right_shoulder", "right_elbow", 0.30),
        ("right_elbow", "right_wrist", 0.26),
        ("left_elbow", "left_wrist", 0.26),
    ):
        d = np.linalg.norm(motion.joint(a) - motion.joint(b), axis=1)
        np.testing.assert_allclose(d, length, atol=1e-9)
    for j in ("left_ankle", "right_ankle", "left_toe", "right_toe"):
        assert np.ptp(motion.joint(j), axis=0).max() < 1e-12  # feet fixed on the floor
    drop = motion.joint("pelvis")[:, 2].max() - motion.joint("pelvis")[:, 2].min()
    assert drop == pytest.approx(SQUAT_DEPTH, abs=1e-3)
    # the right hand goes overhead, the left stays low
    assert motion.joint("right_hand")[:, 2].max() > motion.joint("head")[:, 2].max()
    assert motion.joint("left_hand")[:, 2].max() < motion.joint("pelvis")[:, 2].max()
    # smooth: bounded accelerations of every joint point [m/s^2]
    acc = np.diff(motion.joint_positions, 2, axis=0) * 30.0**2
    assert np.abs(acc).max() < 15.0  # the waving hand is the fastest


def test_double_support_throughout(motion) -> None:
    phases = infer_support(motion)
    assert np.all(phases.phase == DOUBLE)
    assert phases.contact.all()


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
def test_retargets_smooth_within_limits_knees_bending(robot_name: str, motion, request) -> None:
    robot: RobotModel = request.getfixturevalue(robot_name)
    r = Retargeter(robot, filter="none")
    res = r.retarget(motion)
    assert sum(res.clamped_counts.values()) == 0
    margin = np.minimum(res.theta - r.lower, r.upper - res.theta)[:, res.observed_mask]
    assert margin.min() > 0.05  # observed joints (unobserved ones hold the nominal pose)
    acc = np.abs(np.diff(res.theta, 2, axis=0)).max(axis=0) * 30.0**2
    assert acc.max() < 40.0  # rad/s^2; the wave (1 Hz, +-25 deg elbow) is the fastest
    j = robot.joint_index
    pelvis_z = motion.joint("pelvis")[:, 2]
    bottom, top = np.argmin(pelvis_z), 0
    for knee in KNEES[robot_name]:
        k = res.theta[:, j[knee]]
        assert k[bottom] - k[top] > 0.8  # the knees bend about 57 deg more at the bottom
        assert np.corrcoef(k, -pelvis_z)[0, 1] > 0.98
    elbow = res.theta[:, j[RIGHT_ELBOW[robot_name]]]
    waving = (motion.times > 3.0) & (motion.times < 7.0)
    spectrum = np.abs(np.fft.rfft(elbow[waving] - elbow[waving].mean()))
    freqs = np.fft.rfftfreq(int(waving.sum()), 1 / 30.0)
    assert freqs[np.argmax(spectrum)] == pytest.approx(1.0, abs=0.3)  # the 1 Hz wave


def test_bad_arguments() -> None:
    with pytest.raises(MocapFormatError, match="seconds"):
        default_motion(seconds=1.0)
    with pytest.raises(MocapFormatError, match="rate"):
        default_motion(rate=0.0)
