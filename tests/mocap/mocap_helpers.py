"""Mocap test helpers: the real recordings in ../shared/mocap (never copied) and a mini BVH writer."""

from __future__ import annotations

import os
import warnings
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from wbc.mocap import Skeleton, load_motion

MOCAP_DIR = Path(
    os.environ.get("WBC_MOCAP_DIR", Path(__file__).resolve().parents[2].parent / "shared" / "mocap")
)

FILES = (
    "131_01.bvh",
    "Boxing_Toes.bvh",
    "cmu-13_26.bvh",
    "walk1_subject1.bvh",
    "S002C001P003R001A003.skeleton",
    "joints_s01_e01.txt",
    "a01_s01_e01_skeleton3D.txt",
)


def mocap_path(name: str) -> Path:
    """Path of a shared recording; fails under CI (env CI set) if it is missing, skips otherwise."""
    path = MOCAP_DIR / name
    if not path.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"shared mocap file {path} is missing (CI is set, so this is an error)")
        pytest.skip(f"shared mocap file {path} not found (set WBC_MOCAP_DIR)")
    return path


@cache
def _load_cached(name: str) -> Skeleton:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_motion(MOCAP_DIR / name)


def load_shared(name: str) -> Skeleton:
    """Load a shared recording once per test session (warnings silenced; test them separately)."""
    mocap_path(name)
    return _load_cached(name)


# --------------------------------------------------------------------------- synthetic BVH
#: A small Biovision-style skeleton (cm, Y up, facing +Z): (name, parent, offset, channel spec).
MINI_JOINTS: list[tuple[str, str | None, tuple[float, float, float]]] = [
    ("Hips", None, (0.0, 0.0, 0.0)),
    ("Chest", "Hips", (0.0, 25.0, 0.0)),
    ("Neck", "Chest", (0.0, 30.0, 0.0)),
    ("Head", "Neck", (0.0, 10.0, 0.0)),
    ("LeftCollar", "Chest", (0.0, 28.0, 0.0)),
    ("LeftShoulder", "LeftCollar", (18.0, 0.0, 0.0)),
    ("LeftElbow", "LeftShoulder", (0.0, -30.0, 0.0)),
    ("LeftWrist", "LeftElbow", (0.0, -25.0, 0.0)),
    ("RightCollar", "Chest", (0.0, 28.0, 0.0)),
    ("RightShoulder", "RightCollar", (-18.0, 0.0, 0.0)),
    ("RightElbow", "RightShoulder", (0.0, -30.0, 0.0)),
    ("RightWrist", "RightElbow", (0.0, -25.0, 0.0)),
    ("LeftHip", "Hips", (9.0, -5.0, 0.0)),
    ("LeftKnee", "LeftHip", (0.0, -42.0, 0.0)),
    ("LeftAnkle", "LeftKnee", (0.0, -42.0, 0.0)),
    ("LeftToe", "LeftAnkle", (0.0, 0.0, 14.0)),
    ("RightHip", "Hips", (-9.0, -5.0, 0.0)),
    ("RightKnee", "RightHip", (0.0, -42.0, 0.0)),
    ("RightAnkle", "RightKnee", (0.0, -42.0, 0.0)),
    ("RightToe", "RightAnkle", (0.0, 0.0, 14.0)),
]
END_SITES = {"Head": (0.0, 16.0, 0.0), "LeftWrist": (0.0, -16.0, 0.0), "RightWrist": (0.0, -16.0, 0.0)}
ROOT_CHANNELS = "Xposition Yposition Zposition Zrotation Xrotation Yrotation"
JOINT_CHANNELS = "Zrotation Xrotation Yrotation"


def make_bvh(
    frames: int = 5,
    *,
    rename: dict[str, str] | None = None,
    root_channels: str = ROOT_CHANNELS,
    joint_channels: dict[str, str] | None = None,
    root_offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
    motion: np.ndarray | None = None,
    claimed_frames: int | None = None,
    frame_time: str = "0.01",
    newline: str = "\n",
    seed: int = 0,
    z_up: bool = False,
) -> str:
    """Text of a valid mini BVH; `motion` (frames, channels) overrides the random small motion.

    `z_up` writes every OFFSET as (z, x, y) of the Y-up skeleton (only meaningful with zero
    rotations; the root position columns of `motion` are left to the caller).
    """
    rename = rename or {}
    joint_channels = joint_channels or {}
    children: dict[str | None, list[str]] = {}
    for name, parent, _ in MINI_JOINTS:
        children.setdefault(parent, []).append(name)
    offsets = {n: o for n, _, o in MINI_JOINTS}
    lines: list[str] = ["HIERARCHY"]
    n_channels = 0

    def emit(name: str, depth: int) -> None:
        nonlocal n_channels
        ind = "\t" * depth
        kw = "ROOT" if depth == 0 else "JOINT"
        lines.append(f"{ind}{kw} {rename.get(name, name)}")
        lines.append(f"{ind}{{")
        off = root_offset if depth == 0 else offsets[name]
        if z_up:
            off = (off[2], off[0], off[1])
        lines.append(f"{ind}\tOFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        ch = root_channels if depth == 0 else joint_channels.get(name, JOINT_CHANNELS)
        lines.append(f"{ind}\tCHANNELS {len(ch.split())} {ch}")
        n_channels += len(ch.split())
        for c in children.get(name, []):
            emit(c, depth + 1)
        if name in END_SITES or not children.get(name):
            e = END_SITES.get(name, (0.0, 0.0, 5.0))
            if z_up:
                e = (e[2], e[0], e[1])
            lines.extend(
                [f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {e[0]} {e[1]} {e[2]}", f"{ind}\t}}"]
            )
        lines.append(f"{ind}}}")

    emit("Hips", 0)
    if motion is None:
        rng = np.random.default_rng(seed)
        motion = rng.normal(0.0, 3.0, size=(frames, n_channels))
        motion[:, :3] = [0.0, 95.0, 0.0]
        motion[:, 0] += np.arange(frames) * 1.0  # walk along +X slowly, facing +Z
    frames = motion.shape[0]
    lines += [
        "MOTION",
        f"Frames: {frames if claimed_frames is None else claimed_frames}",
        f"Frame Time: {frame_time}",
    ]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in motion]
    return newline.join(lines) + newline


def mini_channel_count() -> int:
    return 6 + 3 * (len(MINI_JOINTS) - 1)
