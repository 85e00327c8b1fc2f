"""The reference control-tick workload on the Unitree G1, as plain numpy data.

This module builds the workload of ``/work/shared/benchmarks/g1_tick_workload.md`` independently of any
controller library (it only needs numpy and pinocchio), so that every backend (ours, placo, mink, ...)
is fed exactly the same problem and checked with exactly the same criteria.  Import it from a script in
``benchmarks/`` (that directory is on ``sys.path`` when such a script runs)::

    import g1_workload as wl

    model = wl.build_model()                       # pinocchio, free-flyer root: nq 36, nv 35, 33.34 kg
    tg = wl.make_targets(wl.total_ticks(), model=model)
    samples = wl.run_interleaved({"a": tick_a, "b": tick_b})   # tick_x(k) performs one whole tick k
    stats = {name: wl.timing_stats(s) for name, s in samples.items()}

Model
    ``g1_29dof_rev_1_0.urdf`` from the ``example-robot-data`` wheel (``urdf_path()`` finds it inside the
    wheel's ``cmeel.prefix/share/example-robot-data/robots/g1_description/urdf/``), loaded with a
    free-flyer root: nq 36, nv 35, 29 revolute joints, total mass 33.34 kg.  Kinematics need no meshes:
    ``build_model()`` uses ``pinocchio.buildModelFromUrdf``; ``urdf_text_without_geometry()`` gives the
    URDF without ``<visual>``/``<collision>`` elements, for loaders that otherwise try to resolve the
    ``package://example-robot-data/...`` mesh paths (placo).

Configuration layout (pinocchio)
    ``q = [x, y, z, qx, qy, qz, qw, 29 joint angles]`` (quaternion x, y, z, w), ``v = [base linear (3),
    base angular (3), 29 joint velocities]`` with the base twist in the base (local) frame, as
    ``pinocchio.integrate`` expects.  ``JOINT_NAMES`` lists the 29 joints in URDF/pinocchio order (the
    order of ``q[7:]`` and ``v[6:]``): left leg (6), right leg (6), waist yaw/roll/pitch, left arm (7),
    right arm (7).

Start pose q0 (``q0()``)
    Pelvis at (0, 0, 0.75) m with identity orientation; hip pitch -0.2, knee +0.4, ankle pitch -0.2 rad on
    both legs; shoulder roll +0.25 rad left and -0.25 rad right; elbow +0.3 rad on both arms; every other
    joint 0.  Sign check (pinocchio forward kinematics, pelvis at 0.75 m): raising
    ``left_shoulder_roll_joint`` from 0 to +0.25 moves the left wrist from y = +0.149 to +0.196 m (outward,
    +y is the robot's left); lowering ``right_shoulder_roll_joint`` to -0.25 moves the right wrist from
    y = -0.149 to -0.196 m (outward).  So +0.25 left / -0.25 right puts both arms away from the body.

Tasks and costs (``COST_*``, ``DAMPING``)
    * CoM position, cost 10 (``COST_COM``), target ``p_world_com_target[k]``.
    * Left and right ``*_ankle_roll_link`` full 6-D pose, held at their q0 poses
      (``T_world_left_ankle_roll_link``, ``T_world_right_ankle_roll_link``, 4x4): either hard equality
      constraints (12 rows) or soft tasks with cost 100 (``COST_FOOT``) on position and orientation.
    * Posture over the 29 joints, cost 1 (``COST_POSTURE``), target ``q_posture_target[k]``.
    * Damping 1e-6 (``DAMPING``) on all 35 components of v.
    Costs are on the residual, so the Hessian scales with cost squared.  With dq = v * dt the tangent
    displacement of one tick and every task error taken with gain 1 (the step aims at the target), the
    QP of tick k, at the current configuration q, is::

        min_dq  sum_t cost_t**2 * ||J_t dq - e_t||**2  +  DAMPING * ||dq||**2
        s.t.    J_foot dq = e_foot                       (hard variant only, both feet, 12 rows)
                q_min - q_j  <=  dq_j  <=  q_max - q_j    (29 joints; base unbounded)
                -dt v_max    <=  dq_j  <=  dt v_max

        CoM:       J = d com / d v (world),  e = p_world_com_target[k] - com(q)
        foot pos:  J = linear rows of the LOCAL_WORLD_ALIGNED frame Jacobian,  e = p_target - p(q)
        foot rot:  J = angular rows of the WORLD (= LOCAL_WORLD_ALIGNED) frame Jacobian,
                   e = log3(R_target @ R(q).T)            (rotation error in the world frame)
        posture:   J = [0_{29x6} I_29],  e = q_posture_target[k] - q[7:]

    then ``q <- pinocchio.integrate(model, q, dq)``.  Written with v = dq / dt the same problem is
    ``min sum_t cost_t**2 ||J_t v - e_t/dt||**2 + DAMPING ||v||**2`` (the whole objective is scaled by
    dt**2, so the minimiser and the meaning of the damping do not change).  ``evaluate_run`` checks a
    trajectory against these targets and limits, whatever produced it.

Limits (``joint_limits(model)``)
    Joint position limits and joint velocity limits from the URDF (``model.lowerPositionLimit``,
    ``upperPositionLimit``, ``velocityLimit`` of the 29 joints); dt = 2 ms (``DT``).  The elbows are
    limited to [-1.0472, 2.0944] rad; velocity limits are 20-37 rad/s (0.04-0.074 rad per tick).

Moving targets (``make_targets``), tick k at t = k * dt
    * Arms: each of the 14 arm joints follows ``q0_j + A_j sin(2 pi f_j t + phi_j)`` with
      frequencies 0.5-0.7 Hz (``ARM_SINES``): shoulder pitch 0.4 rad at 0.6 Hz, shoulder roll 0.15 rad at
      0.7 Hz, shoulder yaw 0.3 rad at 0.55 Hz, elbow 1.5 rad at 0.5 Hz, wrist roll 0.5 rad at 0.65 Hz,
      wrist pitch 0.3 rad at 0.7 Hz, wrist yaw 0.3 rad at 0.6 Hz; phase 0 on the left arm, pi on the
      right arm (anti-phase) except the elbows, which are in phase.  All targets start at q0 (no jump at
      k = 0).  The elbow reference therefore swings over [0.3 - 1.5, 0.3 + 1.5] = [-1.2, 1.8] rad,
      beyond its -1.0472 rad lower limit whenever sin(.) < -0.898, i.e. in 14.5 % of each 2 s period
      (exactly 14.5 % of the timed ticks 200..6199, six whole periods); both elbows reach it together.
      All other arm references stay inside their limits.  The solved trajectory sits on the elbow limit
      in 14.3 % of the timed ticks (placo, and the numpy reference QP of placo_tick.py).
    * The other 15 joints (legs and waist) have q0 as posture target.
    * CoM: ``com(q0) + [0.01 sin(w t), 0.03 sin(w t), -0.01 (1 - cos(w t))]`` with w = 2 pi 0.25 rad/s:
      +-1 cm in x, +-3 cm in y and down to -2 cm in z at 0.25 Hz, starting at com(q0).
    * Feet: held at their q0 poses.

Timing protocol (``run_interleaved``, ``timing_stats``)
    One tick = set targets + update kinematics + build the problem + solve + integrate q.  Report median,
    p99, min and max in microseconds over 3 rounds x 2000 ticks after 200 warm-up ticks, with
    ``OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=MKL_NUM_THREADS=1`` (set them before numpy is imported: scripts
    call ``set_single_thread_env()`` first thing; running this module as ``__main__`` does it too).
    All configurations run in the same process, interleaved in blocks, see ``run_interleaved``.
"""

