"""BVH reader: hierarchy parser, vectorised forward kinematics over all frames, canonical joint mapping.

Conventions handled:

* Any channel order per joint, any rotation order (``Zrotation Xrotation Yrotation`` means
  ``R = Rz @ Rx @ Ry``, degrees), mixed orders within one file, position channels on any joint.
* Position channels give the joint's translation in its parent frame and **replace** its OFFSET
  (for the root: the channels are the world position and the root OFFSET is not added; LAFAN1
  stores the first frame's position in the root OFFSET, adding it would double the distance).
* Units: `scale` (metres per file unit, or one of ``"m" "cm" "mm" "inch" "cmu"``) or detected from
  the rest skeleton size (pelvis-to-head plus hip-to-ankle bone lengths, about 1.4 m for an adult):
  the candidate unit that brings it closest to 1.4 m wins (CMU units are 1/0.45 inch = 0.056444 m).
* Axes: BVH is right-handed Y up; converted to Z up with ``(x, y, z)_world = (z, x, y)_bvh``
  (a proper rotation), then normalised to the Skeleton world frame (facing +X, pelvis at the
  origin; the file's ``Y = 0`` is kept as the floor).  ``up="auto"`` accepts Z-up files too.
* Naming: two families are recognised from the names themselves.  *Joint names* (Biovision,
  CMU 3ds Max, CMU ASF): ``LeftCollar`` is the clavicle and ``LeftShoulder`` the upper arm;
  ``LeftHip/LeftKnee/LeftAnkle``.  *Segment names* (CMU MotionBuilder, LAFAN1, Mixamo, 3ds Max
  Biped): ``LeftShoulder`` is the **clavicle**, ``LeftArm`` the upper arm, ``LeftForeArm``,
  ``LeftHand`` the wrist, ``LeftUpLeg/LeftLeg/LeftFoot``.  A file with an ``*Elbow`` joint uses joint
  names, a file with a ``*ForeArm``/``*LowerArm`` joint segment names.  Names are compared
  lower-case without ``_ - .`` spaces or ``namespace:`` prefixes.  ``pelvis`` is the common
  ancestor of the hips; ``spine`` the torso joint nearest 40 % of the way (by bone length) from
  the pelvis to the neck; ``head`` the midpoint of the Head joint and its end site (head centre),
  or 0.10 m along the head bone when the end site is missing/zero; ``*_hand`` the first joint or
  end site beyond the wrist that is not at the wrist, else 0.35 x the forearm length beyond it.
* Frame count: the ``Frames:`` header is trusted when the file has more complete motion lines
  (the extra ones are ignored, with a `MocapWarning`; Boxing_Toes has 3069 + 1).  Fewer lines than
  claimed raise `MocapFormatError` unless ``allow_truncated=True``; nothing is ever allocated for
  the claimed count.
* T-pose: a first frame whose rotation channels are all whole degrees, mostly zero, while the
  second frame's are not, is the synthetic T-pose of the cgspeed CMU releases (cmu-13_26).  With
  ``drop_tpose="auto"`` (default) it is dropped: ``meta["dropped_frames"] = [0]`` and the times of
  the remaining frames keep the file clock (they start at one frame time).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wbc.errors import MocapFormatError
from wbc.mocap._text import parse_rows, read_text, warn
from wbc.mocap.skeleton import JOINTS, OPTIONAL_JOINTS, Skeleton, normalize_world

UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}
#: Rest-skeleton size (pelvis to head joint + hip to ankle) the unit detection aims for, metres.
REFERENCE_SIZE_M = 1.4

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class BvhJoint:
    """One BVH joint: name, parent index (-1 = root), OFFSET (3,), channel names, first column."""

    name: str
    parent: int
    offset: np.ndarray
    channels: list[str]
    column: int
    line: int
    children: list[int] = field(default_factory=list)
    end_site: np.ndarray | None = None


@dataclass
class BvhData:
    """A parsed BVH file: joints in file (pre-)order, frame time (s) and raw channel values (T, C)."""

    name: str
    joints: list[BvhJoint]
    frame_time: float
    motion: np.ndarray
    frames_in_header: int
    motion_lines: int
    first_motion_line: int

    @property
    def n_channels(self) -> int:
        return sum(len(j.channels) for j in self.joints)


# --------------------------------------------------------------------------- hierarchy parser
class _Tokens:
    def __init__(self, name: str, lines: list[str], stop: int) -> None:
        self.name = name
        self.toks: list[tuple[str, int]] = []
        for ln in range(stop):
            for tok in lines[ln].split():
                self.toks.append((tok, ln + 1))
        self.i = 0
        self.last_line = stop

    def peek(self) -> str | None:
        return self.toks[self.i][0] if self.i < len(self.toks) else None

    def line(self) -> int:
        return self.toks[self.i][1] if self.i < len(self.toks) else self.last_line

    def next(self, context: str) -> str:
        if self.i >= len(self.toks):
            raise MocapFormatError(
                f"{self.name}: line {self.last_line}: truncated hierarchy: the file ends inside {context}"
            )
        tok = self.toks[self.i][0]
        self.i += 1
        return tok

    def expect(self, word: str, context: str) -> None:
        ln = self.line()
        tok = self.next(context)
        if tok.upper() != word.upper():
            raise MocapFormatError(f"{self.name}: line {ln}: expected {word!r} in {context}, got {tok!r}")

    def floats(self, n: int, context: str) -> np.ndarray:
        ln = self.line()
        vals = []
        for _ in range(n):
            tok = self.next(context)
            try:
                vals.append(float(tok))
            except ValueError:
                raise MocapFormatError(
                    f"{self.name}: line {ln}: expected {n} numbers in {context}, got {tok!r}"
                ) from None
        arr = np.array(vals)
        if not np.all(np.isfinite(arr)):
            raise MocapFormatError(f"{self.name}: line {ln}: non-finite value in {context}")
        return arr


_CHANNELS = {
    c.lower(): c for c in ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
}


def _parse_joint(tk: _Tokens, joints: list[BvhJoint], parent: int, column: int) -> int:
    ln = tk.line()
    name_tokens = []
    while tk.peek() is not None and tk.toks[tk.i][1] == ln and tk.peek() != "{":
        name_tokens.append(tk.next("joint name"))
    if not name_tokens:
        if tk.peek() is None:
            raise MocapFormatError(
                f"{tk.name}: line {tk.last_line}: truncated hierarchy: the file ends inside a JOINT line"
            )
        raise MocapFormatError(f"{tk.name}: line {ln}: joint without a name")
    name = " ".join(name_tokens)
    ctx = f"joint {name!r} (line {ln})"
    tk.expect("{", ctx)
    me = len(joints)
    joint = BvhJoint(name, parent, np.zeros(3), [], column, ln)
    joints.append(joint)
    if parent >= 0:
        joints[parent].children.append(me)
    seen_offset = False
    while True:
        ln2 = tk.line()
        tok = tk.next(ctx)
        up = tok.upper()
        if up == "OFFSET":
            joint.offset = tk.floats(3, f"OFFSET of {ctx}")
            seen_offset = True
        elif up == "CHANNELS":
            cnt_tok = tk.next(f"CHANNELS of {ctx}")
            try:
                cnt = int(cnt_tok)
            except ValueError:
                raise MocapFormatError(
                    f"{tk.name}: line {ln2}: CHANNELS count {cnt_tok!r} is not an integer in {ctx}"
                ) from None
            if not 0 <= cnt <= 6:
                raise MocapFormatError(f"{tk.name}: line {ln2}: CHANNELS count {cnt} not in 0..6 in {ctx}")
            chans = []
            for _ in range(cnt):
                c = tk.next(f"CHANNELS of {ctx}")
                if c.lower() not in _CHANNELS:
                    raise MocapFormatError(
                        f"{tk.name}: line {ln2}: unknown channel {c!r} in {ctx}; valid: {sorted(_CHANNELS.values())}"
                    )
                chans.append(_CHANNELS[c.lower()])
            if len(set(chans)) != len(chans):
                raise MocapFormatError(f"{tk.name}: line {ln2}: repeated channel in {ctx}: {chans}")
            joint.channels = chans
            column += cnt
        elif up == "JOINT":
            column = _parse_joint(tk, joints, me, column)
        elif up == "END":
            tk.expect("Site", f"End Site of {ctx}")
            tk.expect("{", f"End Site of {ctx}")
            tk.expect("OFFSET", f"End Site of {ctx}")
            joint.end_site = tk.floats(3, f"End Site of {ctx}")
            tk.expect("}", f"End Site of {ctx}")
        elif up == "}":
            if not seen_offset:
                raise MocapFormatError(f"{tk.name}: line {ln}: {ctx} has no OFFSET")
            return column
        else:
            raise MocapFormatError(
                f"{tk.name}: line {ln2}: unexpected {tok!r} in {ctx}; expected OFFSET, CHANNELS, JOINT, End Site or '}}'"
            )


_FRAMES = re.compile(r"^\s*frames\s*:?\s*(\S+)\s*$", re.IGNORECASE)
_FTIME = re.compile(r"^\s*frame\s*time\s*:?\s*(\S+)\s*$", re.IGNORECASE)


def parse_bvh(path: str | Path, *, allow_truncated: bool = False) -> BvhData:
    """Parse a BVH file's hierarchy and motion block (no kinematics); MocapFormatError on bad input."""
    p = Path(path)
    name = p.name
    text = read_text(p)
    lines = text.splitlines()
    motion_idx = next((i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION"), None)
    stop = motion_idx if motion_idx is not None else len(lines)
    tk = _Tokens(name, lines, stop)
    first = tk.peek()
    if first is None or first.upper() != "HIERARCHY":
        raise MocapFormatError(
            f"{name}: line {tk.line()}: not a BVH file: expected 'HIERARCHY', got {first!r}"
        )
    tk.next("header")
    ln = tk.line()
    tok = tk.next("HIERARCHY")
    if tok.upper() != "ROOT":
        raise MocapFormatError(f"{name}: line {ln}: expected 'ROOT' after HIERARCHY, got {tok!r}")
    joints: list[BvhJoint] = []
    try:
        n_channels = _parse_joint(tk, joints, -1, 0)
    except MocapFormatError as exc:
        if motion_idx is None and tk.i >= len(tk.toks) and "truncated" not in str(exc):
            raise MocapFormatError(
                f"{name}: line {tk.last_line}: truncated hierarchy: the file ends inside the hierarchy "
                f"(last token {tk.toks[-1][0]!r}, no MOTION section)"
            ) from None
        raise
    extra = tk.peek()
    if extra is not None:
        if extra.upper() == "ROOT":
            raise MocapFormatError(f"{name}: line {tk.line()}: a second ROOT is not supported")
        raise MocapFormatError(f"{name}: line {tk.line()}: unexpected {extra!r} after the hierarchy")
    if motion_idx is None:
        raise MocapFormatError(
            f"{name}: line {len(lines)}: truncated file: no MOTION section after the hierarchy"
        )
    if n_channels == 0:
        raise MocapFormatError(f"{name}: the hierarchy declares no channels")

    # motion header
    i = motion_idx + 1
    vals: dict[str, tuple[str, int]] = {}
    for key, rx in (("frames", _FRAMES), ("frame_time", _FTIME)):
        while i < len(lines) and not lines[i].strip():
            i += 1
        m = rx.match(lines[i]) if i < len(lines) else None
        if m is None:
            got = lines[i].strip()[:60] if i < len(lines) else "end of file"
            label = "Frames: N" if key == "frames" else "Frame Time: dt"
            raise MocapFormatError(f"{name}: line {i + 1}: expected '{label}', got {got!r}")
        vals[key] = (m.group(1), i + 1)
        i += 1
    try:
        claimed = int(vals["frames"][0])
    except ValueError:
        raise MocapFormatError(
            f"{name}: line {vals['frames'][1]}: frame count {vals['frames'][0]!r} is not an integer"
        ) from None
    try:
        dt = float(vals["frame_time"][0])
    except ValueError:
        dt = float("nan")
    if not np.isfinite(dt) or dt <= 0:
        raise MocapFormatError(
            f"{name}: line {vals['frame_time'][1]}: frame time {vals['frame_time'][0]!r} must be a positive number"
        )
    if claimed < 0:
        raise MocapFormatError(f"{name}: line {vals['frames'][1]}: negative frame count {claimed}")

    body = [(k + 1, ln) for k, ln in enumerate(lines[i:], start=i) if ln.strip()]
    n_lines = len(body)
    if n_lines == 0:
        raise MocapFormatError(f"{name}: line {i}: no motion data (header claims {claimed} frames)")
    if n_lines < claimed:
        msg = (
            f"{name}: line {vals['frames'][1]}: header claims {claimed} frames but the file has only "
            f"{n_lines} motion lines (last at line {body[-1][0]}); the file looks truncated"
        )
        if not allow_truncated:
            raise MocapFormatError(msg + "; pass allow_truncated=True to load the frames present")
        warn(msg + f"; loading {n_lines} frames")
        use = n_lines
    elif n_lines > claimed:
        if claimed == 0:
            raise MocapFormatError(f"{name}: line {vals['frames'][1]}: header claims 0 frames")
        warn(
            f"{name}: header claims {claimed} frames but there are {n_lines} motion lines; "
            f"trusting the header and ignoring {n_lines - claimed} line(s) from line {body[claimed][0]}"
        )
        use = claimed
    else:
        use = claimed
    used = body[:use]
    motion = parse_rows(
        name,
        [ln for _, ln in used],
        [k for k, _ in used],
        n_channels,
        f"{n_channels} channels of {len(joints)} joints",
    )
    return BvhData(name, joints, dt, motion, claimed, n_lines, used[0][0])


# --------------------------------------------------------------------------- kinematics
def _axis_rot(axis: int, ang: np.ndarray) -> np.ndarray:
    c, s = np.cos(ang), np.sin(ang)
    r = np.zeros(ang.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., i, i] = c
    r[..., j, j] = c
    r[..., i, j] = -s
    r[..., j, i] = s
    return r


def forward_kinematics(data: BvhData) -> tuple[np.ndarray, np.ndarray]:
    """Global joint positions (T, N, 3) and rotations (T, N, 3, 3) in file units/axes, all frames."""
    t = data.motion.shape[0]
    n = len(data.joints)
    pos = np.zeros((t, n, 3))
    rot = np.zeros((t, n, 3, 3))
    eye = np.broadcast_to(np.eye(3), (t, 3, 3))
    for k, j in enumerate(data.joints):
        local_t = np.broadcast_to(j.offset, (t, 3)).copy()
        local_r: np.ndarray | None = None
        for c, ch in enumerate(j.channels):
            col = data.motion[:, j.column + c]
            axis = _AXES[ch[0].lower()]
            if ch.endswith("position"):
                local_t[:, axis] = col
            else:
                r = _axis_rot(axis, np.deg2rad(col))
                local_r = r if local_r is None else local_r @ r
        if j.parent < 0:
            pos[:, k] = local_t
            rot[:, k] = eye if local_r is None else local_r
        else:
            pr = rot[:, j.parent]
            pos[:, k] = pos[:, j.parent] + np.matmul(pr, local_t[:, :, None])[:, :, 0]
            rot[:, k] = pr if local_r is None else pr @ local_r
    return pos, rot


def rest_positions(data: BvhData) -> np.ndarray:
    """Rest-pose joint positions (N, 3) from the OFFSETs alone (root at its OFFSET)."""
    out = np.zeros((len(data.joints), 3))
    for k, j in enumerate(data.joints):
        out[k] = j.offset if j.parent < 0 else out[j.parent] + j.offset
    return out


# --------------------------------------------------------------------------- naming
def _norm(name: str) -> str:
    base = re.split(r"[:|]", name)[-1].lower()
    base = re.sub(r"[^a-z0-9]", "", base)
    return re.sub(r"^(bip0*1|mixamorig)", "", base)


_JOINT_FAMILY = {
    "shoulder": ["shoulder", "humerus", "upperarm", "uparm"],
    "elbow": ["elbow", "radius", "forearm", "lowerarm"],
    "wrist": ["wrist"],
    "hip": ["hip", "femur", "upleg", "upperleg", "thigh"],
    "knee": ["knee", "tibia", "shin", "calf", "lowerleg"],
    "ankle": ["ankle", "foot"],
    "toe": ["toe", "toes", "toebase", "toe0", "ball"],
}
_SEGMENT_FAMILY = {
    "shoulder": ["arm", "upperarm", "uparm"],
    "elbow": ["forearm", "lowerarm", "elbow"],
    "wrist": ["hand", "wrist"],
    "hip": ["upleg", "upperleg", "thigh", "hip"],
    "knee": ["leg", "lowerleg", "shin", "calf", "knee"],
    "ankle": ["foot", "ankle"],
    "toe": ["toebase", "toe", "toes", "toe0", "ball"],
}
_CENTRE = {"neck": ["lowerneck", "neck", "neck0", "neck1"], "head": ["head"]}


def _side_forms(side: str, base: str) -> list[str]:
    s = side[0]
    return [f"{side}{base}", f"{s}{base}", f"{base}{side}", f"{base}{s}"]


@dataclass
class _Point:
    joint: int
    offset: np.ndarray  # in the joint's local frame, file units
    how: str


def _path_to_root(joints: list[BvhJoint], k: int) -> list[int]:
    out = [k]
    while joints[out[-1]].parent >= 0:
        out.append(joints[out[-1]].parent)
    return out


def resolve_canonical(data: BvhData) -> tuple[dict[str, _Point], dict[str, Any]]:
    """Map canonical joints to (BVH joint, local offset) points; MocapFormatError listing names if not."""
    joints = data.joints
    by_norm: dict[str, int] = {}
    for k, j in enumerate(joints):
        by_norm.setdefault(_norm(j.name), k)
    names = set(by_norm)

    def has(base: str) -> bool:
        return any(f in names for side in ("left", "right") for f in _side_forms(side, base))

    if has("elbow"):
        family, table = "joint names (Biovision / CMU 3ds Max / ASF: *Shoulder = upper arm)", _JOINT_FAMILY
    elif has("forearm") or has("lowerarm"):
        family, table = (
            "segment names (MotionBuilder / LAFAN1 / Mixamo: *Shoulder = clavicle)",
            _SEGMENT_FAMILY,
        )
    else:
        family, table = "joint names (Biovision / CMU 3ds Max / ASF: *Shoulder = upper arm)", _JOINT_FAMILY

    found: dict[str, int] = {}
    tried: dict[str, list[str]] = {}
    for canon in JOINTS:
        if canon in ("pelvis", "spine") or canon.endswith("_hand"):
            continue
        if canon in _CENTRE:
            forms = _CENTRE[canon]
        else:
            side, part = canon.split("_", 1)
            forms = [f for base in table[part] for f in _side_forms(side, base)]
        tried[canon] = forms
        hit = next((by_norm[f] for f in forms if f in by_norm), None)
        if hit is not None:
            found[canon] = hit
    required_missing = [c for c in tried if c not in found and c not in OPTIONAL_JOINTS]
    if required_missing:
        detail = "; ".join(f"{c}: tried {tried[c][:6]}" for c in required_missing)
        raise MocapFormatError(
            f"{data.name}: cannot map joints to the canonical skeleton ({family} assumed): "
            f"missing {required_missing} ({detail}); the file has joints {[j.name for j in joints]}"
        )

    rest = rest_positions(data)
    pts: dict[str, _Point] = {c: _Point(k, np.zeros(3), joints[k].name) for c, k in found.items()}

    # pelvis: lowest common ancestor of the hips
    lp = _path_to_root(joints, found["left_hip"])
    rp = set(_path_to_root(joints, found["right_hip"]))
    pelvis = next(k for k in lp if k in rp)
    pts["pelvis"] = _Point(pelvis, np.zeros(3), joints[pelvis].name)

    # spine: on the pelvis -> neck path, nearest 40 % of the bone length
    neck = found["neck"]
    path = _path_to_root(joints, neck)
    if pelvis not in path:
        raise MocapFormatError(f"{data.name}: the neck joint {joints[neck].name!r} is not below the pelvis")
    chain = list(reversed(path[: path.index(pelvis) + 1]))  # pelvis ... neck
    cum = np.concatenate([[0.0], np.cumsum([np.linalg.norm(joints[k].offset) for k in chain[1:]])])
    total = cum[-1]
    inner = [(abs(cum[i] - 0.4 * total), chain[i]) for i in range(1, len(chain) - 1) if 0 < cum[i] < total]
    if inner and total > 0:
        k = min(inner)[1]
        pts["spine"] = _Point(k, np.zeros(3), joints[k].name)
    else:
        pts["spine"] = _Point(
            pelvis, 0.4 * (rest[neck] - rest[pelvis]), f"0.4 of {joints[pelvis].name}->neck"
        )

    # head centre
    head = found["head"]
    hj = joints[head]
    tip = hj.end_site
    if (tip is None or np.linalg.norm(tip) < 1e-9) and hj.children:
        tip = joints[hj.children[0]].offset
    if tip is not None and np.linalg.norm(tip) > 1e-9:
        pts["head"] = _Point(head, 0.5 * tip, f"mid {hj.name}-end")
    else:
        pts["head"] = _Point(head, np.zeros(3), hj.name + " (+0.10 m synthetic)")

    # hands
    for side in ("left", "right"):
        w = found[f"{side}_wrist"]
        cur = w
        point: _Point | None = None
        while point is None:
            kids = [c for c in joints[cur].children if "thumb" not in _norm(joints[c].name)]
            kids = kids or joints[cur].children
            if kids:
                c = kids[0]
                if np.linalg.norm(rest[c] - rest[w]) > 1e-9:
                    point = _Point(c, np.zeros(3), joints[c].name)
                else:
                    cur = c
                    continue
            elif (es := joints[cur].end_site) is not None and np.linalg.norm(rest[cur] + es - rest[w]) > 1e-9:
                point = _Point(cur, es.copy(), joints[cur].name + " end")
            else:
                fore = joints[w].offset
                point = _Point(w, 0.35 * fore, joints[w].name + " (+0.35 forearm synthetic)")
        pts[f"{side}_hand"] = point

    # toes: named, else the ankle's first child / end site
    for side in ("left", "right"):
        key = f"{side}_toe"
        if key in pts:
            continue
        a = found[f"{side}_ankle"]
        kids = joints[a].children
        if kids and np.linalg.norm(joints[kids[0]].offset) > 1e-9:
            pts[key] = _Point(kids[0], np.zeros(3), joints[kids[0]].name)
        elif (es := joints[a].end_site) is not None and np.linalg.norm(es) > 1e-9:
            pts[key] = _Point(a, es.copy(), joints[a].name + " end")
    meta = {
        "naming": family,
        "joint_map": {c: pts[c].how for c in JOINTS if c in pts},
    }
    return pts, meta


def _chain_length(data: BvhData, top: int, bottom: int, extra: np.ndarray | None = None) -> float:
    path = _path_to_root(data.joints, bottom)
    length = float(sum(float(np.linalg.norm(data.joints[k].offset)) for k in path[: path.index(top)]))
    if extra is not None:
        length += float(np.linalg.norm(extra))
    return float(length)


def detect_scale(data: BvhData, pts: dict[str, _Point]) -> tuple[float, str, float]:
    """(metres per unit, unit name, rest size in file units) from the rest skeleton's size."""
    size = _chain_length(data, pts["pelvis"].joint, pts["head"].joint) + _chain_length(
        data, pts["left_hip"].joint, pts["left_ankle"].joint
    )
    if size <= 0:
        raise MocapFormatError(f"{data.name}: zero-size skeleton (all OFFSETs are zero)")
    unit = min(UNITS, key=lambda u: abs(np.log(size * UNITS[u] / REFERENCE_SIZE_M)))
    return UNITS[unit], unit, size


_TPOSE_ROT = re.compile("rotation$")


def _is_tpose_first_frame(data: BvhData) -> bool:
    if data.motion.shape[0] < 3:
        return False
    rot_cols = [j.column + c for j in data.joints for c, ch in enumerate(j.channels) if _TPOSE_ROT.search(ch)]
    if not rot_cols:
        return False
    f0 = data.motion[0, rot_cols]
    f1 = data.motion[1, rot_cols]
    whole0 = np.all(np.abs(f0 - np.round(f0)) < 1e-6)
    zero0 = np.mean(np.abs(f0) < 1e-9) >= 0.5
    whole1 = np.all(np.abs(f1 - np.round(f1)) < 1e-6)
    return bool(whole0 and zero0 and not whole1)


def load_bvh(
    path: str | Path,
    scale: float | str | None = None,
    *,
    up: str = "auto",
    drop_tpose: bool | str = "auto",
    allow_truncated: bool = False,
) -> Skeleton:
    """Read a BVH file into a Skeleton (world frame, metres); see the module docstring for the rules."""
    p = Path(path)
    data = parse_bvh(p, allow_truncated=allow_truncated)
    pts, meta = resolve_canonical(data)
    if scale is None:
        s, unit, size = detect_scale(data, pts)
        meta["unit"] = unit
        meta["unit_detected"] = True
        meta["rest_size_units"] = size
        if abs(np.log(size * s / REFERENCE_SIZE_M)) > 0.5:
            warn(f"{p.name}: rest skeleton size {size * s:.2f} m looks implausible with unit {unit!r}")
    elif isinstance(scale, str):
        if scale not in UNITS:
            raise MocapFormatError(f"{p.name}: unknown unit {scale!r}; valid: {sorted(UNITS)} or a float")
        s = UNITS[scale]
        meta["unit"] = scale
    else:
        s = float(scale)
        if not np.isfinite(s) or s <= 0:
            raise MocapFormatError(f"{p.name}: scale must be a positive number, got {scale!r}")
        meta["unit"] = f"x{s:g}"
    meta["scale"] = s

    pos_all, rot_all = forward_kinematics(data)
    names = [c for c in JOINTS if c in pts]
    out = np.empty((pos_all.shape[0], len(names), 3))
    for i, c in enumerate(names):
        pt = pts[c]
        off = pt.offset
        if c == "head" and not np.any(off):
            hj = data.joints[pt.joint]
            d = (
                hj.offset / max(np.linalg.norm(hj.offset), 1e-12)
                if np.any(hj.offset)
                else np.array([0, 1, 0.0])
            )
            off = d * 0.10 / s
        out[:, i] = pos_all[:, pt.joint] + np.einsum("tij,j->ti", rot_all[:, pt.joint], off)
    out *= s

    frames = np.arange(data.motion.shape[0])
    dropped: list[int] = []
    tpose = _is_tpose_first_frame(data)
    meta["tpose_first_frame"] = tpose
    if drop_tpose is True or (drop_tpose == "auto" and tpose):
        dropped = [0]
        out = out[1:]
        frames = frames[1:]
    elif drop_tpose not in (False, "auto"):
        raise MocapFormatError(f"{p.name}: drop_tpose must be 'auto', True or False, got {drop_tpose!r}")

    ih, ila, ira = names.index("head"), names.index("left_ankle"), names.index("right_ankle")
    body_axis = np.median(out[:, ih] - 0.5 * (out[:, ila] + out[:, ira]), axis=0)
    if up == "auto":
        up_axis = "z" if abs(body_axis[2]) > abs(body_axis[1]) else "y"
        if abs(body_axis[0]) > max(abs(body_axis[1]), abs(body_axis[2])):
            warn(f"{p.name}: the body axis is mostly along file X; assuming Y up")
            up_axis = "y"
    elif up in ("y", "z"):
        up_axis = up
    else:
        raise MocapFormatError(f"{p.name}: up must be 'auto', 'y' or 'z', got {up!r}")
    if up_axis == "y":
        out = out[..., [2, 0, 1]]
    meta["file_up_axis"] = up_axis

    frame_time = data.frame_time
    nice = round(1.0 / frame_time)
    if nice > 0 and abs(nice * frame_time - 1.0) < 1e-4:  # ".0083333" is 1/120 rounded: use 1/120
        frame_time = 1.0 / nice
    times = frames * frame_time
    world, info = normalize_world(out, tuple(names), times, floor="keep")
    if info.get("mirrored_suspect"):
        warn(f"{p.name}: toes point backwards on average: left/right may be swapped")
    meta.update(
        format="bvh",
        rate=1.0 / frame_time,
        frame_time=frame_time,
        frame_time_in_file=data.frame_time,
        frames_in_header=data.frames_in_header,
        motion_lines=data.motion_lines,
        frames_in_file=int(data.motion.shape[0]),
        dropped_frames=dropped,
        world=info,
        bvh_joints=len(data.joints),
        bvh_channels=data.n_channels,
    )
    return Skeleton(tuple(names), world, times, source=p.name, meta=meta)
