"""Readers for Kinect-style joint-position text files: NTU RGB+D, UTKinect-Action3D, MSR Action3D.

All three store metres in the sensor's camera frame: Y up (roughly; the sensor may be pitched),
Z out of the sensor towards the person, X towards the sensor's left (the subject's right when the
subject faces the camera).  This is right-handed; the readers map it to Z up with
``(x, y, z)_world = (-z, -x, y)_camera`` (a proper rotation: facing the camera = facing +X), then
level the frame with the median body axis (corrects the sensor pitch/roll, ``meta["world"]["tilt_deg"]``),
yaw it so the subject initially faces +X, and put the floor at the 5th percentile of the per-frame
lowest foot joint (the camera height is unknown).  Kinect foot joints (``FootLeft``) map to
``left_toe``.  Joint confidence: NTU/UTKinect tracking state 2 -> 1.0, 1 (inferred) -> 0.5,
0 -> 0.0; MSR's own confidence column.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wbc.errors import MocapFormatError
from wbc.mocap._text import parse_rows, read_text, warn
from wbc.mocap.skeleton import JOINTS, Skeleton, normalize_world

#: camera (x, y, z) -> world: world = CAMERA_TO_WORLD @ camera
CAMERA_TO_WORLD = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

KINECT_V2_JOINTS: tuple[str, ...] = (
    "SpineBase", "SpineMid", "Neck", "Head",
    "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
    "ShoulderRight", "ElbowRight", "WristRight", "HandRight",
    "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
    "HipRight", "KneeRight", "AnkleRight", "FootRight",
    "SpineShoulder", "HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight",
)  # fmt: skip
KINECT_V1_JOINTS: tuple[str, ...] = (
    "HipCenter", "Spine", "ShoulderCenter", "Head",
    "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
    "ShoulderRight", "ElbowRight", "WristRight", "HandRight",
    "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
    "HipRight", "KneeRight", "AnkleRight", "FootRight",
)  # fmt: skip

#: canonical joint -> index in the Kinect v2 (NTU) joint order
NTU_MAP: dict[str, int] = {
    "pelvis": 0, "spine": 1, "neck": 20, "head": 3,
    "left_shoulder": 4, "left_elbow": 5, "left_wrist": 6, "left_hand": 7,
    "right_shoulder": 8, "right_elbow": 9, "right_wrist": 10, "right_hand": 11,
    "left_hip": 12, "left_knee": 13, "left_ankle": 14, "left_toe": 15,
    "right_hip": 16, "right_knee": 17, "right_ankle": 18, "right_toe": 19,
}  # fmt: skip
#: canonical joint -> index in the Kinect v1 (UTKinect) order, which is the canonical order
UTK_MAP: dict[str, int] = {name: i for i, name in enumerate(JOINTS)}
#: canonical joint -> 0-based index in the MSR Action3D order (README numbers are 1-based)
MSR_MAP: dict[str, int] = {
    "pelvis": 6, "spine": 3, "neck": 2, "head": 19,
    "left_shoulder": 0, "left_elbow": 7, "left_wrist": 9, "left_hand": 11,
    "right_shoulder": 1, "right_elbow": 8, "right_wrist": 10, "right_hand": 12,
    "left_hip": 4, "left_knee": 13, "left_ankle": 15, "left_toe": 17,
    "right_hip": 5, "right_knee": 14, "right_ankle": 16, "right_toe": 18,
}  # fmt: skip

_TRACKING_CONF = np.array([0.0, 0.5, 1.0])


def _to_world(cam: np.ndarray, times: np.ndarray, valid: np.ndarray, level: bool) -> tuple[np.ndarray, dict]:
    pos = cam @ CAMERA_TO_WORLD.T
    return normalize_world(pos, JOINTS, times, valid=valid, level=level, floor="auto")


def _fill_invalid(pos: np.ndarray, times: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linearly interpolate (hold at the ends) frames that are not valid; pos (T, J, 3)."""
    if valid.all():
        return pos
    good = np.flatnonzero(valid)
    flat = pos.reshape(pos.shape[0], -1)
    for c in range(flat.shape[1]):
        flat[:, c] = np.interp(times, times[good], flat[good, c])
    return flat.reshape(pos.shape)


def _rows(text: str) -> list[tuple[int, str]]:
    return [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip()]