from __future__ import annotations

import os
import sys

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def set_single_thread_env() -> None:
    """Set OMP/OPENBLAS/MKL_NUM_THREADS=1 unless already set; effective only before numpy is imported."""
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")


if __name__ == "__main__":
    set_single_thread_env()

import gc  # noqa: E402
import importlib.metadata  # noqa: E402
import re  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Mapping  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

URDF_NAME = "g1_29dof_rev_1_0.urdf"
URDF_SUBPATH = Path("example-robot-data/robots/g1_description/urdf") / URDF_NAME

DT = 0.002  # s
COST_COM = 10.0
COST_FOOT = 100.0  # soft variant; the hard variant uses equality constraints
COST_POSTURE = 1.0
DAMPING = 1e-6  # on all 35 components of v (added to the Hessian diagonal)

TICKS = 2000
ROUNDS = 3
WARMUP = 200

TOTAL_MASS = 33.34114202  # kg, sum of the URDF link masses
NQ, NV, N_JOINTS = 36, 35, 29

JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint",
    "left_hip_roll_joint",
    "left_hip_yaw_joint",
    "left_knee_joint",
    "left_ankle_pitch_joint",
    "left_ankle_roll_joint",
    "right_hip_pitch_joint",
    "right_hip_roll_joint",
    "right_hip_yaw_joint",
    "right_knee_joint",
    "right_ankle_pitch_joint",
    "right_ankle_roll_joint",
    "waist_yaw_joint",
    "waist_roll_joint",
    "waist_pitch_joint",
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
)
joint_names = JOINT_NAMES  # alias
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}

