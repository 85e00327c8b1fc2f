"""Refine a stabilized imitation with a DMP and PoWER (paper Section IV, Eqs. 20-26).

What is fitted. One DMP (Eqs. 20-23, M = ``n_basis`` Gaussians) over the learned DoFs, fitted to the
run's *commanded servo targets* ``q_cmd[:, 7:]``: they are what the robot actually played during the
stabilized imitation (the balance controller's output), the trajectory that, played back through the same
position servos, reproduces the stable motion; the measured angles lag them by the servo dynamics, so
fitting those would make the replay lag twice. ``tau`` is the segment's duration and ``g`` the human's final
configuration (paper: "set to the final human joint configuration"): ``theta_mocap`` interpolated at the
end of the segment, which is ``theta_mocap[-1]`` when the run covers the whole clip. The weights are by
default the least-squares fit of the DMP's integrated output to that trajectory (``regression="trajectory"``
of :meth:`~wbc.learning.dmp.DMP.fit`), not the paper's LWR (``regression="lwr"``): issue #7 asks the initial
primitive to reproduce the stabilized run to 1e-2 rad RMS per DoF with M = 30, which on 2 s of the waving
clip only this fit does (0.0095 rad worst DoF; LWR 0.026). On the 0.75-s segment the clip's learning tests
use, both do (0.0004 and 0.0032 rad).

Long runs (``segment_seconds``, ``wbc learn --segment-seconds S``). M Gaussians cannot follow more than about
``M / (2 tau)`` Hz: one M = 30 DMP over the whole 25-s waving clip reproduces it only to 0.44 rad. A
:class:`~wbc.learning.sequence.DMPSequence` chains primitives of at most S seconds, each exactly Eqs. 20-23
with M = ``n_basis`` basis functions, fitted one after the other from the previous one's rollout end state;
with S = 1 s it reproduces the whole clip to 0.0035 rad worst DoF (K = 26 primitives). PoWER then explores
and updates all K·M weights per DoF as one parameter vector (the exploration profile below is applied
per primitive and normalised over the whole run); a primitive starts where the one before ends in every
rollout, so a candidate stays continuous. The default stays one DMP: PoWER learns from short stable segments
(the paper's, and the 0.75-2.5 s ones of the tests), which one M = 30 primitive already reproduces to
< 1e-2 rad, and a sequence multiplies the number of parameters PoWER explores by K.

Exploration (the only free parameter of PoWER besides the reward). Per DoF ``d`` a joint-space standard
deviation ``sigma_d = sigma * range_d * l / (l + |J_CoG,xy[:, d]|)`` [rad]: a fraction ``sigma`` of the
joint's range, shrunk for DoFs with more authority over the centre of gravity (``|J_CoG,xy[:, d]|`` [m/rad]
the horizontal CoG Jacobian column at the nominal pose, ``l = 0.02 m/rad``; on G1 this keeps about 55 % for
a shoulder pitch, 90 % for an elbow and 25 % for waist roll/pitch; default ``sigma = 0.005``, i.e. about
0.016 rad for a G1 shoulder), as the paper sets "different exploration
noise for every degree of freedom, reflecting the fact that some degrees of freedom affect the stability
significantly more than others". In weight space the noise of basis ``i`` is ``sigma_d * p_i`` with
``p_i`` proportional to ``1 / c_i``: Eq. (22) multiplies the forcing term by the phase ``x``, which decays
from 1 to 0.01, so equal weight noise would explore 100 times less at the end of the movement than at its
start; ``p`` is normalised so that the joint-space deviation it induces has an RMS of ``sigma_d`` over the
movement (computed from the DMP's exact linear response).

Reward (Eq. 24) with the user's gamma; ``a = s_a / d(x_P)²`` and ``b = s_b / ||q_max - q_min||²`` from
:func:`~wbc.learning.power.auto_scales` (``d(x_P)`` measured on the double-support polygon, joint limits of
the learned DoFs). The paper chooses a and b "so that the values of Delta_ZMP and Delta_KIN are in the same
range". With one common s the two normalised errors differ by orders of magnitude on G1 (the ZMP sits a
quarter of d(x_P) off centre while the joints are off by ~1 % of their range), which makes one of the two
terms of Eq. (24) flat. So by default (``scales="initial"``) s is chosen per term such that
``a * Delta_ZMP = b * Delta_KIN = 1`` for the initial primitive: each term starts at half its weight and
halving either error raises the reward by a comparable amount, and gamma alone sets the trade-off.
``scales="paper"`` uses one common ``s`` (the geometric mean of the two, so their product is 1).

Rollouts that fall or leave the support polygon (see :mod:`wbc.learning.rollout`) are discarded
(``valid_mask`` of PoWER) and counted; the initial primitive must pass the same test, or nothing can be
learned and :func:`learn` says so at once. Importance sampling keeps the ``n_best`` (default: one
iteration's worth) best rollouts seen so far. Candidates are sampled in the main process from one seeded Generator and evaluated in order, so results
are identical for any number of workers and any backend. After every iteration the mean ``theta`` is
played once (noise-free) and logged; the learned primitive is the valid mean with the highest reward.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from wbc.choices import BACKENDS, DEFAULT_REGRESSION, DEFAULT_SIGMA, REGRESSION_CHOICES, SCALES
from wbc.errors import LearningError
from wbc.jsonio import jsonable
from wbc.learning.dmp import DMP
from wbc.learning.power import PoWER, auto_scales, reward
from wbc.learning.rollout import Rollout, RolloutResult, RolloutSpec, RunData, load_run
from wbc.learning.sequence import DMPSequence, load_dmp

__all__ = [
    "BACKENDS",
    "DEFAULT_REGRESSION",
    "DEFAULT_SIGMA",
    "LearningInterrupted",
    "default_exploration",
    "exploration_profile",
    "fit_initial_dmp",
    "learn",
    "play",
    "resolve_dofs",
]

log = logging.getLogger(__name__)

#: CoG-authority length scale l [m/rad] of :func:`default_exploration`.
COG_AUTHORITY_SCALE = 0.02
CHECKPOINT = "checkpoint.json"
_CKPT_FORMAT = "wbc.learning.checkpoint"
_CKPT_VERSION = 1


class LearningInterrupted(LearningError):
    """Learning was stopped by SIGINT; the last completed iteration's checkpoint is kept."""


