"""Retargeting (paper Sec. II): shared recordings, round trips through the robots' own kinematics, bad
input, live vs batch, mirroring, clamping, the motion reference and the CLI.

Round trip: smooth random in-limit joint trajectories -> pinocchio FK of the robot -> a human Skeleton
whose joints sit at the robot's points (`Retargeter.zero_points`) carried by the robot's links -> the
retargeter (filter off) -> the same angles.  Two fixtures:

* "chain": each bone (parent joint -> joint) is the robot's zero-pose bone turned with the link that
  carries it (FK link rotations); joints therefore move like ball joints at the robot's points.  Exact
  (< 1e-3 rad, in practice ~1e-14) for every observed joint, under the conditions in `CONDITIONS`.
* "links": each human joint is a point fixed in one robot link (raw FK positions).  Exact only where the
  robot's joint axes meet at those points: TALOS's legs.  G1's hip axes do not meet (roll axis 3 cm
  below pitch, yaw axis 2.5 cm in front), nor do its shoulder axes, and TALOS's arm_1 turns the whole
  shoulder about a vertical axis 0.137 m inside it, so there the points move within the links and the
  angles differ by a few hundredths of a radian (reported by the benchmark script, not asserted here).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from mocap_helpers import FILES, load_shared

from wbc.config import load_config
from wbc.errors import ConfigError, MocapFormatError, RetargetError
from wbc.mocap import (
    DOUBLE,
    JOINTS,
    PARTS,
    Skeleton,
    SupportPhases,
    infer_support,
    neutral_pose,
    part_orientations_frame,
)
from wbc.mocap.default_motion import default_motion
from wbc.mocap.retarget import (
    BONES,
    REFERENCE_KEYS,
    Calibration,
    MotionReference,
    Retargeter,
    make_reference,
)
from wbc.model import RobotModel

#: Joints the retargeter does not drive, and why (kept in step with the configs by a test).
EXCLUDED = {
    "g1": {
        "left_ankle_roll_joint": "foot twist about the heel-to-toe axis: only ankle and toe are tracked",
        "right_ankle_roll_joint": "foot twist about the heel-to-toe axis: only ankle and toe are tracked",
        "left_wrist_roll_joint": "hand twist about the forearm: only wrist and hand are tracked",
        "right_wrist_roll_joint": "hand twist about the forearm: only wrist and hand are tracked",
    },
    "talos": {
        "leg_left_6_joint": "foot twist about the heel-to-toe axis: only ankle and toe are tracked",
        "leg_right_6_joint": "foot twist about the heel-to-toe axis: only ankle and toe are tracked",
        "arm_left_5_joint": "forearm twist: only wrist and hand points are tracked",
        "arm_right_5_joint": "forearm twist: only wrist and hand points are tracked",
        "gripper_left_joint": "no finger data in any source",
        "gripper_right_joint": "no finger data in any source",
        "head_2_joint": "head yaw: only neck and head points are tracked (a swing, no twist)",
    },
}

#: Ranges (substring of the joint name -> [rad]) of the random round-trip trajectories, and why.
CONDITIONS = {
    "g1": {
        # the upper arm's / thigh's twist (shoulder yaw, hip yaw) is only seen through the elbow's /
        # knee's bend: it needs a clear bend (> 25 deg, the Skeleton's BEND_FULL)
        "elbow": (-1.0, 0.9),  # straight is 1.426 (G1's elbow is bent 90 deg at zero)
        "knee": (0.5, 2.0),
        # away from the pitch-roll-yaw singularity (roll +-106 deg, the arm 16 deg above horizontal)
        "left_shoulder_roll": (-0.5, 1.2),
        "right_shoulder_roll": (-1.2, 0.5),
        # away from the hip's roll +-90 deg singularity and the wrist's virtual-axis one (yaw +-90 deg)
        "left_hip_roll": (-0.4, 0.6),
        "right_hip_roll": (-0.6, 0.4),
        "wrist_yaw": (-1.2, 1.2),
        # anatomical ranges (a bend turned more than 90 deg from the Skeleton's reference is folded
        # onto it, see `fold_margin`; these keep most frames usable)
        "hip_yaw": (-0.6, 0.6),
        "hip_pitch": (-1.6, 0.4),
        "shoulder_yaw": (-0.6, 0.6),
        "shoulder_pitch": (-1.5, 0.5),
    },
    "talos": {
        "arm_left_4": (-2.2, -0.5),  # elbow bent > 25 deg (straight is 0)
        "arm_right_4": (-2.2, -0.5),
        "leg_left_4": (0.5, 2.0),
        "leg_right_4": (0.5, 2.0),
        # arm_1 and arm_3 turn about the same axis when arm_2 = 0 (arm hanging): keep > 17 deg
        "arm_left_2": (0.3, 2.5),
        "arm_right_2": (-2.5, -0.3),
        "arm_left_3": (-0.9, 0.9),
        "arm_right_3": (-0.9, 0.9),
        "leg_left_1": (-0.3, 0.9),
        "leg_right_1": (-0.9, 0.3),
    },
}
ROUND_TRIP_TOL = 1e-3  # [rad]


@pytest.fixture(scope="module")
def retargeters(g1: RobotModel, talos: RobotModel) -> dict[str, Retargeter]:
    return {"g1": Retargeter(g1), "talos": Retargeter(talos)}


@pytest.fixture(scope="module")
def raw_retargeters(g1: RobotModel, talos: RobotModel) -> dict[str, Retargeter]:
    return {"g1": Retargeter(g1, filter="none"), "talos": Retargeter(talos, filter="none")}


# --------------------------------------------------------------------------- shared recordings
@pytest.mark.parametrize("robot_name", ["g1", "talos"])
@pytest.mark.parametrize("name", FILES)
def test_shared_files_retarget_within_limits(
    name: str, robot_name: str, retargeters: dict[str, Retargeter], caplog: pytest.LogCaptureFixture
) -> None:
    sk = load_shared(name)
    r = retargeters[robot_name]
    with caplog.at_level(logging.ERROR):
        res = r.retarget(sk)
    assert res.theta.shape == (sk.n_frames, r.robot.nj)
    assert np.all(np.isfinite(res.theta))
    assert np.all(res.theta >= r.lower - 1e-12) and np.all(res.theta <= r.upper + 1e-12)
    assert np.all(res.theta_raw >= r.lower - 1e-12) and np.all(res.theta_raw <= r.upper + 1e-12)
    assert set(res.clamped_counts) == set(r.joint_names)
    assert all(0 <= v <= sk.n_frames for v in res.clamped_counts.values())
    # unobserved joints hold the nominal pose
    np.testing.assert_array_equal(
        res.theta[:, ~res.observed_mask], np.broadcast_to(r.nominal, res.theta.shape)[:, ~res.observed_mask]
    )
    assert res.p_world_pelvis is not None and res.p_world_pelvis.shape == (sk.n_frames, 3)
    assert 0.3 < res.calibration.leg_scale < 1.5


def test_excluded_joints_match_the_configs(retargeters: dict[str, Retargeter]) -> None:
    for name, r in retargeters.items():
        unobserved = {j for j, o in zip(r.joint_names, r.observed_mask, strict=True) if not o}
        assert unobserved == set(EXCLUDED[name]), name


def test_neutral_pose_maps_to_upright_robot(raw_retargeters: dict[str, Retargeter]) -> None:
    """The human neutral pose gives the robot's neutral: legs and torso straight; G1's elbows (bent 90
    deg at its zero pose) straight, i.e. about 1.43 rad."""
    for name, r in raw_retargeters.items():
        th = r.retarget(neutral_pose(), calibration=r.neutral_calibration()).theta[0]
        legs = r.robot.indices(r.robot.config.lower_body)
        assert np.abs(th[legs] - r.nominal[legs] * ~r.observed_mask[legs]).max() < 0.02, name
    g1 = raw_retargeters["g1"]
    th = g1.retarget(neutral_pose(), calibration=g1.neutral_calibration()).theta[0]
    assert th[g1.robot.joint_index["left_elbow_joint"]] == pytest.approx(1.426, abs=0.01)


# --------------------------------------------------------------------------- round trip
def _trajectory(r: Retargeter, rng: np.random.Generator, times: np.ndarray) -> np.ndarray:
    """Smooth random in-limit trajectories (T, nj) of the observed joints (unobserved: nominal)."""
    th = np.tile(r.nominal, (times.size, 1))
    conditions = CONDITIONS[r.robot.config.name]
    for i, name in enumerate(r.joint_names):
        if not r.observed_mask[i]:
            continue
        lo, hi = r.lower[i], r.upper[i]
        lo, hi = lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo)
        for key, (a, b) in conditions.items():
            if key in name:
                lo, hi = max(lo, a), min(hi, b)
        s = sum(
            np.sin(2 * np.pi * rng.uniform(0.1, 0.6) * times + rng.uniform(0, 2 * np.pi)) for _ in range(3)
        )
        th[:, i] = lo + (hi - lo) * (s / 3 + 1) / 2
    return th


def _fk_skeleton(
    r: Retargeter, theta: np.ndarray, times: np.ndarray, mode: str, tilt: float = 0.4
) -> Skeleton:
    """Human joints at the robot's points, from pinocchio FK (see the module doc); the base turns slowly."""
    model = r.robot.model
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    links = set(r.part_links.values())
    w0 = {k: data.oMi[k].rotation.copy() for k in links}
    o0 = {k: data.oMi[k].translation.copy() for k in links}
    zp = r.zero_points
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    pos = np.zeros((times.size, len(JOINTS), 3))
    for k, t in enumerate(times):
        q = pin.neutral(model)
        q[2] = 1.0
        q[3:7] = pin.Quaternion(pin.exp3(axis * tilt * np.sin(0.3 * t))).coeffs()
        q[7:] = theta[k]
        pin.forwardKinematics(model, data, q)
        p = {"pelvis": data.oMi[1].translation + data.oMi[1].rotation @ zp["pelvis"]}
        for j in JOINTS[1:]:
            parent, part = BONES[j]
            link = r.part_links[part]
            rot = data.oMi[link].rotation @ w0[link].T
            if mode == "chain":
                p[j] = p[parent] + rot @ (zp[j] - zp[parent])
            else:
                p[j] = data.oMi[link].translation + rot @ (zp[j] - o0[link])
        pos[k] = [p[j] for j in JOINTS]
    return Skeleton(JOINTS, pos, times, source=f"fk-{mode}")


