"""A run as a rerun recording (`.rrd`, the `rerun-sdk` package: `pip install "wbc-imitate[viz]"`), to scrub
through in the rerun viewer (`rerun run.rrd`). Written after the run from its log, so the tick is not slowed.

Entities (timelines ``tick``, the control tick, and ``time``, the run clock [s]):

- ``robot/links/<joint>``: the pose of each joint's child link (Transform3D: translation, quaternion x y z w) per tick, from the
  measured configuration; ``robot/points``: the link origins as points, ``robot/bones``: parent-child lines;
- ``human/joints``, ``human/bones``: the retarget source's skeleton at the motion time played, placed beside
  the robot (`HUMAN_OFFSET` [m]);
- ``balance/zmp``, ``balance/support_polygon``, ``balance/cog``, ``balance/cog_target``: the measured ZMP, the
  measured support polygon on the floor, the CoG and the balance reference's CoG;
- ``plots/lambda``, ``plots/joints/<joint>/{measured,theta_K}``: λ (Eq. 16) and the joint trajectories.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from wbc.errors import WbcError
from wbc.metrics import RunLog
from wbc.model import RobotModel

#: Where the human skeleton is drawn, relative to where it stands [m] (beside the robot).
HUMAN_OFFSET = np.array([0.0, 1.0, 0.0])

#: Bones of the canonical skeleton (`wbc.mocap.skeleton.JOINTS`) for drawing.
BONES = (
    ("pelvis", "spine"),
    ("spine", "neck"),
    ("neck", "head"),
    *(
        (f"{s}_{a}", f"{s}_{b}")
        for s in ("left", "right")
        for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("wrist", "hand"))
    ),
    *(("neck", f"{s}_shoulder") for s in ("left", "right")),
    *(("pelvis", f"{s}_hip") for s in ("left", "right")),
    *(
        (f"{s}_{a}", f"{s}_{b}")
        for s in ("left", "right")
        for a, b in (("hip", "knee"), ("knee", "ankle"), ("ankle", "toe"))
    ),
)


class RecordUnavailable(WbcError):
    """The rerun-sdk package is not installed."""


def human_at(motion: Any, t_motion: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]] | None:
    """The reference's human skeleton (N, J, 3) [m] at motion times (N,) [s] (nearest earlier frame), placed
    so that its first pelvis stands at `HUMAN_OFFSET`; None for a motion without one."""
    pts = getattr(motion, "skeleton_points", None)
    ts = getattr(motion, "skeleton_t", None)
    names = tuple(getattr(motion, "skeleton_names", ()))
    if pts is None or ts is None or not names:
        return None
    idx = np.clip(np.searchsorted(ts, t_motion, side="right") - 1, 0, len(ts) - 1)
    root = pts[0, names.index("pelvis")] if "pelvis" in names else pts[0].mean(axis=0)
    shift = HUMAN_OFFSET - np.array([root[0], root[1], 0.0])
    return pts[idx] + shift, names


def link_poses(
    robot: RobotModel, q: np.ndarray
) -> tuple[list[str], np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """(link names, translations (N, L, 3) [m], quaternions x y z w (N, L, 4), parent-child index pairs) of the
    model's bodies (its joints' child links) at configurations q (N, nq)."""
    model = robot.model
    data = model.createData()
    ids = list(range(1, model.njoints))
    names = [str(model.names[j]) for j in ids]  # (a joint's name stands for the link it moves)
    trans = np.empty((len(q), len(ids), 3))
    quat = np.empty((len(q), len(ids), 4))
    for n, qi in enumerate(q):
        pin.forwardKinematics(model, data, qi)
        for k, j in enumerate(ids):
            M = data.oMi[j]
            trans[n, k] = M.translation
            quat[n, k] = pin.Quaternion(M.rotation).coeffs()  # x, y, z, w
    bones = [(ids.index(model.parents[j]), k) for k, j in enumerate(ids) if model.parents[j] in ids]
    return names, trans, quat, bones


def write_recording(
    path: Path, robot: RobotModel, runlog: RunLog, motion: Any = None, every: int = 1
) -> Path:
    """Write the run (`runlog`, every `every`-th tick) and its motion reference's human skeleton to `path`."""
    try:
        import rerun as rr
    except ImportError as exc:
        raise RecordUnavailable(
            f"--record {path}: writing a rerun recording needs the rerun-sdk package "
            '(pip install "wbc-imitate[viz]" or pip install rerun-sdk)'
        ) from exc
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sel = np.arange(0, len(runlog.t), max(1, int(every)))
    t = np.asarray(runlog.t, dtype=float)[sel]
    q = np.asarray(runlog.q, dtype=float)[sel]
    ticks = sel.astype(np.int64)
    rec = rr.RecordingStream("wbc-imitate")
    rec.save(path)
    times = [rr.TimeColumn("tick", sequence=ticks), rr.TimeColumn("time", duration=t - t[0])]

    def points(entity: str, xyz: np.ndarray, lengths: np.ndarray | None = None, **kw: Any) -> None:
        cols = rr.Points3D.columns(positions=xyz.reshape(-1, 3), **kw)
        rec.send_columns(
            entity, indexes=times, columns=cols.partition(lengths) if lengths is not None else cols
        )

    names, trans, quat, bones = link_poses(robot, q)
    for k, name in enumerate(names):
        rec.send_columns(
            f"robot/links/{name}",
            indexes=times,
            columns=rr.Transform3D.columns(translation=trans[:, k], quaternion=quat[:, k]),
        )
    n_links = trans.shape[1]
    points("robot/points", trans, np.full(len(t), n_links), radii=np.full(n_links * len(t), 0.02))
    seg = np.stack([trans[:, [a for a, _ in bones]], trans[:, [b for _, b in bones]]], axis=2)  # (N, B, 2, 3)
    rec.send_columns(
        "robot/bones",
        indexes=times,
        columns=rr.LineStrips3D.columns(strips=list(seg.reshape(-1, 2, 3))).partition(
            np.full(len(t), len(bones))
        ),
    )
    human = human_at(motion, np.asarray(runlog.t_motion, dtype=float)[sel]) if motion is not None else None
    if human is not None:
        pts, jnames = human
        points("human/joints", pts, np.full(len(t), pts.shape[1]))
        pairs = [(jnames.index(a), jnames.index(b)) for a, b in BONES if a in jnames and b in jnames]
        hseg = np.stack([pts[:, [a for a, _ in pairs]], pts[:, [b for _, b in pairs]]], axis=2)
        rec.send_columns(
            "human/bones",
            indexes=times,
            columns=rr.LineStrips3D.columns(strips=list(hseg.reshape(-1, 2, 3))).partition(
                np.full(len(t), len(pairs))
            ),
        )
    zmp = np.asarray(runlog.zmp, dtype=float)[sel]
    ok = np.isfinite(zmp).all(axis=1)
    zmp3 = np.c_[zmp[ok], np.full(int(ok.sum()), 0.002)]
    points("balance/zmp", zmp3, ok.astype(int))  # (no point on a tick without a measured ZMP)
    strips, lengths = [], []
    for i in sel:
        v = runlog.polygon[i]
        if v is None:
            lengths.append(0)
            continue
        loop = np.vstack([v, v[:1]])
        strips.append(np.c_[loop, np.full(len(loop), 0.001)])
        lengths.append(1)
    rec.send_columns(
        "balance/support_polygon",
        indexes=times,
        columns=rr.LineStrips3D.columns(strips=strips).partition(np.asarray(lengths)),
    )
    for entity, values in (("balance/cog", runlog.cog), ("balance/cog_target", runlog.cog_ref)):
        xyz = np.asarray(values, dtype=float)[sel]
        points(entity, np.nan_to_num(xyz), np.ones(len(t), dtype=int))
    rec.send_columns(
        "plots/lambda", indexes=times, columns=rr.Scalars.columns(scalars=np.asarray(runlog.lam)[sel])
    )
    theta_K = np.asarray(runlog.theta_K, dtype=float)[sel]
    for j, name in enumerate(robot.joint_names):
        rec.send_columns(
            f"plots/joints/{name}/measured", indexes=times, columns=rr.Scalars.columns(scalars=q[:, 7 + j])
        )
        rec.send_columns(
            f"plots/joints/{name}/theta_K", indexes=times, columns=rr.Scalars.columns(scalars=theta_K[:, j])
        )
    rec.flush()
    rec.disconnect()
    return path