# ---------------------------------------------------------------------- set-up helpers
def resolve_dofs(robot: Any, dofs: str | Sequence[str]) -> np.ndarray:
    """Joint indices (D,) for ``"upper"`` (the config's upper body), ``"all"``, a group name of the robot
    config (e.g. ``"left_leg"``), or joint names (a comma-separated string or a sequence)."""
    if isinstance(dofs, str):
        key = dofs.strip()
        if key == "upper":
            names: Sequence[str] = robot.config.upper_body
        elif key == "all":
            names = robot.joint_names
        elif key in robot.config.groups:
            names = robot.config.groups[key]
        else:
            names = [n.strip() for n in key.split(",") if n.strip()]
    else:
        names = list(dofs)
    if not names:
        raise LearningError(
            f"no DoFs selected by {dofs!r}; valid choices: upper, all, a group name "
            f"({', '.join(robot.config.groups)}) or a comma-separated list of joint names"
        )
    unknown = [n for n in names if n not in robot.joint_index]
    if unknown:
        raise LearningError(
            f"unknown joint(s) {unknown} in dofs={dofs!r}; valid choices: upper, all, a group name "
            f"({', '.join(robot.config.groups)}) or joint names of {robot.config.name}: {list(robot.joint_names)}"
        )
    if len(set(names)) != len(names):
        raise LearningError(f"dofs={dofs!r} lists a joint twice")
    return np.array([robot.joint_index[n] for n in names], dtype=int)


def _segment_seconds(value: Any) -> float | None:
    """``segment_seconds`` normalised: None (one DMP) for None or 0, else a positive finite float [s]."""
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise LearningError(
            f"segment_seconds must be a number of seconds (0 or None: one DMP over the whole run), got {value!r}"
        ) from exc
    if not math.isfinite(v) or v < 0.0:
        raise LearningError(f"segment_seconds must be > 0 (or 0 / None: one DMP over the whole run), got {v}")
    return None if v == 0.0 else v


def fit_initial_dmp(
    run: RunData,
    dofs: np.ndarray,
    n_basis: int = 30,
    regression: str = DEFAULT_REGRESSION,
    segment_seconds: float | None = None,
) -> DMP | DMPSequence:
    """Eqs. (20)-(23) fitted to the commanded targets ``q_cmd[:, dofs]`` (N, D) of the run with
    ``regression`` (``"trajectory"``, ``"lwr"`` or ``"ls"``, see :meth:`DMP.fit`); ``tau`` = duration [s],
    ``g`` = the human's configuration at the end of the segment [rad]. ``segment_seconds`` None or 0: one
    DMP with M = ``n_basis``; > 0: a :class:`~wbc.learning.sequence.DMPSequence` of primitives of at most
    that many seconds, M = ``n_basis`` each, the last one converging to ``g``."""
    seg = _segment_seconds(segment_seconds)
    goal = np.array([np.interp(run.t[-1], run.t_mocap, run.theta_mocap[:, j]) for j in dofs])
    t, y = run.t - run.t[0], run.q_cmd[:, dofs]
    if seg is None:
        return DMP.fit(t, y, goal=goal, n_basis=n_basis, regression=regression)
    return DMPSequence.fit(t, y, goal, n_basis, segment_seconds=seg, regression=regression)