def _swing_x(a: np.ndarray, b: np.ndarray, x: np.ndarray) -> np.ndarray:
    """x turned by the smallest rotation taking unit a onto unit b (all (T, 3))."""
    k = np.cross(a, b)
    c = np.sum(a * b, -1, keepdims=True)
    kx = np.cross(k, x)
    return x + kx + np.cross(k, kx) / (1.0 + c)


def fold_margin(sk: Skeleton) -> np.ndarray:
    """Per frame, the least cosine (over arms and legs) between the limb's bend direction and the
    Skeleton's reference x axis (see wbc.mocap.skeleton).  A negative value means the bend is folded
    onto the reference half-plane (a hinge bend and its hyper-extension look the same from positions),
    so the upper-arm / thigh twist read from positions is not the robot's."""

    def unit(v: np.ndarray) -> np.ndarray:
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    torso, pelvis = sk.part("torso"), sk.part("pelvis")
    out = []
    for side, sgn in (("left", -1.0), ("right", 1.0)):
        z = unit(sk.joint(f"{side}_shoulder") - sk.joint(f"{side}_elbow"))
        ref = _swing_x(sgn * torso[:, :, 1], z, torso[:, :, 0])
        bend = sk.joint(f"{side}_wrist") - sk.joint(f"{side}_elbow")
        for zz, rr, bb in ((z, ref, bend),):
            rr = unit(rr - np.sum(rr * zz, -1, keepdims=True) * zz)
            bb = unit(bb - np.sum(bb * zz, -1, keepdims=True) * zz)
            out.append(np.sum(rr * bb, -1))
        z = unit(sk.joint(f"{side}_hip") - sk.joint(f"{side}_knee"))
        ref = _swing_x(pelvis[:, :, 2], z, pelvis[:, :, 0])
        ref = unit(ref - np.sum(ref * z, -1, keepdims=True) * z)
        bend = -(sk.joint(f"{side}_ankle") - sk.joint(f"{side}_knee"))
        bend = unit(bend - np.sum(bend * z, -1, keepdims=True) * z)
        out.append(np.sum(ref * bend, -1))
    return np.min(np.stack(out), axis=0)


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
def test_round_trip_through_robot_fk(robot_name: str, raw_retargeters: dict[str, Retargeter]) -> None:
    r = raw_retargeters[robot_name]
    times = np.arange(300) / 50.0
    theta = _trajectory(r, np.random.default_rng(7), times)
    sk = _fk_skeleton(r, theta, times, "chain")
    usable = fold_margin(sk) > 0.02
    assert usable.mean() > 0.6  # the conditions keep most frames
    res = r.retarget(sk, calibration=r.neutral_calibration())
    err = np.abs(res.theta - theta)[usable]
    obs = res.observed_mask
    worst = {n: float(e) for n, e, o in zip(r.joint_names, err.max(axis=0), obs, strict=True) if o}
    assert max(worst.values()) < ROUND_TRIP_TOL, worst
    np.testing.assert_array_equal(res.theta[:, ~obs], theta[:, ~obs])  # excluded joints: nominal
    assert sum(res.clamped_counts.values()) == 0


