"""Motion-capture input: file readers, the Skeleton sequence type, live UDP source, support phases,
resampling to the control rate (retargeting is imported on first use).

    from wbc.mocap import load_motion, infer_support, resample
    sk = load_motion("131_01.bvh")            # Skeleton, world frame (Z up, facing +X), metres
    phases = infer_support(sk)                # per-frame DOUBLE / LEFT / RIGHT and the main foot
    ref = make_reference(Retargeter(RobotModel("g1")).retarget(sk), phases)  # θ_K, θ̇_K at 500 Hz
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from wbc.mocap._text import MocapWarning
from wbc.mocap.bvh import load_bvh
from wbc.mocap.default_motion import default_motion
from wbc.mocap.kinect import load_msr, load_ntu, load_utkinect
from wbc.mocap.readers import FORMATS, detect_format, load_motion, load_npz
from wbc.mocap.resample import Interpolator, Resampled, control_times, resample, resample_labels
from wbc.mocap.skeleton import (
    JOINTS,
    OPTIONAL_JOINTS,
    PART_ORIGIN,
    PARTS,
    REQUIRED_JOINTS,
    Skeleton,
    neutral_pose,
    normalize_world,
    part_orientations,
    part_orientations_frame,
)
from wbc.mocap.stream import DROP_REASONS, StreamFrame, UdpSkeletonSource, encode_frame, replay
from wbc.mocap.support import DOUBLE, LEFT, RIGHT, SupportPhases, infer_support

if TYPE_CHECKING:
    from wbc.mocap.retarget import Calibration, MotionReference, Retargeter, RetargetResult, make_reference

# retargeting (pinocchio, the controller's kinematics) on first use: reading and streaming a recording
# (`wbc stream-replay`) needs numpy only
_LAZY = ("Calibration", "MotionReference", "Retargeter", "RetargetResult", "make_reference")

__all__ = [
    "DOUBLE",
    "DROP_REASONS",
    "FORMATS",
    "JOINTS",
    "LEFT",
    "OPTIONAL_JOINTS",
    "PARTS",
    "PART_ORIGIN",
    "REQUIRED_JOINTS",
    "RIGHT",
    "Calibration",
    "Interpolator",
    "MocapWarning",
    "MotionReference",
    "Resampled",
    "RetargetResult",
    "Retargeter",
    "Skeleton",
    "StreamFrame",
    "SupportPhases",
    "UdpSkeletonSource",
    "control_times",
    "default_motion",
    "detect_format",
    "encode_frame",
    "infer_support",
    "load_bvh",
    "load_motion",
    "load_msr",
    "load_npz",
    "load_ntu",
    "load_utkinect",
    "make_reference",
    "neutral_pose",
    "normalize_world",
    "part_orientations",
    "part_orientations_frame",
    "replay",
    "resample",
    "resample_labels",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from wbc.mocap import retarget

        return getattr(retarget, name)
    raise AttributeError(f"module 'wbc.mocap' has no attribute {name!r}")
