"""Rollouts: a DMP's joint trajectory played back on the MuJoCo plant and scored by Eqs. (24)-(26).

One rollout (:meth:`Rollout.evaluate`):

1. reset the plant to the nominal standing pose (``Plant.reset``: a fresh ``mjData``, so a rollout never
   depends on what ran before in the same process);
2. blend the servo targets from the nominal pose to the start of the motion over ``settle_seconds``
   (cosine blend, as ``wbc imitate`` does);
3. at every control tick ``i`` (period ``dt`` = the run's control period, 2 ms at 500 Hz, a whole number
   of physics steps) set the targets of the learned DoFs to the DMP's ``y(t_i)`` (Eqs. 20-23) and of the
   other joints to the run's commanded trajectory ``q_cmd[i, 7:]``, step the physics, then read the
   measured ZMP (CoP of the sole pressure sensors, Eq. 1) and the joint angles.

Scores: ``Delta_ZMP`` (Eq. 25, m²) over the ticks against ``x_P``, the centroid of the support polygon: the convex
hull of the four sensor points of every foot carrying load (both feet in double support), re-computed only
when that set of feet changes or one of its points moves by more than 1 mm (a foot lifts, lands, slips or
tilts), as the paper's polygon "remains constant if the supporting feet do not move";
``Delta_KIN`` (Eq. 26, rad²) over the learned DoFs at the mocap sample times ``t_mocap`` inside the
segment, with the measured joint angles interpolated linearly to those times; ``fell`` (base height below
``fall_height_fraction`` of its start height, base tilt above ``fall_tilt_deg``, or a diverged simulation);
``left_polygon`` (no CoP on some tick, i.e. flight, contact points collinear, or the CoP closer than
``min_margin`` to the polygon boundary on some tick: the CoP of pressure sensors is a convex combination
of the sensor points, so it can never be outside, only *on* the boundary, and it is on it exactly when only
the sensors of one edge carry load, i.e. the feet tip about that edge; the default ``min_margin`` of 1 nm
detects that up to rounding and accepts a ZMP arbitrarily close to the edge as the imitation runs do).

The DMP output is computed by superposition: Eqs. (20)-(22) are linear in the weights, and so is their
RK4 integration, so ``y(w) = y_free + Y @ w.T`` with ``y_free`` (N, D) the response with zero weights and
``Y`` (N, M) the (DoF-independent) response to each unit weight, both integrated once with
:meth:`DMP.rollout`. This equals ``DMP.rollout(dt, weights=w)`` up to rounding (~1e-15 rad, tested) and
costs one small matmul per rollout instead of an RK4 loop. The same holds for a
:class:`~wbc.learning.sequence.DMPSequence` (``Y`` (N, K·M), the chain of primitives included), which
``RolloutSpec.dmp`` may hold instead of a single DMP.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from wbc.balance import SupportPolygon
from wbc.config import SIDES
from wbc.errors import LearningError, WbcError
from wbc.learning.power import auto_scales, reward
from wbc.learning.sequence import dmp_from_dict

__all__ = ["Rollout", "RolloutResult", "RolloutSpec", "RunData", "load_run"]

#: A sensor point that moves more than this [m] in the ground plane makes the support polygon re-computed.
POLYGON_RECOMPUTE_M = 1e-3


@dataclass(frozen=True)
class RunData:
    """What learning needs from an imitation run directory (``wbc imitate --out DIR``).

    ``t`` (N,) control times [s] (uniform, period ``dt``); ``q_cmd`` (N, nj) commanded servo targets [rad]
    (``trajectories.npz`` ``q_cmd[:, 7:]``); ``q`` (N, nj) measured joint angles [rad]; ``t_mocap`` (T,)
    mocap sample times [s] and ``theta_mocap`` (T, nj) the human's retargeted joint angles [rad]
    (``reference.npz``); ``joint_names`` (nj,); ``robot`` the robot name recorded in ``metrics.json``.
    """

    path: Path
    robot: str
    t: np.ndarray
    q_cmd: np.ndarray
    q: np.ndarray
    t_mocap: np.ndarray
    theta_mocap: np.ndarray
    joint_names: tuple[str, ...]
    metrics: dict[str, Any]

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return float(self.t[1] - self.t[0])

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` [s]: the DMP's tau."""
        return float(self.t[-1] - self.t[0])