FOOT_FRAMES: tuple[str, str] = ("left_ankle_roll_link", "right_ankle_roll_link")
ELBOW_JOINTS: tuple[str, str] = ("left_elbow_joint", "right_elbow_joint")

# Start pose: joint name -> angle (rad); joints not listed are 0.
Q0_JOINTS: dict[str, float] = {
    "left_hip_pitch_joint": -0.2,
    "left_knee_joint": 0.4,
    "left_ankle_pitch_joint": -0.2,
    "right_hip_pitch_joint": -0.2,
    "right_knee_joint": 0.4,
    "right_ankle_pitch_joint": -0.2,
    "left_shoulder_roll_joint": 0.25,  # + moves the left arm outward (+y)
    "right_shoulder_roll_joint": -0.25,  # - moves the right arm outward (-y)
    "left_elbow_joint": 0.3,
    "right_elbow_joint": 0.3,
}
PELVIS_HEIGHT = 0.75  # m

# Arm sinusoids: joint suffix -> (amplitude rad, frequency Hz, phase left, phase right).
ARM_SINES: dict[str, tuple[float, float, float, float]] = {
    "shoulder_pitch_joint": (0.4, 0.6, 0.0, np.pi),
    "shoulder_roll_joint": (0.15, 0.7, 0.0, np.pi),
    "shoulder_yaw_joint": (0.3, 0.55, 0.0, np.pi),
    "elbow_joint": (1.5, 0.5, 0.0, 0.0),  # 0.3 - 1.5 = -1.2 rad < -1.0472 rad limit, both elbows together
    "wrist_roll_joint": (0.5, 0.65, 0.0, np.pi),
    "wrist_pitch_joint": (0.3, 0.7, 0.0, np.pi),
    "wrist_yaw_joint": (0.3, 0.6, 0.0, np.pi),
}
ARM_JOINTS: tuple[str, ...] = tuple(f"{side}_{j}" for side in ("left", "right") for j in ARM_SINES)

COM_FREQUENCY = 0.25  # Hz
COM_AMPLITUDE = (0.01, 0.03, 0.02)  # m: +-x, +-y, depth of the dip in z


# --------------------------------------------------------------------------------------------- model


def urdf_path() -> Path:
    """Path of ``g1_29dof_rev_1_0.urdf`` inside the installed example-robot-data wheel.

    Looks in the files of the ``example-robot-data`` distribution, then for
    ``cmeel.prefix/share/example-robot-data/...`` (or ``share/example-robot-data/...``) under the
    ``sys.path`` entries and ``sys.prefix``.  The environment variable ``G1_URDF`` overrides the search.
    """
    env = os.environ.get("G1_URDF")
    if env:
        return Path(env)
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        for f in dist.files or ():
            if f.name == URDF_NAME and "g1_description" in f.parts:
                p = Path(str(dist.locate_file(f)))
                if p.is_file():
                    return p
    except importlib.metadata.PackageNotFoundError:
        pass
    roots = [Path(p) for p in sys.path if p] + [Path(sys.prefix)]
    for root in roots:
        for base in (root, *root.parents[:3]):
            for cand in (base / "cmeel.prefix" / "share" / URDF_SUBPATH, base / "share" / URDF_SUBPATH):
                if cand.is_file():
                    return cand
    raise FileNotFoundError(f"{URDF_NAME} not found: install the example-robot-data wheel or set G1_URDF")


def urdf_text_without_geometry(path: Path | str | None = None) -> str:
    """The URDF text with every ``<visual>`` and ``<collision>`` element removed (no mesh to resolve)."""
    text = Path(path or urdf_path()).read_text()
    text = re.sub(r"<visual\b.*?</visual>", "", text, flags=re.S)
    return re.sub(r"<collision\b.*?</collision>", "", text, flags=re.S)