def default_exploration(robot: Any, dofs: np.ndarray, sigma: float = DEFAULT_SIGMA) -> np.ndarray:
    """Per-DoF joint-space exploration std (D,) [rad]: ``sigma * range_d * l / (l + |J_CoG,xy[:, d]|)``."""
    import pinocchio as pin

    q = robot.q_nominal
    jac = pin.jacobianCenterOfMass(robot.model, robot.data, q)  # (3, nv) [m/rad]
    authority = np.linalg.norm(jac[:2, 6:], axis=0)[dofs]  # (D,)
    span = (robot.q_upper - robot.q_lower)[dofs]
    return sigma * span * COG_AUTHORITY_SCALE / (COG_AUTHORITY_SCALE + authority)


def exploration_profile(dmp: DMP | DMPSequence, dt: float, duration: float) -> np.ndarray:
    """Per-basis weight-noise factors p (M,) [1]: ``p_i ∝ 1 / c_i``, scaled so that i.i.d. weight noise
    ``N(0, p_i²)`` moves the DMP output (Eqs. 20-22) by 1 rad RMS over ``[0, duration]``. For a
    :class:`~wbc.learning.sequence.DMPSequence` the same over all K·M weights (each primitive's
    ``1 / c_i``, one normalisation over the whole chain)."""
    y_unit = dmp.weight_response(dt, t_end=duration)  # (N, M): response to each unit weight
    p = 1.0 / dmp.centers
    std = np.sqrt((y_unit**2) @ (p**2))  # (N,) induced std [rad] per unit sigma
    rms = float(np.sqrt(np.mean(std**2)))
    if not rms > 0.0:
        raise LearningError("the DMP does not respond to its weights (zero-length movement?)")
    return p / rms


def _compute_scales(rollout: Rollout, r0: RolloutResult, mode: str) -> dict[str, Any]:
    a0, b0 = rollout.paper_scales(1.0)
    dz, dk = r0.delta_zmp, r0.delta_kin
    ok = math.isfinite(dz) and math.isfinite(dk) and dz > 0.0 and dk > 0.0
    if not ok:
        log.warning(
            "initial Delta_ZMP = %s m², Delta_KIN = %s rad²: cannot balance the reward scales; using s = 1",
            dz,
            dk,
        )
        s_a = s_b = 1.0
    elif mode == "initial":
        s_a, s_b = 1.0 / (a0 * dz), 1.0 / (b0 * dk)
    else:
        s_a = s_b = 1.0 / math.sqrt(a0 * dz * b0 * dk)
    a = auto_scales(rollout.q_lower, rollout.q_upper, rollout.d_center(), s_a)[0]
    b = auto_scales(rollout.q_lower, rollout.q_upper, rollout.d_center(), s_b)[1]
    return {"mode": mode, "a": a, "b": b, "s_a": s_a, "s_b": s_b, "d_center_m": rollout.d_center()}


# ---------------------------------------------------------------------- evaluators
_WORKER: Rollout | None = None


def _worker_init(spec: RolloutSpec) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process handles Ctrl-C
    global _WORKER
    _WORKER = Rollout(spec)


def _worker_eval(theta: np.ndarray) -> RolloutResult:
    if _WORKER is None:
        raise LearningError("rollout worker used before its initializer ran")
    return _WORKER.evaluate(theta)


class _SerialEvaluator:
    def __init__(self, rollout: Rollout):
        self.rollout = rollout

    def evaluate(self, thetas: np.ndarray) -> list[RolloutResult]:
        return [self.rollout.evaluate(th) for th in thetas]

    def close(self, abort: bool = False) -> None:
        pass


class _ProcessEvaluator:
    def __init__(self, spec: RolloutSpec, workers: int):
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
        self.pool = ctx.Pool(workers, initializer=_worker_init, initargs=(spec,))

    def evaluate(self, thetas: np.ndarray) -> list[RolloutResult]:
        return self.pool.map_async(_worker_eval, list(thetas), chunksize=1).get(timeout=24 * 3600)

    def close(self, abort: bool = False) -> None:
        if abort:
            self.pool.terminate()
        else:
            self.pool.close()
        self.pool.join()


class _RayWorker:
    def __init__(self, spec: RolloutSpec):
        self.rollout = Rollout(spec)

    def evaluate(self, theta: np.ndarray) -> RolloutResult:
        return self.rollout.evaluate(theta)


class _RayEvaluator:
    def __init__(self, spec: RolloutSpec, workers: int):
        try:
            import ray
        except ImportError as exc:
            raise LearningError(
                "backend 'ray' needs the optional dependency ray (pip install 'wbc-imitate[ray]'); "
                f"valid backends without it: process, serial ({exc})"
            ) from exc
        self.ray = ray
        self.own = not ray.is_initialized()
        if self.own:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        actor = ray.remote(num_cpus=1)(_RayWorker)
        self.actors = [actor.remote(spec) for _ in range(workers)]

    def evaluate(self, thetas: np.ndarray) -> list[RolloutResult]:
        n = len(self.actors)
        refs = [self.actors[i % n].evaluate.remote(th) for i, th in enumerate(thetas)]
        return list(self.ray.get(refs))

    def close(self, abort: bool = False) -> None:
        for a in self.actors:
            self.ray.kill(a)
        if self.own:
            self.ray.shutdown()