def test_round_trip_raw_link_points_talos_legs(raw_retargeters: dict[str, Retargeter]) -> None:
    """Joints fixed in TALOS's links (raw FK positions): exact for the legs, whose axes meet."""
    r = raw_retargeters["talos"]
    times = np.arange(200) / 50.0
    theta = _trajectory(r, np.random.default_rng(3), times)
    sk = _fk_skeleton(r, theta, times, "links")
    usable = fold_margin(sk) > 0.02
    res = r.retarget(sk, calibration=r.neutral_calibration())
    legs = r.robot.indices(r.robot.config.lower_body)
    legs = legs[res.observed_mask[legs]]
    assert np.abs(res.theta - theta)[usable][:, legs].max() < ROUND_TRIP_TOL


def test_part_orientations_round_trip_is_exact(raw_retargeters: dict[str, Retargeter]) -> None:
    """Robot link rotations turned into part frames (P = W_link(θ) W_link(0)ᵀ P0): every observed
    joint comes back, also with straight limbs (no position-derived twist involved)."""
    for name, r in raw_retargeters.items():
        times = np.arange(100) / 50.0
        theta = _trajectory(r, np.random.default_rng(11), times)
        model = r.robot.model
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        w0 = {k: data.oMi[k].rotation.copy() for k in set(r.part_links.values())}
        parts = np.zeros((times.size, len(PARTS), 3, 3))
        for k in range(times.size):
            q = pin.neutral(model)
            q[7:] = theta[k]
            pin.forwardKinematics(model, data, q)
            for i, p in enumerate(PARTS):
                link = r.part_links[p]
                parts[k, i] = data.oMi[link].rotation @ w0[link].T @ r.zero_parts[i]
        res = r.retarget_orientations(times, parts, calibration=r.neutral_calibration())
        assert np.abs(res.theta - theta)[:, res.observed_mask].max() < 1e-9, name