# --------------------------------------------------------------------------- NTU RGB+D
def load_ntu(
    path: str | Path,
    scale: float | None = None,
    *,
    rate: float = 30.0,
    body: str | None = None,
    level: bool = True,
) -> Skeleton:
    """Read an NTU RGB+D ``.skeleton`` file (Kinect v2, 25 joints, any number of bodies per frame).

    The main body is the body ID present in the most frames (ties: most tracked joints, then first
    seen), or `body` (an ID string).  Frames without it are marked invalid and interpolated.
    `rate` Hz gives the times (frame k at k / rate).  `scale` multiplies the metres (default 1).
    """
    p = Path(path)
    name = p.name
    rows = _rows(read_text(p))
    cur = 0

    def take(what: str) -> tuple[int, list[str]]:
        nonlocal cur
        if cur >= len(rows):
            last = rows[-1][0] if rows else 1
            raise MocapFormatError(f"{name}: line {last}: truncated file: it ends where {what} was expected")
        ln, s = rows[cur]
        cur += 1
        return ln, s.split()

    def int_field(ln: int, toks: list[str], what: str, lo: int, hi: int) -> int:
        if len(toks) != 1:
            raise MocapFormatError(f"{name}: line {ln}: expected 1 value ({what}), got {len(toks)} values")
        try:
            v = int(toks[0])
        except ValueError:
            raise MocapFormatError(f"{name}: line {ln}: {what} {toks[0]!r} is not an integer") from None
        if not lo <= v <= hi:
            raise MocapFormatError(f"{name}: line {ln}: {what} {v} outside {lo}..{hi}")
        return v

    ln, toks = take("the frame count")
    n_claimed = int_field(ln, toks, "frame count", 1, 10**12)
    joint_lines: list[str] = []
    joint_lnos: list[int] = []
    entries: list[tuple[int, str, int]] = []  # (frame, body id, first joint-line index)
    frame = 0
    while frame < n_claimed:
        if cur >= len(rows):
            raise MocapFormatError(
                f"{name}: line {rows[-1][0]}: truncated file: header (line 1) claims {n_claimed} frames, "
                f"the file ends after {frame} complete frames"
            )
        ln, toks = take(f"the body count of frame {frame}")
        n_bodies = int_field(ln, toks, f"body count of frame {frame}", 0, 64)
        for b in range(n_bodies):
            ln, toks = take(f"body {b} of frame {frame}")
            if len(toks) != 10:
                raise MocapFormatError(
                    f"{name}: line {ln}: got {len(toks)} values, expected 10 (body info of frame {frame})"
                )
            body_id = toks[0]
            ln, toks = take(f"the joint count of frame {frame}")
            n_joints = int_field(ln, toks, f"joint count of frame {frame}", 0, 1000)
            if n_joints != 25:
                raise MocapFormatError(
                    f"{name}: line {ln}: frame {frame} body {body_id} has {n_joints} joints, expected 25 (Kinect v2)"
                )
            if cur + 25 > len(rows):
                raise MocapFormatError(
                    f"{name}: line {rows[-1][0]}: truncated file inside the joints of frame {frame}"
                )
            entries.append((frame, body_id, len(joint_lines)))
            for ln_j, s in rows[cur : cur + 25]:
                joint_lines.append(s)
                joint_lnos.append(ln_j)
            cur += 25
        frame += 1
    if cur < len(rows):
        warn(
            f"{name}: {len(rows) - cur} extra line(s) after the {n_claimed} frames, from line {rows[cur][0]}; ignored"
        )
    if not entries:
        raise MocapFormatError(f"{name}: no body in any of the {n_claimed} frames")
    vals = parse_rows(
        name, joint_lines, joint_lnos, 12, "x y z depthX depthY colorX colorY qw qx qy qz state"
    )

    ids = [e[1] for e in entries]
    uniq = list(dict.fromkeys(ids))
    if body is not None:
        if body not in uniq:
            raise MocapFormatError(f"{name}: body {body!r} not in the file; bodies: {uniq}")
        main = body
    else:
        frames_per = {u: len({e[0] for e in entries if e[1] == u}) for u in uniq}
        tracked = {u: 0 for u in uniq}
        for e in entries:
            tracked[e[1]] += int(np.sum(vals[e[2] : e[2] + 25, 11] == 2))
        main = max(uniq, key=lambda u: (frames_per[u], tracked[u], -uniq.index(u)))
    t = n_claimed
    cam = np.zeros((t, 25, 3))
    state = np.zeros((t, 25))
    valid = np.zeros(t, dtype=bool)
    for fr, bid, k in entries:
        if bid != main or valid[fr]:
            continue
        block = vals[k : k + 25]
        if not np.any(block[:, :3]):
            continue
        cam[fr] = block[:, :3]
        state[fr] = block[:, 11]
        valid[fr] = True
    if not valid.any():
        raise MocapFormatError(f"{name}: body {main} has no frame with joint positions")
    times = np.arange(t) / float(rate)
    sel = [NTU_MAP[j] for j in JOINTS]
    cam = _fill_invalid(cam[:, sel], times, valid)
    if scale is not None:
        cam = cam * float(scale)
    conf = _TRACKING_CONF[np.clip(state[:, sel], 0, 2).astype(int)]
    conf[~valid] = 0.0
    world, info = _to_world(cam, times, valid, level)
    meta = {
        "format": "ntu",
        "rate": float(rate),
        "frames_in_header": n_claimed,
        "bodies": uniq,
        "main_body": main,
        "invalid_frames": int((~valid).sum()),
        "world": info,
    }
    return Skeleton(JOINTS, world, times, source=name, valid=valid, confidence=conf, meta=meta)