def _make_evaluator(backend: str, workers: int, spec: RolloutSpec, rollout: Rollout) -> Any:
    if backend == "serial" or (backend == "process" and workers == 1):
        return _SerialEvaluator(rollout)  # a pool of one worker buys nothing
    if backend == "process":
        return _ProcessEvaluator(spec, workers)
    return _RayEvaluator(spec, workers)


# ---------------------------------------------------------------------- SIGINT and files
class _StopFlag:
    """First SIGINT: finish the current iteration, checkpoint, stop. Second SIGINT: abandon it now."""

    def __init__(self) -> None:
        self.requested = False


@contextlib.contextmanager
def _sigint_guard() -> Iterator[_StopFlag]:
    flag = _StopFlag()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, frame: Any) -> None:
        if flag.requested:
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt
        flag.requested = True
        log.warning("interrupt: stopping after the current iteration (Ctrl-C again to abandon it)")

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _reward(res: RolloutResult, gamma: float, scale: dict[str, Any]) -> float:
    if not (math.isfinite(res.delta_zmp) and math.isfinite(res.delta_kin)):
        return math.nan
    return float(reward(res.delta_zmp, res.delta_kin, gamma, scale["a"], scale["b"]))


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


# ---------------------------------------------------------------------- learning
def _check_int(name: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
        raise LearningError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


def _entry(k: int, res: RolloutResult, discarded: int, cand: Sequence[RolloutResult]) -> dict[str, Any]:
    valid = [c.reward for c in cand if c.valid]
    return jsonable(
        {
            "iteration": k,
            "reward": res.reward,
            "delta_kin": res.delta_kin,
            "delta_zmp": res.delta_zmp,
            "discarded": discarded,
            "valid": res.valid,
            "fell": res.fell,
            "min_margin_m": res.min_margin,
            "candidates_mean_reward": float(np.mean(valid)) if valid else None,
            "candidates_best_reward": float(np.max(valid)) if valid else None,
        }
    )


def learn(
    run_dir: str | Path,
    iterations: int,
    rollouts: int,
    gamma: float,
    out: str | Path,
    workers: int = 1,
    backend: str = "process",
    seed: int = 0,
    resume: bool = False,
    dofs: str | Sequence[str] = "upper",
    n_basis: int = 30,
    sigma: float = DEFAULT_SIGMA,
    progress: bool = True,
    *,
    n_best: int | None = None,
    sigma_decay: float = 1.0,
    scales: str = "initial",
    robot: str | None = None,
    min_margin: float = 1e-9,
    regression: str = DEFAULT_REGRESSION,
    segment_seconds: float | None = None,
) -> dict[str, Any]:
    """Learn a stable DMP from an imitation run with PoWER; returns the content of ``out/learning.json``.

    ``run_dir`` a ``wbc imitate`` output; ``iterations`` PoWER iterations (total, also on resume);
    ``rollouts`` candidates per iteration; ``gamma`` in [0, 1] the weight of stability in Eq. (24);
    ``workers`` parallel rollouts with ``backend`` ``"process"`` (multiprocessing, forkserver/spawn),
    ``"serial"`` or ``"ray"``; ``seed`` of the one Generator that samples the candidates; ``resume``
    continue from ``out/checkpoint.json``; ``dofs`` the learned joints (see :func:`resolve_dofs`); ``n_basis``
    M of Eq. (22); ``sigma`` exploration as a fraction of each joint's range (see the module docstring);
    ``n_best`` rollouts kept for importance sampling (default ``rollouts``); ``sigma_decay`` per iteration;
    ``scales`` ``"initial"`` or ``"paper"`` (module docstring); ``robot`` name or config path (default:
    the run's robot); ``min_margin`` [m] a rollout whose measured ZMP comes closer than this to the support
    polygon's boundary has left it (default 1 nm: the sensor CoP reaches the boundary only when the feet
    tip about an edge; a negative value accepts tipping and discards only falls and flight); ``regression``
    how the initial DMP is fitted (:func:`fit_initial_dmp`: ``"trajectory"``, or the paper's ``"lwr"``);
    ``segment_seconds`` None/0 (default) one DMP over the run, > 0 a chain of primitives of at most that
    long with ``n_basis`` each (:class:`~wbc.learning.sequence.DMPSequence`, learned as one parameter
    vector). The initial
    primitive must be stable by the same rule, else :class:`LearningError` (nothing could be learned). Writes ``learning.json``, ``dmp.json``, ``timings.json``, ``checkpoint.json`` and
    PNG figures to ``out``. Raises :class:`LearningInterrupted` on SIGINT: the first one finishes and
    checkpoints the current iteration, a second one abandons it (the previous checkpoint stays).
    ``backend="process"`` with ``workers=1`` evaluates in this process (a pool of one buys nothing); with
    more workers the calling script needs the usual ``if __name__ == "__main__":`` guard of multiprocessing.
    """
    from wbc.model import RobotModel

    iterations = _check_int("iterations", iterations, 1)
    rollouts = _check_int("rollouts", rollouts, 1)
    workers = _check_int("workers", workers, 1)
    seed = _check_int("seed", seed, 0)
    n_basis = _check_int("n_basis", n_basis, 2)
    n_best_v = rollouts if n_best is None else _check_int("n_best", n_best, 1)
    try:
        gamma_v = float(gamma)
        sigma_v = float(sigma)
        decay_v = float(sigma_decay)
        margin_v = float(min_margin)
    except (TypeError, ValueError) as exc:
        raise LearningError(f"gamma, sigma, sigma_decay and min_margin must be numbers ({exc})") from exc
    if math.isnan(margin_v):
        raise LearningError("min_margin must be a number of metres (negative: accept tipping), got NaN")
    if not 0.0 <= gamma_v <= 1.0:
        raise LearningError(f"gamma must be in [0, 1] (0: fidelity only, 1: stability only), got {gamma_v}")
    if not (math.isfinite(sigma_v) and sigma_v > 0.0):
        raise LearningError(f"sigma (fraction of the joint range) must be > 0, got {sigma_v}")
    if not 0.0 < decay_v <= 1.0:
        raise LearningError(f"sigma_decay must be in (0, 1], got {decay_v}")
    if backend not in BACKENDS:
        raise LearningError(f"unknown backend {backend!r}; valid choices: {', '.join(BACKENDS)}")
    if scales not in SCALES:
        raise LearningError(f"unknown scales {scales!r}; valid choices: {', '.join(SCALES)}")
    if regression not in REGRESSION_CHOICES:
        raise LearningError(
            f"unknown regression {regression!r}; valid choices: {', '.join(REGRESSION_CHOICES)}"
        )

    segment_seconds_v = _segment_seconds(segment_seconds)

    wall0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT
    for stale in out.glob(".*.json.*.tmp"):  # left by a kill between writing and renaming
        stale.unlink(missing_ok=True)
    run = load_run(run_dir)
    robot_name = robot or run.robot
    if not robot_name:
        raise LearningError(f"{run.path}/metrics.json names no robot; pass robot=NAME")
    model = RobotModel(robot_name)
    if tuple(model.joint_names) != run.joint_names:
        raise LearningError(f"the run's joints do not match robot {model.config.name!r}'s joints")
    dof_idx = resolve_dofs(model, dofs)
    dmp0 = fit_initial_dmp(run, dof_idx, n_basis, regression, segment_seconds_v)
    sigma_dof = default_exploration(model, dof_idx, sigma_v)
    profile = exploration_profile(dmp0, run.dt, run.duration)
    sigma_param = (sigma_dof[:, None] * profile[None, :]).ravel()
    identity = {
        "run": str(run.path.resolve()),
        "robot": model.config.name,
        "rollouts": rollouts,
        "gamma": gamma_v,
        "seed": seed,
        "dofs": [model.joint_names[i] for i in dof_idx],
        "n_basis": n_basis,
        "regression": regression,
        "segment_seconds": segment_seconds_v,
        "sigma": sigma_v,
        "n_best": n_best_v,
        "sigma_decay": decay_v,
        "scales": scales,
        "min_margin_m": margin_v,
        "seconds": run.duration,
    }
    spec = RolloutSpec(
        robot=robot_name,
        dmp=dmp0.to_dict(),
        dofs=tuple(int(i) for i in dof_idx),
        t=run.t - run.t[0],
        reference=run.q_cmd,
        t_mocap=run.t_mocap - run.t[0],
        theta_mocap=run.theta_mocap,
        gamma=gamma_v,
        min_margin=margin_v,
    )
    main = Rollout(spec, model)

    timings: list[dict[str, Any]] = []
    if resume and ckpt_path.is_file():
        state = _read_checkpoint(ckpt_path)
        diff = {k: (state["config"].get(k), v) for k, v in identity.items() if state["config"].get(k) != v}
        if diff:
            raise LearningError(
                f"cannot resume {ckpt_path}: it was started with different settings "
                + ", ".join(f"{k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in diff.items())
            )
        if state.get("dmp0") != jsonable(dmp0.to_dict()):
            raise LearningError(
                f"cannot resume {ckpt_path}: the run {run.path} changed since the checkpoint was written "
                "(its fitted DMP differs); use a new output folder"
            )
        power = PoWER.from_state_dict(state["power"])
        scale = state["scales"]
        entries = state["iterations"]
        best = state["best"]
        initial = state["initial"]
        timings = state.get("timings", [])
        if power.iteration > iterations:
            raise LearningError(
                f"{ckpt_path} is already at iteration {power.iteration}; pass iterations >= {power.iteration}"
            )
        log.info("resuming %s at iteration %d", ckpt_path, power.iteration)
    else:
        if ckpt_path.is_file() and not resume:
            raise LearningError(
                f"{out} already holds a learning checkpoint ({ckpt_path}); pass resume=True (--resume) to "
                "continue it, or choose an empty output folder"
            )
        theta0 = dmp0.theta()
        r0 = main.evaluate(theta0)
        if not r0.valid:
            why = (
                f"fell at t = {r0.fall_time} s"
                if r0.fell
                else f"its measured ZMP reached the support-polygon edge at t = {r0.left_time} s (a foot tips)"
            )
            raise LearningError(
                f"the initial primitive (the DMP fitted to {run.path}) is not stable on the simulator: {why}; "
                "PoWER learns only from stable rollouts, so nothing could be learned. Use a shorter segment "
                "(`wbc imitate --seconds S`), or accept tipping without a fall with min_margin < 0 "
                "(`--min-margin -1`)"
            )
        scale = _compute_scales(main, r0, scales)
        r0 = dataclasses.replace(r0, reward=_reward(r0, gamma_v, scale))
        power = PoWER(
            theta0, sigma_param, n_best=n_best_v, rng=np.random.default_rng(seed), sigma_decay=decay_v
        )
        entries = [_entry(0, r0, 0, [])]
        initial = r0.to_dict()
        best = {"iteration": 0, "reward": r0.reward, "theta": theta0.tolist()} if r0.valid else None
        _write_checkpoint(ckpt_path, identity, dmp0, scale, power, entries, best, initial, timings)
    main.a, main.b, main.gamma = float(scale["a"]), float(scale["b"]), gamma_v
    spec = spec.with_scales(gamma_v, scale["a"], scale["b"])

    start = power.iteration + 1
    saved = power.iteration  # the iteration of the checkpoint on disk
    bar = None
    if progress and start <= iterations:
        from tqdm import tqdm

        bar = tqdm(total=iterations, initial=start - 1, desc="PoWER", unit="it", leave=True)
    evaluator = None
    session_its: list[dict[str, Any]] = []
    session = {"start_iteration": start, "backend": backend, "workers": workers, "iterations": session_its}
    try:
        with _sigint_guard() as stop:
            if start <= iterations:
                evaluator = _make_evaluator(backend, workers, spec, main)
            for k in range(start, iterations + 1):
                t_it = time.perf_counter()
                cand = power.ask(rollouts)
                results = evaluator.evaluate(cand) if evaluator is not None else []
                valid = np.array([r.valid for r in results], dtype=bool)
                rewards = np.array([r.reward if r.valid else math.nan for r in results])
                power.tell(cand, rewards, valid)
                res = main.evaluate(power.theta)  # the noise-free rollout of the updated mean, logged
                entries.append(_entry(k, res, int((~valid).sum()), results))
                if res.valid and (best is None or res.reward > best["reward"]):
                    best = {"iteration": k, "reward": res.reward, "theta": power.theta.tolist()}
                session_its.append(
                    {"iteration": k, "wall_s": time.perf_counter() - t_it, "rollouts": rollouts + 1}
                )
                _write_checkpoint(
                    ckpt_path, identity, dmp0, scale, power, entries, best, initial, timings + [session]
                )
                saved = k
                if bar is not None:
                    bar.set_postfix(
                        reward=f"{res.reward:.4f}",
                        dKIN=f"{res.delta_kin:.4g}",
                        dZMP=f"{res.delta_zmp:.3g}",
                        discarded=int((~valid).sum()),
                    )
                    bar.update(1)
                if stop.requested and k < iterations:
                    raise LearningInterrupted(
                        f"interrupted after iteration {k} of {iterations}; its checkpoint {ckpt_path} is kept, "
                        "continue with resume=True (--resume)"
                    )
    except KeyboardInterrupt as exc:
        if evaluator is not None:
            evaluator.close(abort=True)
            evaluator = None
        raise LearningInterrupted(
            f"interrupted during iteration {saved + 1}; it was abandoned and the checkpoint of "
            f"iteration {saved} ({ckpt_path}) is kept, continue with resume=True (--resume)"
        ) from exc
    finally:
        if evaluator is not None:
            evaluator.close(abort=False)
        if bar is not None:
            bar.close()
    if session_its:
        timings = timings + [session]

    return _finish(
        out,
        run,
        model,
        main,
        dmp0,
        identity,
        iterations,
        scale,
        entries,
        best,
        initial,
        timings,
        wall0,
        sigma_dof,
    )


def _finish(
    out: Path,
    run: RunData,
    model: Any,
    main: Rollout,
    dmp0: DMP | DMPSequence,
    identity: dict[str, Any],
    iterations: int,
    scale: dict[str, Any],
    entries: list[dict[str, Any]],
    best: dict[str, Any] | None,
    initial: dict[str, Any],
    timings: list[dict[str, Any]],
    wall0: float,
    sigma_dof: np.ndarray,
) -> dict[str, Any]:
    from wbc.learning.plots import plot_learning_curves, plot_trajectories

    entries = entries[: iterations + 1]
    if best is None:
        raise LearningError(
            "no stable primitive was found: the initial DMP and every iterate fell or left the support polygon; "
            "try a smaller sigma or check the run"
        )
    theta = np.asarray(best["theta"], dtype=float)
    learned = dmp0.with_theta(theta)
    if isinstance(learned, DMPSequence):  # store the start states the learned chain plays
        learned = learned.chained(run.dt)
    _, rec_init = main.run(dmp0.theta(), record=True)
    r_learn, rec_learn = main.run(theta, record=True)
    names = identity["dofs"]
    dmp_doc = {
        **learned.to_dict(),
        "joint_names": names,
        "robot": identity["robot"],
        "run": identity["run"],
        "dt": run.dt,
    }
    _write_atomic(out / "dmp.json", json.dumps(dmp_doc, indent=1))

    figs = {"learning_curves": "learning_curves.png", "trajectories": "trajectories.png"}
    plot_learning_curves(
        entries, out / figs["learning_curves"], title=f"PoWER on {run.path.name} (γ = {identity['gamma']})"
    )
    dofs = main.dofs
    plot_trajectories(
        (np.asarray(rec_init.t), np.asarray(rec_init.q)[:, 7 + dofs]),
        (np.asarray(rec_learn.t), np.asarray(rec_learn.q)[:, 7 + dofs]),
        (main.t_kin, main.q_kin),
        names,
        out / figs["trajectories"],
        limits=(main.q_lower, main.q_upper),
    )

    def reduction(key: str) -> float | None:
        b, a = _num(initial.get(key)), r_learn.to_dict().get(key)
        if a is None or not math.isfinite(b) or b <= 0.0:
            return None
        return 100.0 * (1.0 - float(a) / b)

    after = r_learn.to_dict()
    doc = {
        "iterations": entries,
        "config": {**identity, "iterations": iterations, "reward_scales": scale, "sigma_dof_rad": sigma_dof},
        "before": initial,
        "after": after,
        "learned_iteration": int(best["iteration"]),
        "reduction_percent": {"delta_kin": reduction("delta_kin"), "delta_zmp": reduction("delta_zmp")},
        "rollouts_total": 1 + (len(entries) - 1) * (identity["rollouts"] + 1),
        "discarded_total": int(sum(e["discarded"] for e in entries)),
        "dmp": "dmp.json",
        "figures": figs,
    }
    doc = jsonable(doc)
    _write_atomic(out / "learning.json", json.dumps(doc, indent=2))
    wall = time.perf_counter() - wall0
    n_roll = sum(it["rollouts"] for s in timings for it in s["iterations"])
    t_roll = sum(it["wall_s"] for s in timings for it in s["iterations"])
    _write_atomic(
        out / "timings.json",
        json.dumps(
            {
                "sessions": timings,
                "this_session_wall_s": wall,
                "rollouts_timed": n_roll,
                "rollouts_per_s": n_roll / t_roll if t_roll > 0 else None,
            },
            indent=2,
        ),
    )
    return doc


def _write_checkpoint(
    path: Path,
    identity: dict[str, Any],
    dmp0: DMP | DMPSequence,
    scale: dict[str, Any],
    power: PoWER,
    entries: list[dict[str, Any]],
    best: dict[str, Any] | None,
    initial: dict[str, Any],
    timings: list[dict[str, Any]],
) -> None:
    doc = {
        "format": _CKPT_FORMAT,
        "version": _CKPT_VERSION,
        "iteration": power.iteration,
        "config": identity,
        "dmp0": dmp0.to_dict(),
        "scales": scale,
        "power": jsonable(power.state_dict()),
        "iterations": entries,
        "best": best,
        "initial": initial,
        "timings": timings,
    }
    _write_atomic(path, json.dumps(jsonable(doc)))


def _read_checkpoint(path: Path) -> dict[str, Any]:
    try:
        state = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise LearningError(f"could not read the learning checkpoint {path}: {exc}") from exc
    if not isinstance(state, dict) or state.get("format") != _CKPT_FORMAT:
        raise LearningError(f"{path} is not a learning checkpoint (expected format {_CKPT_FORMAT!r})")
    if state.get("version") != _CKPT_VERSION:
        raise LearningError(
            f"{path}: unsupported checkpoint version {state.get('version')!r}; supported: {_CKPT_VERSION}"
        )
    missing = [k for k in ("config", "scales", "power", "iterations", "best", "initial") if k not in state]
    if missing:
        raise LearningError(f"corrupt learning checkpoint {path}: missing key(s) {missing}")
    return state


# ---------------------------------------------------------------------- replay
def play(
    dmp_path: str | Path, robot: str, out: str | Path, run_dir: str | Path | None = None
) -> dict[str, Any]:
    """Replay a learned DMP on the simulator; writes ``out/metrics.json`` (the keys of ``wbc imitate``,
    :data:`wbc.pipeline.METRIC_KEYS`), ``trajectories.npz`` and plots; returns the metrics.

    The joints the DMP does not drive follow the run's commanded trajectory (``run_dir``, default the run
    recorded in the DMP file) or, without a run, hold the nominal pose; Delta_KIN needs the run's mocap.
    ``lambda_one_fraction``, ``tick_us_*`` and ``fallback_count`` are None (no controller runs)."""
    from wbc.metrics import METRIC_KEYS, compute_metrics
    from wbc.model import RobotModel

    p = Path(dmp_path)
    dmp = load_dmp(p)  # a DMP or a DMPSequence
    extra: dict[str, Any] = {}
    if p.suffix.lower() == ".json":
        with contextlib.suppress(OSError, ValueError):
            extra = json.loads(p.read_text())
    model = RobotModel(robot)
    names = extra.get("joint_names")
    if names is None:
        if dmp.n_dofs != model.nj:
            raise LearningError(
                f"{p} has {dmp.n_dofs} DoFs but no joint_names; expected a DMP written by `wbc learn` or one with "
                f"all {model.nj} joints of {model.config.name}"
            )
        names = list(model.joint_names)
    dofs = resolve_dofs(model, list(names))
    if dofs.size != dmp.n_dofs:
        raise LearningError(f"{p}: {len(names)} joint_names for a DMP with {dmp.n_dofs} DoFs")
    run: RunData | None = None
    run_path = run_dir if run_dir is not None else extra.get("run")
    if run_path is not None:
        if run_dir is None and not Path(run_path).is_dir():
            log.warning(
                "the run %s recorded in %s is gone; the other joints hold the nominal pose", run_path, p
            )
        else:
            run = load_run(run_path)
    dt = float(extra.get("dt", run.dt if run is not None else 0.002))
    if run is not None:
        t = run.t - run.t[0]
        if abs(run.duration - dmp.tau) > 0.5 * dt:
            raise LearningError(
                f"the run lasts {run.duration} s but the DMP's tau is {dmp.tau} s; expected the run it was learned on"
            )
        reference, t_mocap, theta_mocap = run.q_cmd, run.t_mocap - run.t[0], run.theta_mocap
    else:
        n = int(math.floor(dmp.tau / dt + 1e-9)) + 1
        t = np.arange(n) * dt
        reference = np.tile(model.q_nominal[7:], (n, 1))
        t_mocap, theta_mocap = np.zeros(0), np.zeros((0, model.nj))
    spec = RolloutSpec(
        robot=robot,
        dmp=dmp.to_dict(),
        dofs=tuple(int(i) for i in dofs),
        t=t,
        reference=reference,
        t_mocap=t_mocap,
        theta_mocap=theta_mocap,
        a=1.0,
        b=1.0,
    )
    rollout = Rollout(spec, model)
    wall0 = time.perf_counter()
    res, rec = rollout.run(dmp.theta(), record=True)
    wall = time.perf_counter() - wall0
    motion = SimpleNamespace(t_mocap=t_mocap, theta_mocap=theta_mocap)
    sim_seconds = (rollout.n_settle + len(rec.t)) * rollout.dt
    metrics = compute_metrics(model, motion, rec, res.fall_time, wall, sim_seconds, None)
    metrics.update(lambda_one_fraction=None, tick_us_median=None, tick_us_p99=None, fallback_count=None)
    metrics = {k: metrics.get(k) for k in METRIC_KEYS} | {
        k: v for k, v in metrics.items() if k not in METRIC_KEYS
    }
    metrics.update(
        controller="dmp",
        robot=model.config.name,
        dmp=str(p),
        run=str(run.path) if run is not None else None,
        left_polygon=res.left_polygon,
        delta_kin_learned_dofs=res.delta_kin if math.isfinite(res.delta_kin) else None,
    )
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    _write_atomic(outp / "metrics.json", json.dumps(jsonable(metrics), indent=2))
    np.savez(
        outp / "trajectories.npz",
        time=np.asarray(rec.t),
        q=np.asarray(rec.q),
        q_cmd=np.asarray(rec.q_cmd),
        zmp=np.asarray(rec.zmp),
        cog=np.asarray(rec.cog),
        margin=np.asarray(rec.margin),
        centre=np.asarray(rec.centre),
        foot_height=np.asarray(rec.foot_height),
        joint_names=np.array(model.joint_names),
    )
    from wbc.plots import plot_run

    plot_run(outp, model, rec)
    return metrics