# --------------------------------------------------------------------------- bad input
def _config_copy(tmp_path: Path, robot: str, old: str, new: str) -> Path:
    src = load_config(robot).source
    text = src.read_text()
    assert old in text
    path = tmp_path / f"{robot}_edited.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_unknown_joint_in_config_names_it_and_the_file(tmp_path: Path) -> None:
    path = _config_copy(tmp_path, "g1", 'joints = ["left_knee_joint"]', 'joints = ["left_knee_jiont"]')
    with pytest.raises(ConfigError) as err:
        Retargeter(RobotModel(load_config(path)))
    msg = str(err.value)
    assert "left_knee_jiont" in msg and str(path) in msg and "left_knee_joint" in msg  # valid choices listed


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ('child = "left_lower_leg"', 'child = "left_shin"', ["left_shin", "valid parts"]),
        ('axes = ["y"]', 'axes = ["z"]', ["turns about its y axis", "'z'"]),
        (
            'left_toe = { from = "left_ankle"',
            'left_tow = { from = "left_ankle"',
            ["left_tow", "unknown human joints"],
        ),
        ('fixed = ["left_ankle_roll_joint", ', 'fixed = ["left_hip_roll_joint", ', ["lead or trail"]),
        (
            '"waist_roll_joint", "waist_pitch_joint"]\naxes',
            '"waist_pitch_joint", "waist_roll_joint"]\naxes',
            ["successive"],
        ),
    ],
)
def test_bad_retarget_config(tmp_path: Path, old: str, new: str, words: list[str]) -> None:
    path = _config_copy(tmp_path, "g1", old, new)
    with pytest.raises(ConfigError) as err:
        Retargeter(RobotModel(load_config(path)))
    for w in words + [str(path)]:
        assert w in str(err.value)