def build_model():
    """Pinocchio model of the G1 with a free-flyer root (nq 36, nv 35); checks the joint order."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(urdf_path()), pin.JointModelFreeFlyer())
    names = tuple(model.names[2:])
    if (model.nq, model.nv) != (NQ, NV) or names != JOINT_NAMES:
        raise RuntimeError(f"unexpected G1 model: nq={model.nq} nv={model.nv} joints={names}")
    return model


def joint_limits(model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q_min, q_max, v_max) of the 29 joints, from the URDF (rad, rad, rad/s)."""
    return (
        np.array(model.lowerPositionLimit[7:], dtype=float),
        np.array(model.upperPositionLimit[7:], dtype=float),
        np.array(model.velocityLimit[6:], dtype=float),
    )


def q0_joints() -> np.ndarray:
    """The 29 joint angles of the start pose, in ``JOINT_NAMES`` order."""
    q = np.zeros(N_JOINTS)
    for name, value in Q0_JOINTS.items():
        q[JOINT_INDEX[name]] = value
    return q


def q0(model=None) -> np.ndarray:
    """Start configuration as a pinocchio q (36,): pelvis at z = 0.75 m, quaternion (x,y,z,w) = (0,0,0,1)."""
    q = np.zeros(NQ)
    q[2] = PELVIS_HEIGHT
    q[6] = 1.0
    q[7:] = q0_joints()
    if model is not None and model.nq != NQ:
        raise ValueError(f"model.nq = {model.nq}, expected {NQ}")
    return q


