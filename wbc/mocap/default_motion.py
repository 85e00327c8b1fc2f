"""The package's own default input: a human "waving while squatting" (the paper's Fig. 4 motion).

`default_motion` builds a Skeleton from a simple human kinematic model (1.75 m tall, bone lengths of
`wbc.mocap.neutral_pose`): the subject stands, squats slowly down and up twice (pelvis 0.17 m lower at
the bottom, hips moving back and the trunk leaning forward to keep the centre of mass over the feet;
the knees stay slightly bent, about 18 degrees, when standing), and
waves the right arm overhead meanwhile (upper arm raised about 125 degrees in a plane 35 degrees in front
of the frontal plane, forearm swinging +-25 degrees about a 60 degree elbow bend at 1 Hz); the left arm
swings slightly.  Both feet stay flat on the floor the whole time (double support), the toe joints at
ankle height.  Every trajectory is a smooth (C2) function of time, so any sample rate can be used.
"""

from __future__ import annotations

import numpy as np

from wbc.errors import MocapFormatError
from wbc.mocap.skeleton import JOINTS, Skeleton

# bone lengths [m] of a 1.75 m subject (as in wbc.mocap.neutral_pose)
THIGH = 0.42
SHANK = 0.42
UPPER_ARM = 0.30
FOREARM = 0.26
HAND = 0.08
ANKLE_HEIGHT = 0.08
FOOT = 0.14
HIP_HALF_WIDTH = 0.09
SHOULDER_HALF_WIDTH = 0.19
PELVIS_HEIGHT = 0.95
HIP_BELOW_PELVIS = 0.03
SPINE_ABOVE_PELVIS = 0.23
SHOULDER_ABOVE_SPINE = 0.25
NECK_ABOVE_SPINE = 0.27
HEAD_ABOVE_NECK = 0.17

SQUAT_DEPTH = 0.17  # [m] pelvis drop at the bottom of a squat
STAND_BEND = 0.01  # [m] pelvis below the straight-leg height when standing (knees bent ~18 deg)
WAVE_HZ = 1.0  # [Hz]


def _ramp(x: np.ndarray) -> np.ndarray:
    """C2 smooth step from 0 (x <= 0) to 1 (x >= 1)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def _window(t: np.ndarray, t0: float, t1: float, rise: float) -> np.ndarray:
    """Smooth 0 -> 1 over [t0, t0 + rise], 1 -> 0 over [t1 - rise, t1]."""
    return _ramp((t - t0) / rise) * _ramp((t1 - t) / rise)


def _rot_y(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _arm(
    shoulder: np.ndarray,
    torso: np.ndarray,
    side: float,
    elevation: np.ndarray,
    plane: np.ndarray,
    bend: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Elbow, wrist, hand (T, 3) for an upper arm raised by `elevation` [rad] from hanging, in the
    vertical plane turned `plane` [rad] forward from the frontal plane, the forearm bent by `bend` [rad]
    forward (arm hanging) to upward (arm raised).  side = +1 left, -1 right."""
    lateral = side * np.sin(elevation) * np.cos(plane)
    forward = np.sin(elevation) * np.sin(plane)
    down = -np.cos(elevation)
    u_local = np.stack([forward, lateral, down], axis=-1)  # shoulder -> elbow, torso frame
    u = np.einsum("tij,tj->ti", torso, u_local)
    # bend direction: forward for a hanging arm, turning to the torso's up direction as the arm rises,
    # made orthogonal to the upper arm (an elbow flexes the forearm forward / upward)
    ref = torso[:, :, 0] + 3.0 * (1.0 - np.cos(elevation))[:, None] * torso[:, :, 2]
    w = _unit(ref - np.sum(ref * u, -1, keepdims=True) * u)
    f = np.cos(bend)[:, None] * u + np.sin(bend)[:, None] * w
    elbow = shoulder + UPPER_ARM * u
    wrist = elbow + FOREARM * f
    hand = wrist + HAND * f
    return elbow, wrist, hand


def _knee(hip: np.ndarray, ankle: np.ndarray) -> np.ndarray:
    """Knee (T, 3) of a two-bone leg from hip to ankle, bending forward (+x) in the leg's vertical plane."""
    d = hip - ankle
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    if np.any(dist > THIGH + SHANK) or np.any(dist < abs(THIGH - SHANK) + 1e-6):
        raise MocapFormatError("default_motion: hip out of reach of the ankle (squat too deep)")
    along = (SHANK**2 - THIGH**2 + dist**2) / (2.0 * dist)
    height = np.sqrt(np.maximum(SHANK**2 - along**2, 0.0))
    axis = d / dist
    fwd = np.array([1.0, 0.0, 0.0]) - axis[:, :1] * axis  # forward, orthogonal to the leg line
    fwd = _unit(fwd)
    return ankle + along * axis + height * fwd