def test_missing_retarget_section(tmp_path: Path) -> None:
    text = load_config("g1").source.read_text()
    path = tmp_path / "bare.toml"
    path.write_text(text[: text.index("[retarget]")])
    with pytest.raises(ConfigError, match=r"bare.toml: no \[retarget\] section"):
        Retargeter(RobotModel(load_config(path)))


def test_nan_orientation_names_the_frame(raw_retargeters: dict[str, Retargeter]) -> None:
    r = raw_retargeters["g1"]
    sk = default_motion(seconds=2.0)
    parts = sk.part_orientations.copy()
    parts[7, PARTS.index("left_hand"), 0, 1] = np.nan
    with pytest.raises(RetargetError, match=r"frame 7 .*left_hand"):
        r.retarget_orientations(sk.times, parts, source="clip.bvh")
    r.reset()
    with pytest.raises(RetargetError, match="non-finite"):
        r.step(0.0, parts[7])
    with pytest.raises(RetargetError, match=r"\(15, 3, 3\)"):
        r.step(0.0, parts[7, :3])
    r.step(0.0, parts[0])
    with pytest.raises(RetargetError, match="does not increase"):
        r.step(0.0, parts[1])


def test_bad_filter_and_reference_arguments(g1: RobotModel, raw_retargeters: dict[str, Retargeter]) -> None:
    with pytest.raises(ConfigError, match="valid filters: one_euro, lowpass, none"):
        Retargeter(g1, filter="kalman")
    with pytest.raises(ConfigError, match="min_cutoff"):
        Retargeter(g1, filter="one_euro", filter_params={"cutoff": 3.0})
    sk = default_motion(seconds=2.0)
    res = raw_retargeters["g1"].retarget(sk)
    other = infer_support(default_motion(seconds=3.0))
    with pytest.raises(RetargetError, match="support phases"):
        make_reference(res, other)
    with pytest.raises(MocapFormatError):
        default_motion(seconds=0.5)