# --------------------------------------------------------------------------- UTKinect-Action3D
def load_utkinect(
    path: str | Path, scale: float | None = None, *, frame_rate: float = 30.0, level: bool = True
) -> Skeleton:
    """Read a UTKinect-Action3D ``joints_*.txt`` file (rows: frame number + 20 x (x y z), metres).

    Time is frame_number / `frame_rate` (rows are irregular, about 8 Hz).  Rows are sorted by frame
    number (stable); of rows that repeat a frame number the **last** is kept and the others are
    counted in ``meta["repeated_rows_dropped"]`` (15 in joints_s01_e01.txt: 560 rows -> 545 frames).
    """
    p = Path(path)
    name = p.name
    rows = _rows(read_text(p))
    data = parse_rows(name, [r[1] for r in rows], [r[0] for r in rows], 61, "frame number + 20 joints x 3")
    fn = data[:, 0]
    if np.any(np.abs(fn - np.round(fn)) > 1e-9) or np.any(fn < 0):
        k = int(np.flatnonzero((np.abs(fn - np.round(fn)) > 1e-9) | (fn < 0))[0])
        raise MocapFormatError(
            f"{name}: line {rows[k][0]}: frame number {fn[k]} is not a non-negative integer"
        )
    order = np.argsort(fn, kind="stable")
    reordered = bool(np.any(order != np.arange(fn.size)))
    data = data[order]
    fn = data[:, 0]
    keep = np.append(fn[1:] != fn[:-1], True)  # last row of each run of equal frame numbers
    dropped = int((~keep).sum())
    data = data[keep]
    if dropped:
        warn(f"{name}: {dropped} row(s) repeat a frame number; kept the last of each")
    times = data[:, 0] / float(frame_rate)
    cam = data[:, 1:].reshape(-1, 20, 3)
    if scale is not None:
        cam = cam * float(scale)
    valid = np.ones(times.size, dtype=bool)
    world, info = _to_world(cam, times, valid, level)
    meta = {
        "format": "utkinect",
        "frame_clock_hz": float(frame_rate),
        "rows_in_file": len(rows),
        "repeated_rows_dropped": dropped,
        "rows_reordered": reordered,
        "first_frame_number": int(data[0, 0]),
        "last_frame_number": int(data[-1, 0]),
        "world": info,
    }
    return Skeleton(JOINTS, world, times, source=name, valid=valid, meta=meta)


# --------------------------------------------------------------------------- MSR Action3D
def load_msr(
    path: str | Path, scale: float | None = None, *, rate: float = 15.0, level: bool = True
) -> Skeleton:
    """Read an MSR Action3D ``*_skeleton3D.txt`` file: 20 lines of ``x y z confidence`` per frame.

    Frame k is at k / `rate` s (15 fps nominal).  The line count must be a multiple of 20.
    """
    p = Path(path)
    name = p.name
    rows = _rows(read_text(p))
    data = parse_rows(name, [r[1] for r in rows], [r[0] for r in rows], 4, "x y z confidence")
    if data.shape[0] % 20:
        complete = data.shape[0] // 20
        raise MocapFormatError(
            f"{name}: line {rows[-1][0]}: {data.shape[0]} joint lines is not a multiple of 20 "
            f"(20 joints per frame; the last complete frame {complete - 1} ends at line "
            f"{rows[complete * 20 - 1][0] if complete else 0}); the file looks truncated"
        )
    frames = data.reshape(-1, 20, 4)
    sel = [MSR_MAP[j] for j in JOINTS]
    cam = frames[:, sel, :3]
    if scale is not None:
        cam = cam * float(scale)
    conf = np.clip(frames[:, sel, 3], 0.0, 1.0)
    times = np.arange(frames.shape[0]) / float(rate)
    valid = np.ones(times.size, dtype=bool)
    world, info = _to_world(cam, times, valid, level)
    meta = {"format": "msr", "rate": float(rate), "world": info}
    return Skeleton(JOINTS, world, times, source=name, valid=valid, confidence=conf, meta=meta)