def default_motion(seconds: float = 10.0, rate: float = 30.0) -> Skeleton:
    """Waving while squatting (see the module doc): a Skeleton of `seconds` [s] sampled at `rate` [Hz].

    Frames t = 0, 1/rate, ... up to `seconds`; world frame of `wbc.mocap.skeleton` (Z up, facing +X,
    pelvis starting at x = y = 0, floor z = 0).  `infer_support` finds double support throughout.
    """
    if not (np.isfinite(seconds) and seconds >= 2.0):
        raise MocapFormatError(f"default_motion: seconds must be at least 2 s, got {seconds}")
    if not (np.isfinite(rate) and 1.0 <= rate <= 10000.0):
        raise MocapFormatError(f"default_motion: rate must be in [1, 10000] Hz, got {rate}")
    n = int(np.floor(seconds * rate + 1e-9)) + 1
    t = np.arange(n) / rate
    dur = float(seconds)

    # squat: two slow cycles between 15 % and 85 % of the clip (raised-cosine depth profile)
    s0, s1 = 0.15 * dur, 0.85 * dur
    phase = np.clip((t - s0) / (s1 - s0), 0.0, 1.0)
    depth = SQUAT_DEPTH * 0.5 * (1.0 - np.cos(4.0 * np.pi * phase))  # [m], two dips
    frac = depth / SQUAT_DEPTH
    lean = 0.35 * frac  # [rad] trunk forward lean at the bottom
    pelvis_tilt = 0.15 * frac  # [rad] anterior pelvis tilt
    pelvis = np.stack([-0.55 * depth, np.zeros(n), PELVIS_HEIGHT - STAND_BEND - depth], axis=-1)
    r_pelvis = _rot_y(pelvis_tilt)
    r_torso = _rot_y(pelvis_tilt + lean)

    def at(base: np.ndarray, rot: np.ndarray, offset: tuple[float, float, float]) -> np.ndarray:
        return base + np.einsum("tij,j->ti", rot, np.array(offset))

    spine = at(pelvis, r_pelvis, (0.0, 0.0, SPINE_ABOVE_PELVIS))
    neck = at(spine, r_torso, (0.0, 0.0, NECK_ABOVE_SPINE))
    head = at(neck, _rot_y(pelvis_tilt + 0.7 * lean), (0.0, 0.0, HEAD_ABOVE_NECK))  # gaze stays level-ish
    pos: dict[str, np.ndarray] = {"pelvis": pelvis, "spine": spine, "neck": neck, "head": head}

    for side, sgn in (("left", 1.0), ("right", -1.0)):
        ankle = np.broadcast_to(np.array([0.0, sgn * HIP_HALF_WIDTH, ANKLE_HEIGHT]), (n, 3)).copy()
        hip = at(pelvis, r_pelvis, (0.0, sgn * HIP_HALF_WIDTH, -HIP_BELOW_PELVIS))
        pos[f"{side}_hip"] = hip
        pos[f"{side}_knee"] = _knee(hip, ankle)
        pos[f"{side}_ankle"] = ankle
        pos[f"{side}_toe"] = ankle + np.array([FOOT, 0.0, 0.0])
        pos[f"{side}_shoulder"] = at(spine, r_torso, (0.0, sgn * SHOULDER_HALF_WIDTH, SHOULDER_ABOVE_SPINE))

    # right arm: raise (10 % .. 20 %), wave, lower (85 % .. 95 %)
    up = _window(t, 0.08 * dur, 0.95 * dur, 0.12 * dur)
    wave = np.sin(2.0 * np.pi * WAVE_HZ * t) * _window(t, 0.2 * dur, 0.85 * dur, 0.05 * dur)
    elevation = np.deg2rad(8.0 + 117.0 * up)
    plane = np.deg2rad(10.0 + 25.0 * up)
    bend = np.deg2rad(12.0 + 48.0 * up + 25.0 * wave)
    e, w, h = _arm(pos["right_shoulder"], r_torso, -1.0, elevation, plane, bend)
    pos["right_elbow"], pos["right_wrist"], pos["right_hand"] = e, w, h
    # left arm: hangs, swings a little forward and back, slight elbow bend
    swing = np.sin(2.0 * np.pi * 0.25 * t)
    e, w, h = _arm(
        pos["left_shoulder"],
        r_torso,
        1.0,
        np.deg2rad(10.0 + 6.0 * swing * _window(t, 0.0, dur, 0.1 * dur) + 8.0 * frac),
        np.deg2rad(20.0 + 40.0 * swing),
        np.deg2rad(15.0 + 10.0 * frac),
    )
    pos["left_elbow"], pos["left_wrist"], pos["left_hand"] = e, w, h

    positions = np.stack([pos[j] for j in JOINTS], axis=1)
    return Skeleton(
        JOINTS,
        positions,
        t,
        source="default_motion (waving while squatting)",
        meta={"format": "synthetic", "rate": float(rate), "seconds": float(seconds)},
    )