# --------------------------------------------------------------------------- live vs batch, causality
@pytest.mark.parametrize("kind", ["one_euro", "lowpass"])
def test_step_equals_batch_and_is_causal(g1: RobotModel, kind: str) -> None:
    sk = load_shared("walk1_subject1.bvh")
    r = Retargeter(g1, filter=kind)
    cal = r.calibrate(sk)
    batch = r.retarget(sk, calibration=cal)
    r.reset(calibration=cal)
    live = np.stack([r.step(t, p) for t, p in zip(sk.times, sk.part_orientations, strict=True)])
    np.testing.assert_allclose(live, batch.theta, atol=1e-10, rtol=0)
    assert r.live_clamped_counts == batch.clamped_counts
    head = r.retarget(sk.select(slice(0, 40)), calibration=cal)  # no look-ahead
    np.testing.assert_allclose(head.theta, batch.theta[:40], atol=1e-12, rtol=0)
    chunked = r.retarget(sk, calibration=cal, chunk_frames=17)  # chunks carry the state
    np.testing.assert_allclose(chunked.theta, batch.theta, atol=1e-10, rtol=0)
    # the filter smooths: less high-frequency energy than the raw angles
    obs = batch.observed_mask
    assert (
        np.abs(np.diff(batch.theta[:, obs], 2, axis=0)).sum()
        < np.abs(np.diff(batch.theta_raw[:, obs], 2, axis=0)).sum()
    )


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
@pytest.mark.parametrize("name", FILES)
def test_one_frame_step_equals_batch_on_shared_clips(
    name: str, robot_name: str, retargeters: dict[str, Retargeter]
) -> None:
    """`step`'s scalar path (one-frame part frames in, as the live worker does) equals the batch on real
    BVH and Kinect frames, clamp counts included."""
    sk = load_shared(name)
    r = retargeters[robot_name]
    cal = r.calibrate(sk)
    batch = r.retarget(sk, calibration=cal)
    r.reset(calibration=cal)
    live = np.stack(
        [
            r.step(t, part_orientations_frame(p, sk.joint_names))
            for t, p in zip(sk.times, sk.joint_positions, strict=True)
        ]
    )
    np.testing.assert_allclose(live, batch.theta, atol=1e-12, rtol=0)
    assert r.live_clamped_counts == batch.clamped_counts


@pytest.mark.parametrize("kw", [{"mirror": True, "filter": "lowpass"}, {"clamp": False, "filter": "none"}])
def test_one_frame_step_equals_batch_mirrored_and_unclamped(g1: RobotModel, kw: dict) -> None:
    sk = load_shared("Boxing_Toes.bvh")  # many clamped samples
    r = Retargeter(g1, **kw)
    cal = r.calibrate(sk)
    batch = r.retarget(sk, calibration=cal)
    assert sum(batch.clamped_counts.values()) > 100
    r.reset(calibration=cal)
    live = np.stack([r.step(t, p) for t, p in zip(sk.times, sk.part_orientations, strict=True)])
    np.testing.assert_allclose(live, batch.theta, atol=1e-12, rtol=0)
    assert r.live_clamped_counts == batch.clamped_counts


# --------------------------------------------------------------------------- mirroring, clamping
def _mirrored_positions(sk: Skeleton) -> Skeleton:
    def swap(n: str) -> str:
        return "right_" + n[5:] if n.startswith("left_") else "left_" + n[6:] if n.startswith("right_") else n

    idx = [sk.joint_names.index(swap(j)) for j in sk.joint_names]
    pos = sk.joint_positions[:, idx] * np.array([1.0, -1.0, 1.0])
    return Skeleton(sk.joint_names, pos, sk.times, source="mirrored")


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
def test_mirror_swaps_sides(robot_name: str, g1: RobotModel, talos: RobotModel) -> None:
    robot = {"g1": g1, "talos": talos}[robot_name]
    sk = default_motion(seconds=6.0)
    plain = Retargeter(robot, filter="none").retarget(sk)
    mirrored = Retargeter(robot, filter="none", mirror=True).retarget(sk)
    by_positions = Retargeter(robot, filter="none").retarget(_mirrored_positions(sk))
    np.testing.assert_allclose(mirrored.theta, by_positions.theta, atol=1e-9)
    # the waving right arm becomes the left arm
    j = robot.joint_index
    right, left = ("right_shoulder_roll_joint", "left_shoulder_roll_joint")
    if robot_name == "talos":
        right, left = ("arm_right_2_joint", "arm_left_2_joint")
    # (the URDFs are symmetric to about 0.1 mm)
    np.testing.assert_allclose(mirrored.theta[:, j[left]], -plain.theta[:, j[right]], atol=1e-3)
    assert np.ptp(mirrored.theta[:, j[left]]) > 1.0 > np.ptp(mirrored.theta[:, j[right]])