def com_and_feet(model, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(com (3,), T_world_left_ankle_roll_link (4,4), T_world_right_ankle_roll_link (4,4)) at q."""
    import pinocchio as pin

    data = model.createData()
    com = np.array(pin.centerOfMass(model, data, q))
    pin.updateFramePlacements(model, data)
    feet = [np.array(data.oMf[model.getFrameId(f)].homogeneous) for f in FOOT_FRAMES]
    return com, feet[0], feet[1]


# ------------------------------------------------------------------------------------------- targets


@dataclass(frozen=True)
class Targets:
    """Precomputed targets of the workload, plain numpy (tick k is at time ``t[k] = k * dt``)."""

    dt: float
    t: np.ndarray  # (n,)
    q0: np.ndarray  # (36,) pinocchio q
    q_posture_target: np.ndarray  # (n, 29)
    p_world_com_target: np.ndarray  # (n, 3)
    p_world_com0: np.ndarray  # (3,) CoM at q0
    T_world_left_ankle_roll_link: np.ndarray  # (4, 4) at q0
    T_world_right_ankle_roll_link: np.ndarray  # (4, 4) at q0
    q_min: np.ndarray  # (29,)
    q_max: np.ndarray  # (29,)
    v_max: np.ndarray  # (29,)

    @property
    def n_ticks(self) -> int:
        return len(self.t)

    @property
    def foot_targets(self) -> dict[str, np.ndarray]:
        left, right = FOOT_FRAMES
        return {left: self.T_world_left_ankle_roll_link, right: self.T_world_right_ankle_roll_link}


def arm_posture_targets(t: np.ndarray) -> np.ndarray:
    """Posture targets (len(t), 29): the arm sinusoids around q0, q0 for the legs and waist."""
    q = np.tile(q0_joints(), (len(t), 1))
    for side_i, side in enumerate(("left", "right")):
        for suffix, (amp, freq, phase_left, phase_right) in ARM_SINES.items():
            phase = (phase_left, phase_right)[side_i]
            q[:, JOINT_INDEX[f"{side}_{suffix}"]] += amp * np.sin(2.0 * np.pi * freq * t + phase)
    return q


def com_targets(t: np.ndarray, com0: np.ndarray) -> np.ndarray:
    """CoM targets (len(t), 3): +-1 cm x, +-3 cm y, down to -2 cm z at 0.25 Hz around com0."""
    w = 2.0 * np.pi * COM_FREQUENCY
    ax, ay, dz = COM_AMPLITUDE
    offset = np.stack([ax * np.sin(w * t), ay * np.sin(w * t), -0.5 * dz * (1.0 - np.cos(w * t))], axis=1)
    return com0[None, :] + offset


def make_targets(n_ticks: int, dt: float = DT, model=None) -> Targets:
    """Precompute the targets of ticks 0..n_ticks-1 (see the module docstring)."""
    model = model if model is not None else build_model()
    t = np.arange(n_ticks) * dt
    qs = q0(model)
    com0, t_left, t_right = com_and_feet(model, qs)
    q_min, q_max, v_max = joint_limits(model)
    return Targets(
        dt=dt,
        t=t,
        q0=qs,
        q_posture_target=np.ascontiguousarray(arm_posture_targets(t)),
        p_world_com_target=np.ascontiguousarray(com_targets(t, com0)),
        p_world_com0=com0,
        T_world_left_ankle_roll_link=t_left,
        T_world_right_ankle_roll_link=t_right,
        q_min=q_min,
        q_max=q_max,
        v_max=v_max,
    )


def total_ticks(ticks: int = TICKS, rounds: int = ROUNDS, warmup: int = WARMUP) -> int:
    """Number of targets ``run_interleaved`` consumes per configuration."""
    return warmup + rounds * ticks


def reference_beyond_limits(tg: Targets, ks: np.ndarray | slice | None = None) -> float:
    """Fraction of ticks whose posture reference is outside a joint position limit (any joint)."""
    q = tg.q_posture_target if ks is None else tg.q_posture_target[ks]
    return float(np.mean(np.any((q < tg.q_min) | (q > tg.q_max), axis=1)))


# ---------------------------------------------------------------------------------------- checking


def evaluate_run(
    model,
    q_after: np.ndarray,
    tg: Targets,
    ks: np.ndarray | None = None,
    q_before: np.ndarray | None = None,
    limit_tol: float = 1e-6,
) -> dict:
    """Correctness figures of a trajectory, independent of the library that produced it.

    ``q_after[i]`` is the configuration after tick ``ks[i]`` (default ks = 0..len-1); ``q_before`` (same
    shape, optional) is the configuration before that tick, for the velocity check.  The CoM error of
    tick k compares com(q after tick k) with ``p_world_com_target[k]`` (the target the tick aimed at).
    """
    import pinocchio as pin

    ks = np.arange(len(q_after)) if ks is None else np.asarray(ks)
    data = model.createData()
    fids = [model.getFrameId(f) for f in FOOT_FRAMES]
    t_ref = [tg.T_world_left_ankle_roll_link, tg.T_world_right_ankle_roll_link]
    drift_p = drift_r = 0.0
    com_err = np.empty((len(ks), 3))
    for i, q in enumerate(q_after):
        com = pin.centerOfMass(model, data, q)
        pin.updateFramePlacements(model, data)
        com_err[i] = com - tg.p_world_com_target[ks[i]]
        for fid, ref in zip(fids, t_ref, strict=True):
            m = data.oMf[fid]
            drift_p = max(drift_p, float(np.linalg.norm(m.translation - ref[:3, 3])))
            drift_r = max(drift_r, float(np.linalg.norm(pin.log3(ref[:3, :3].T @ m.rotation))))
    qj = q_after[:, 7:]
    violation = np.maximum(np.maximum(tg.q_min - qj, qj - tg.q_max), 0.0)
    at_limit = (qj <= tg.q_min + limit_tol) | (qj >= tg.q_max - limit_tol)
    elbows = [JOINT_INDEX[j] for j in ELBOW_JOINTS]
    out = {
        "ticks": int(len(ks)),
        "max_foot_drift_m": drift_p,
        "max_foot_drift_rad": drift_r,
        "com_rms_error_m": float(np.sqrt(np.mean(np.sum(com_err**2, axis=1)))),
        "com_rms_error_xyz_m": [float(v) for v in np.sqrt(np.mean(com_err**2, axis=0))],
        "com_max_error_m": float(np.max(np.linalg.norm(com_err, axis=1))),
        "max_limit_violation_rad": float(np.max(violation)),
        "limit_active_fraction": float(np.mean(np.any(at_limit, axis=1))),
        "elbow_limit_active_fraction": float(np.mean(np.any(at_limit[:, elbows], axis=1))),
        "reference_beyond_limit_fraction": reference_beyond_limits(tg, ks),
    }
    if q_before is not None:
        dq = np.array([pin.difference(model, a, b) for a, b in zip(q_before, q_after, strict=True)])
        out["max_velocity_ratio"] = float(np.max(np.abs(dq[:, 6:]) / (tg.dt * tg.v_max)))
    return out


# ------------------------------------------------------------------------------------------- timing


def timing_stats(samples_us) -> dict[str, float]:
    """{median_us, p99_us, min_us, max_us} of per-tick durations in microseconds."""
    s = np.asarray(samples_us, dtype=float)
    return {
        "median_us": float(np.median(s)),
        "p99_us": float(np.percentile(s, 99)),
        "min_us": float(np.min(s)),
        "max_us": float(np.max(s)),
    }


def run_interleaved(
    configs: Mapping[str, Callable[[int], object]],
    ticks: int = TICKS,
    rounds: int = ROUNDS,
    warmup: int = WARMUP,
    block: int = 100,
    disable_gc: bool = True,
) -> dict[str, np.ndarray]:
    """Time every configuration, interleaved, in this process; returns per-tick durations in us.

    ``configs[name](k)`` performs one whole tick with tick index k (targets of tick k), each
    configuration keeping its own state.  Each configuration first runs the warm-up ticks
    k = 0..warmup-1 (untimed), then ``rounds`` x ``ticks`` timed ticks k = warmup..warmup+rounds*ticks-1,
    so its trajectory is continuous (make the targets with ``total_ticks(ticks, rounds, warmup)``).  The
    timed ticks are run in blocks of ``block`` ticks, cycling through the configurations, and the order of
    the configurations is rotated at every block, so slow drifts of the machine (frequency, a noisy
    neighbour on shared cores) hit all configurations alike.  Each tick is timed on its own with
    ``time.perf_counter_ns``; the garbage collector is disabled while timing (``disable_gc``).

    Run with ``OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=MKL_NUM_THREADS=1`` (``set_single_thread_env()``
    before numpy is imported).
    """
    names = list(configs)
    fns = [configs[n] for n in names]
    n_timed = rounds * ticks
    out = {n: np.empty(n_timed) for n in names}
    perf = time.perf_counter_ns
    for start in range(0, warmup, block):
        for fn in fns:
            for k in range(start, min(warmup, start + block)):
                fn(k)
    gc_was_enabled = gc.isenabled()
    gc.collect()
    if disable_gc:
        gc.disable()
    try:
        for b, start in enumerate(range(0, n_timed, block)):
            stop = min(n_timed, start + block)
            shift = b % len(names)
            for i in list(range(shift, len(names))) + list(range(shift)):
                fn, buf = fns[i], out[names[i]]
                for j in range(start, stop):
                    t0 = perf()
                    fn(warmup + j)
                    buf[j] = perf() - t0
    finally:
        if gc_was_enabled:
            gc.enable()
    return {n: s * 1e-3 for n, s in out.items()}


def format_table(
    stats: Mapping[str, Mapping[str, float]], reference: Mapping[str, tuple] | None = None
) -> str:
    """Markdown table of ``timing_stats`` results; ``reference[name] = (median, p99)`` adds columns."""
    head = "| config | median us | p99 us | min us | max us |"
    sep = "|---|---:|---:|---:|---:|"
    if reference:
        head += " ref median | ref p99 |"
        sep += "---:|---:|"
    rows = [head, sep]
    for name, s in stats.items():
        row = f"| {name} | {s['median_us']:.1f} | {s['p99_us']:.1f} | {s['min_us']:.1f} | {s['max_us']:.1f} |"
        if reference:
            ref = reference.get(name)
            row += f" {ref[0]} | {ref[1]} |" if ref else " | |"
        rows.append(row)
    return "\n".join(rows)


def _main() -> None:
    model = build_model()
    tg = make_targets(total_ticks(), model=model)
    mass = sum(inertia.mass for inertia in model.inertias)
    print(f"urdf: {urdf_path()}")
    print(f"nq {model.nq}  nv {model.nv}  joints {len(JOINT_NAMES)}  mass {mass:.2f} kg")
    print(f"com(q0) = {np.round(tg.p_world_com0, 4)}")
    for name, t in tg.foot_targets.items():
        print(f"{name} at q0: p = {np.round(t[:3, 3], 4)}")
    elbow = tg.q_posture_target[:, JOINT_INDEX["left_elbow_joint"]]
    print(f"elbow reference in [{elbow.min():.3f}, {elbow.max():.3f}] rad, limit {tg.q_min[18]:.4f}")
    timed = slice(WARMUP, None)
    frac = reference_beyond_limits(tg, timed)
    print(f"reference beyond a position limit: {100 * frac:.2f} % of the timed ticks")
    d = tg.p_world_com_target - tg.p_world_com0
    print(f"CoM offset range: min {np.round(d.min(0), 4)}  max {np.round(d.max(0), 4)}")


if __name__ == "__main__":
    _main()