def _npz(path: Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise LearningError(
            f"{path} is missing; expected an imitation run directory written by `wbc imitate --out DIR` "
            "(metrics.json, trajectories.npz, reference.npz)"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise LearningError(f"{path} lacks the key(s) {missing}; it has {sorted(z.files)}")
            return {k: np.asarray(z[k]) for k in keys}
    except (OSError, ValueError) as exc:
        raise LearningError(f"could not read {path}: {exc}") from exc


def load_run(run_dir: str | Path) -> RunData:
    """Read an imitation run directory; raises :class:`LearningError` if it is incomplete or inconsistent."""
    path = Path(run_dir)
    if not path.is_dir():
        raise LearningError(f"run directory {path} does not exist; create it with `wbc imitate --out {path}`")
    try:
        metrics = json.loads((path / "metrics.json").read_text())
    except FileNotFoundError as exc:
        raise LearningError(f"{path / 'metrics.json'} is missing; is {path} a `wbc imitate` run?") from exc
    except (OSError, ValueError) as exc:
        raise LearningError(f"could not read {path / 'metrics.json'}: {exc}") from exc
    tr = _npz(path / "trajectories.npz", ("time", "q", "q_cmd", "joint_names"))
    ref = _npz(path / "reference.npz", ("t_mocap", "theta_mocap", "joint_names"))
    names = tuple(str(n) for n in tr["joint_names"])
    if tuple(str(n) for n in ref["joint_names"]) != names:
        raise LearningError(f"{path}: trajectories.npz and reference.npz list different joints")
    t = np.asarray(tr["time"], dtype=float)
    nj = len(names)
    if t.ndim != 1 or t.size < 3:
        raise LearningError(f"{path}/trajectories.npz: need at least 3 control ticks, got {t.size}")
    dt = np.diff(t)
    if np.any(dt <= 0.0) or np.max(np.abs(dt - dt[0])) > 1e-6 * dt[0]:
        raise LearningError(
            f"{path}/trajectories.npz: the time stamps must be uniform (one per control tick)"
        )
    q_cmd = np.asarray(tr["q_cmd"], dtype=float)
    q = np.asarray(tr["q"], dtype=float)
    if q_cmd.shape != (t.size, nj + 7) or q.shape != (t.size, nj + 7):
        raise LearningError(
            f"{path}/trajectories.npz: q and q_cmd must have shape ({t.size}, {nj + 7}), got {q.shape}, "
            f"{q_cmd.shape}"
        )
    t_mocap = np.asarray(ref["t_mocap"], dtype=float).reshape(-1)
    theta_mocap = np.asarray(ref["theta_mocap"], dtype=float)
    if theta_mocap.shape != (t_mocap.size, nj):
        raise LearningError(
            f"{path}/reference.npz: theta_mocap has shape {theta_mocap.shape}, expected ({t_mocap.size}, {nj})"
        )
    if metrics.get("fell"):
        raise LearningError(
            f"{path}: the imitation run fell at t = {metrics.get('fall_time_s')} s, so its trajectory is not a "
            "stable starting point; learn from a run that stands (e.g. `wbc imitate --seconds S` with S "
            "before the fall)"
        )
    return RunData(
        path=path,
        robot=str(metrics.get("robot", "")),
        t=t,
        q_cmd=q_cmd[:, 7:].copy(),
        q=q[:, 7:].copy(),
        t_mocap=t_mocap,
        theta_mocap=theta_mocap,
        joint_names=names,
        metrics=metrics,
    )


@dataclass(frozen=True)
class RolloutResult:
    """Scores of one rollout.

    ``delta_zmp`` Eq. (25) [m²]; ``delta_kin`` Eq. (26) [rad²] over the learned DoFs; ``fell``;
    ``left_polygon`` (CoP missing or within ``min_margin`` of the polygon boundary on some tick);
    ``min_margin`` least signed CoP distance to the polygon boundary [m] (-inf if the CoP was missing);
    ``reward`` Eq. (24) with the spec's gamma, a, b; ``d_center`` distance from x_P to the polygon boundary
    at the start of the motion [m] (the ``d(x_P)`` of the paper's scale formula); ``fall_time`` and
    ``left_time`` [s] the first tick that fell / left the polygon, or None.
    NaN scores mean "undefined" (e.g. no mocap sample before an early fall).
    """

    delta_zmp: float
    delta_kin: float
    fell: bool
    left_polygon: bool
    min_margin: float
    reward: float
    d_center: float = math.nan
    fall_time: float | None = None
    left_time: float | None = None

    @property
    def valid(self) -> bool:
        """Neither fell nor left the support polygon: the rollout may enter PoWER's importance sampler."""
        return not (self.fell or self.left_polygon)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (non-finite floats become None)."""

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "reward": num(self.reward),
            "delta_kin": num(self.delta_kin),
            "delta_zmp": num(self.delta_zmp),
            "fell": bool(self.fell),
            "left_polygon": bool(self.left_polygon),
            "min_margin_m": num(self.min_margin),
            "fall_time_s": self.fall_time,
            "left_polygon_time_s": self.left_time,
        }


@dataclass(frozen=True)
class RolloutSpec:
    """Everything a worker needs to build a :class:`Rollout` (picklable, no MuJoCo objects).

    ``robot`` name or config path; ``dmp`` the template DMP as :meth:`DMP.to_dict` or
    :meth:`DMPSequence.to_dict` (its weights are replaced by the evaluated theta); ``dofs`` (D,) indices of
    the learned joints; ``t`` (N,) control times [s]; ``reference`` (N, nj) servo targets of all joints
    [rad] (the run's q_cmd; used for the other joints); ``t_mocap`` (T,) [s] and ``theta_mocap`` (T, nj)
    [rad] the human demonstration; ``gamma``, ``a`` [1/m²], ``b`` [1/rad²] of Eq. (24) (``a``, ``b``
    default: :func:`auto_scales` with s = 1 over the learned DoFs and ``d_center``); thresholds for falls
    and polygon exits.
    """

    robot: str
    dmp: dict[str, Any]
    dofs: tuple[int, ...]
    t: np.ndarray
    reference: np.ndarray
    t_mocap: np.ndarray
    theta_mocap: np.ndarray
    gamma: float = 0.5
    a: float | None = None
    b: float | None = None
    settle_seconds: float = 0.5
    physics_dt: float = 0.002
    fall_height_fraction: float = 0.6
    fall_tilt_deg: float = 45.0
    min_margin: float = 1e-9

    def with_scales(self, gamma: float, a: float, b: float) -> RolloutSpec:
        """Copy with the reward parameters of Eq. (24) replaced."""
        return replace(self, gamma=float(gamma), a=float(a), b=float(b))


@dataclass
class _Record:
    """Per-tick log of a recorded rollout (for `play` and plots); lists of arrays, one entry per tick."""

    t: list = field(default_factory=list)
    q: list = field(default_factory=list)
    q_cmd: list = field(default_factory=list)
    theta_K: list = field(default_factory=list)
    zmp: list = field(default_factory=list)
    cog: list = field(default_factory=list)
    lam: list = field(default_factory=list)
    phase: list = field(default_factory=list)
    margin: list = field(default_factory=list)
    centre: list = field(default_factory=list)
    polygon: list = field(default_factory=list)
    foot_height: list = field(default_factory=list)
    tick_us: list = field(default_factory=list)


def _hull(points: np.ndarray) -> SupportPolygon | None:
    """Support polygon of contact points (K, 2) [m], or None if there are fewer than 3 non-collinear ones
    (no support, or the feet tip about an edge)."""
    if len(points) < 3:
        return None
    try:
        return SupportPolygon.from_points(points)
    except WbcError:
        return None


def _tilt_deg(qpos: np.ndarray) -> float:
    x, y = qpos[4], qpos[5]
    zz = 1.0 - 2.0 * (x * x + y * y)  # base z axis · world z axis
    return float(np.degrees(np.arccos(min(1.0, max(-1.0, zz)))))


class Rollout:
    """Plays DMP parameter vectors on one MuJoCo plant (built once) and scores them.

    ``spec`` a :class:`RolloutSpec`; ``robot`` an already loaded :class:`~wbc.model.RobotModel` for
    ``spec.robot`` (optional, saves loading it again).
    """

    def __init__(self, spec: RolloutSpec, robot: Any = None):
        from wbc.model import RobotModel
        from wbc.sim import Plant

        self.spec = spec
        self.robot = robot if robot is not None else RobotModel(spec.robot)
        nj = self.robot.nj
        self.dmp = dmp_from_dict(spec.dmp)  # a DMP or a DMPSequence
        self.dofs = np.asarray(spec.dofs, dtype=int)
        if self.dofs.ndim != 1 or self.dofs.size != self.dmp.n_dofs:
            raise LearningError(
                f"spec.dofs lists {self.dofs.size} joints but the DMP has {self.dmp.n_dofs} DoFs; expected equal"
            )
        if self.dofs.size and (
            self.dofs.min() < 0 or self.dofs.max() >= nj or np.unique(self.dofs).size != self.dofs.size
        ):
            raise LearningError(
                f"spec.dofs must be distinct joint indices in [0, {nj}), got {self.dofs.tolist()}"
            )
        self.t = np.asarray(spec.t, dtype=float)
        n = self.t.size
        if self.t.ndim != 1 or n < 3 or np.any(np.diff(self.t) <= 0.0):
            raise LearningError(
                f"spec.t must be increasing control times (N,) with N >= 3, got shape {self.t.shape}"
            )
        self.reference = np.asarray(spec.reference, dtype=float)
        if self.reference.shape != (n, nj):
            raise LearningError(f"spec.reference has shape {self.reference.shape}, expected ({n}, {nj})")
        self.dt = float(self.t[1] - self.t[0])
        self.n_sub = round(self.dt / spec.physics_dt)
        if self.n_sub < 1 or abs(self.n_sub * spec.physics_dt - self.dt) > 1e-9:
            raise LearningError(
                f"the control period {self.dt} s must be a whole number of physics steps of {spec.physics_dt} s"
            )
        self.plant = Plant(self.robot, visual=False, timestep=spec.physics_dt)
        self.n_settle = int(round(spec.settle_seconds / self.dt))
        tm = np.asarray(spec.t_mocap, dtype=float)
        sel = (tm >= self.t[0] - 1e-12) & (tm <= self.t[-1] + 1e-12)
        self.t_kin = tm[sel]  # (n2,) the mocap sample times inside the segment
        self.q_kin = np.asarray(spec.theta_mocap, dtype=float)[sel][:, self.dofs]  # (n2, D)
        self.q_lower, self.q_upper = self.robot.q_lower[self.dofs], self.robot.q_upper[self.dofs]
        # superposition basis of the DMP output (see the module docstring)
        self._y_free, self._y_unit = self._superposition_basis()
        self._sensor_sites = np.concatenate([self.plant.sensor_site[s] for s in SIDES])
        self._sensor_adr = np.concatenate([self.plant.sensor_adr[s] for s in SIDES])
        # the sensors of the loaded feet, per (left loaded, right loaded)
        self._loaded_masks = {
            (a, b): np.repeat(np.array((a, b)), 4) for a in (False, True) for b in (False, True)
        }
        self._qpos_dofs = self.plant.map.qpos_index[self.dofs]
        self._badqacc = int(mujoco.mjtWarning.mjWARN_BADQACC)
        self._d_center0: float | None = None
        self.gamma = float(spec.gamma)
        if spec.a is None or spec.b is None:
            a0, b0 = self.paper_scales()
            self.a = a0 if spec.a is None else float(spec.a)
            self.b = b0 if spec.b is None else float(spec.b)
        else:
            self.a, self.b = float(spec.a), float(spec.b)

    # ------------------------------------------------------------------ DMP output
    def _superposition_basis(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.t.size
        d = self.dmp
        t_end = self.t[-1] - self.t[0]
        _, y_free, _, _ = d.rollout(self.dt, weights=np.zeros_like(d.weights), t_end=t_end)
        y_unit = d.weight_response(self.dt, t_end=t_end)
        if y_free.shape[0] < n:
            raise LearningError(f"DMP rollout gave {y_free.shape[0]} samples for {n} control ticks")
        return y_free[:n], y_unit[:n]

    def trajectory(self, theta: Any) -> np.ndarray:
        """The DMP output ``y(t_i)`` (N, D) [rad] for a flat weight vector ``theta`` (D*M,) (Eqs. 20-23)."""
        w = self.dmp.with_theta(theta).weights  # validates shape and finiteness
        return self._y_free + self._y_unit @ w.T

    def paper_scales(self, s: float = 1.0) -> tuple[float, float]:
        """(a, b) of the paper's formula (:func:`auto_scales`) over the learned DoFs, with d(x_P) measured."""
        return auto_scales(self.q_lower, self.q_upper, self.d_center(), s)

    def d_center(self) -> float:
        """Distance [m] from x_P to the boundary of the double-support polygon at the start of the motion."""
        if self._d_center0 is None:
            self._settle()
        if self._d_center0 is None or not math.isfinite(self._d_center0):
            raise LearningError(
                "no support polygon after the blend to the motion's start pose (robot not standing)"
            )
        return self._d_center0

    # ------------------------------------------------------------------ simulation
    def _settle(self) -> float:
        """Reset to the nominal pose and blend to the motion's first targets; returns the start base height."""
        plant = self.plant
        plant.reset()
        z0 = plant.base_height()
        theta0 = self.robot.q_nominal[7:]
        start = self.reference[0].copy()
        start[self.dofs] = self._y_free[0]  # y(0) = y0 whatever the weights
        n = max(self.n_settle, 1)
        for k in range(self.n_settle):
            s = 0.5 - 0.5 * math.cos(math.pi * k / n)
            plant.set_targets((1.0 - s) * theta0 + s * start)
            plant.step(self.n_sub)
        if self._d_center0 is None:  # d(x_P) of the polygon the motion starts on (the same for every theta)
            data = plant.data
            loaded = np.repeat(data.sensordata[self._sensor_adr].reshape(len(SIDES), 4).sum(axis=1) > 0.0, 4)
            poly = _hull(data.site_xpos[self._sensor_sites[loaded], :2])
            self._d_center0 = math.nan if poly is None else float(poly.distance(poly.centre))
        return z0

    def evaluate(self, theta: Any) -> RolloutResult:
        """Play ``theta`` (D*M,) and score it; deterministic (same theta → bit-identical result)."""
        return self.run(theta, record=False)[0]

    def run(self, theta: Any, record: bool = False, full_length: bool = False) -> tuple[RolloutResult, Any]:
        """Play ``theta`` (D*M,); returns (result, log). With ``record`` the log is a per-tick record with
        the fields of :class:`wbc.metrics.RunLog` (else None). The rollout stops at a fall unless
        ``full_length``."""
        spec = self.spec
        y = self.trajectory(theta)  # (N, D)
        targets = self.reference.copy()
        targets[:, self.dofs] = y
        plant = self.plant
        data = plant.data
        z0 = self._settle()
        polygon: SupportPolygon | None = None
        pts_ref = np.zeros((self._sensor_sites.size, 2))
        n = self.t.size
        q_meas = np.empty((n, self.dofs.size))
        sum_sq, n_zmp = 0.0, 0
        min_margin = math.inf
        left_polygon = False
        fall_time: float | None = None
        left_time: float | None = None
        rec = _Record() if record else None
        n_done = 0
        adr, sites = self._sensor_adr, self._sensor_sites
        masks = self._loaded_masks
        key_ref: tuple[bool, bool] = (False, False)
        warning = data.warning[self._badqacc]  # a view: `.number` reads the live count
        for i in range(n):
            plant.set_targets(targets[i])
            plant.step(self.n_sub)
            n_done = i + 1
            q_meas[i] = data.qpos[self._qpos_dofs]
            # support polygon: hull of the sensor points of the feet carrying load, re-computed only when
            # that set of feet changes or one of its points moves (a foot lifts, lands, slips or tilts)
            forces = data.sensordata[adr]
            f = forces.tolist()
            key = (f[0] + f[1] + f[2] + f[3] > 0.0, f[4] + f[5] + f[6] + f[7] > 0.0)
            pts = data.site_xpos[sites, :2]
            if key != key_ref:
                stale = True
            elif not (key[0] or key[1]):
                stale = False
            else:  # the largest move of a loaded foot's points
                d = pts - pts_ref
                np.abs(d, out=d)
                stale = (
                    float((d if key[0] and key[1] else d[:4] if key[0] else d[4:]).max())
                    > POLYGON_RECOMPUTE_M
                )
            if stale:
                key_ref, pts_ref = key, pts
                polygon = _hull(pts_ref[masks[key]])
            total = float(forces.sum())  # the CoP of Eq. 1, as `Plant.cop` computes it
            zmp = None if total <= 1e-6 else forces @ pts / total
            margin = -math.inf
            if zmp is not None and polygon is not None:
                margin = polygon.distance(zmp)
                loaded = masks[key_ref]
                if margin < POLYGON_RECOMPUTE_M and not np.array_equal(pts[loaded], pts_ref[loaded]):
                    # near the edge the cached polygon's error (< 1 mm) matters: use the exact one
                    pts_ref = pts
                    polygon = _hull(pts_ref[loaded])
                    margin = polygon.distance(zmp) if polygon is not None else -math.inf
            if zmp is None or polygon is None:
                left_polygon = True
            else:
                dx = zmp - polygon.centre
                sum_sq += float(dx @ dx)
                n_zmp += 1
                if margin < spec.min_margin:
                    left_polygon = True
            if left_polygon and left_time is None:
                left_time = float(self.t[i])
            min_margin = min(min_margin, margin)
            if rec is not None:
                self._record(rec, i, targets[i], zmp, margin, polygon)
            diverged = warning.number > 0
            if fall_time is None and (
                diverged
                or data.qpos[2] < spec.fall_height_fraction * z0
                or _tilt_deg(data.qpos) > spec.fall_tilt_deg
                or not np.isfinite(data.qpos[2])
            ):
                fall_time = float(self.t[i])
                if not full_length or diverged:
                    break
        delta_zmp = sum_sq / n_zmp if n_zmp else math.nan  # Eq. 25
        t_done = self.t[:n_done]
        sel = self.t_kin <= t_done[-1] + 1e-12
        if sel.any() and n_done >= 2:
            q_at = np.stack(
                [np.interp(self.t_kin[sel], t_done, q_meas[:n_done, j]) for j in range(self.dofs.size)],
                axis=1,
            )
            err = q_at - self.q_kin[sel]
            delta_kin = float(np.mean(np.sum(err * err, axis=1)))  # Eq. 26
        else:
            delta_kin = math.nan
        fell = fall_time is not None
        r = (
            float(reward(delta_zmp, delta_kin, self.gamma, self.a, self.b))
            if math.isfinite(delta_zmp) and math.isfinite(delta_kin)
            else math.nan
        )
        result = RolloutResult(
            delta_zmp=float(delta_zmp),
            delta_kin=float(delta_kin),
            fell=fell,
            left_polygon=bool(left_polygon),
            min_margin=float(min_margin),
            reward=r,
            d_center=math.nan if self._d_center0 is None else float(self._d_center0),
            fall_time=fall_time,
            left_time=left_time,
        )
        return result, rec

    def _record(
        self, rec: _Record, i: int, target: np.ndarray, zmp: Any, margin: float, polygon: Any
    ) -> None:
        plant = self.plant
        q = plant.q()
        q_cmd = q.copy()
        q_cmd[7:] = target
        rec.t.append(float(self.t[i]))
        rec.q.append(q)
        rec.q_cmd.append(q_cmd)
        rec.theta_K.append(target.copy())
        rec.zmp.append(np.full(2, np.nan) if zmp is None else np.asarray(zmp, dtype=float))
        rec.cog.append(plant.p_world_com())
        rec.lam.append(math.nan)
        rec.phase.append(0)
        rec.margin.append(margin)
        rec.centre.append(np.full(2, np.nan) if polygon is None else polygon.centre.copy())
        rec.polygon.append(None if polygon is None else polygon.vertices.copy())
        rec.foot_height.append([plant.foot(s).points[:, 2].min() for s in SIDES])