def test_clamping_counts_samples(g1: RobotModel) -> None:
    """The torso bent 45 deg forward over the pelvis: G1's waist pitch (limit 0.52 rad) is clamped."""
    sk = neutral_pose()
    pos = np.repeat(sk.joint_positions, 6, axis=0)
    spine = pos[0, JOINTS.index("spine")]
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    upper = [
        JOINTS.index(n)
        for n in JOINTS
        if n.split("_")[-1] in ("neck", "head", "shoulder", "elbow", "wrist", "hand")
    ]
    pos[:, upper] = (pos[:, upper] - spine) @ rot.T + spine
    bent = Skeleton(JOINTS, pos, np.arange(6) / 30.0, source="bent")
    res = Retargeter(g1, filter="none").retarget(bent)
    k = g1.joint_index["waist_pitch_joint"]
    assert res.clamped_counts["waist_pitch_joint"] == 6
    assert np.allclose(res.theta[:, k], g1.q_upper[k])
    assert res.clamped_counts["left_knee_joint"] == 0
    free = Retargeter(g1, filter="none", clamp=False).retarget(bent)
    assert free.theta[0, k] == pytest.approx(np.pi / 4, abs=0.02)


# --------------------------------------------------------------------------- the motion reference
def test_make_reference_rates_and_phases(raw_retargeters: dict[str, Retargeter], tmp_path: Path) -> None:
    sk = load_shared("walk1_subject1.bvh")
    res = Retargeter(raw_retargeters["g1"].robot).retarget(sk)
    support = infer_support(sk)
    assert len(support.segments()) > 2  # the walk has single supports
    ref = make_reference(res, support, rate=500.0)
    assert np.allclose(np.diff(ref.t), 1 / 500.0)
    assert ref.t[0] == sk.times[0] and ref.t[-1] <= sk.times[-1] + 1e-9
    # θ̇ consistent with finite differences of θ
    fd = np.gradient(ref.theta, ref.t, axis=0)
    scale = np.abs(ref.theta_dot).max()
    assert np.abs(fd[1:-1] - ref.theta_dot[1:-1]).max() < 0.02 * scale
    # phases: previous mocap sample
    k = np.searchsorted(sk.times, ref.t, side="right") - 1
    np.testing.assert_array_equal(ref.phase, support.phase[k])
    np.testing.assert_array_equal(ref.main_foot, support.support_foot[k])
    np.testing.assert_allclose(ref.theta_mocap, res.theta)
    robot = raw_retargeters["g1"]
    assert np.all(ref.theta >= robot.lower - 1e-9) and np.all(ref.theta <= robot.upper + 1e-9)
    # NPZ round trip with the documented keys
    ref.save(tmp_path / "ref.npz")
    with np.load(tmp_path / "ref.npz") as z:
        assert set(REFERENCE_KEYS) <= set(z.files)
    back = MotionReference.load(tmp_path / "ref.npz")
    np.testing.assert_array_equal(back.theta, ref.theta)
    assert back.joint_names == tuple(robot.joint_names) and back.rate == 500.0
    with pytest.raises(RetargetError, match="missing arrays"):
        np.savez(tmp_path / "bad.npz", time=ref.t)
        MotionReference.load(tmp_path / "bad.npz")


def test_reference_phases_on_double_support_motion(raw_retargeters: dict[str, Retargeter]) -> None:
    sk = default_motion(seconds=3.0)
    res = raw_retargeters["talos"].retarget(sk)
    support = SupportPhases(
        phase=np.full(sk.n_frames, DOUBLE, dtype=np.int8),
        support_foot=np.ones(sk.n_frames, dtype=np.int8),
        contact=np.ones((sk.n_frames, 2), dtype=bool),
        times=sk.times,
    )
    ref = make_reference(res, support, rate=300.0)
    assert ref.t.size == int(round(3.0 * 300)) + 1 and np.all(ref.phase == DOUBLE)
    # the interpolant passes through the mocap samples (every 10th control sample here)
    np.testing.assert_allclose(ref.theta[::10], res.theta, atol=1e-9)
    np.testing.assert_allclose(ref.t[::10], res.times, atol=1e-12)


def test_calibration_removes_flat_foot_pitch(raw_retargeters: dict[str, Retargeter]) -> None:
    """Real toe joints sit below the ankle: a flat human foot must still map to a flat robot foot.  The
    default motion with its toes turned 20 deg down gives the same angles once calibrated."""
    sk = default_motion(seconds=4.0)
    pos = sk.joint_positions.copy()
    c, s = np.cos(np.deg2rad(20)), np.sin(np.deg2rad(20))
    for side in ("left", "right"):
        a, t = JOINTS.index(f"{side}_ankle"), JOINTS.index(f"{side}_toe")
        d = pos[:, t] - pos[:, a]
        pos[:, t] = pos[:, a] + np.stack([c * d[:, 0], d[:, 1], -s * d[:, 0]], axis=-1)
    tilted = Skeleton(JOINTS, pos, sk.times, source="tilted toes")
    for r in raw_retargeters.values():
        cal = r.calibrate(tilted)
        np.testing.assert_allclose(cal.foot_pitch, np.deg2rad(20), atol=1e-9)
        np.testing.assert_allclose(r.retarget(tilted, calibration=cal).theta, r.retarget(sk).theta, atol=1e-9)
        ankle = r.robot.config.lower_body[4]  # ankle pitch
        i = r.robot.joint_index[ankle]
        uncal = r.retarget(tilted, calibration=Calibration()).theta[:, i]
        assert np.abs(uncal - r.retarget(sk).theta[:, i]).min() > 0.3  # uncalibrated: toes 20 deg down
    for name in ("131_01.bvh", "cmu-13_26.bvh", "walk1_subject1.bvh"):  # real toes: 10-35 deg below
        cal = raw_retargeters["g1"].calibrate(load_shared(name))
        assert np.all((np.deg2rad(8) < cal.foot_pitch) & (cal.foot_pitch < np.deg2rad(40))), name


# --------------------------------------------------------------------------- CLI
def test_cli_writes_npz_and_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from wbc.mocap import retarget_cli

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    retarget_cli.add_parser(sub)
    out = tmp_path / "sub" / "ref.npz"
    args = parser.parse_args(
        [
            "retarget",
            "--robot",
            "talos",
            "--motion",
            "default",
            "--out",
            str(out),
            "--rate",
            "250",
            "--plot",
            "--mirror",
        ]
    )
    assert args.func(args) == 0
    with np.load(out) as z:
        assert set(REFERENCE_KEYS) <= set(z.files)
        assert z["theta_K"].shape[1] == 32 and np.allclose(np.diff(z["time"]), 1 / 250)
    png = out.with_suffix(".png")
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out
    args = parser.parse_args(
        [
            "retarget",
            "--robot",
            "g1",
            "--motion",
            str(tmp_path / "nope.bvh"),
            "--out",
            str(tmp_path / "x.npz"),
        ]
    )
    with pytest.raises(MocapFormatError, match="nope.bvh"):
        args.func(args)
