"""placo on the reference G1 control-tick workload: timing, correctness, and a numpy cross-check.

Usage::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 \\
        python benchmarks/placo_tick.py [--ticks 2000] [--rounds 3] [--warmup 200] --json OUT

Two configurations, timed interleaved in this process (``g1_workload.run_interleaved``):

* ``placo-soft``: feet as soft frame tasks, cost 100;
* ``placo-hard``: feet as hard frame tasks (equality constraints).

Both have the CoM task (cost 10), the posture task over the 29 joints (cost 1), damping 1e-6 on all of v,
joint position and velocity limits, dt = 2 ms.  placo weights multiply the squared residual
(P += w A^T A), so a cost c on the residual is the placo weight c**2 (see PLACO_NOTES.md); the damping
is placo's Problem.regularization (added to the whole Hessian diagonal), set to 1e-6.

One tick k = set the CoM and posture targets of tick k + ``robot.update_kinematics()`` +
``solver.solve(True)`` (which builds the QP, solves it and integrates q; placo 0.10.2 embeds the qpmad
solver, not eiquadprog as the workload description's table says).  The posture
targets are converted to placo's input format (a dict joint -> angle per tick) before timing, like the
other precomputed targets; the foot targets never change and are set once.

Correctness (untimed pass over the same ticks, fresh solvers): foot drift, CoM RMS error, joint-limit
violation, fraction of ticks with a position limit active, and at every tick the placo step dq compared
with a numpy solution of the same weighted QP (exact KKT solve; bounds handled by an active set whose
KKT conditions are checked).  The timed solvers' final q are checked to be equal to the untimed ones.

Writes JSON ``{name: {median_us, p99_us, min_us, max_us}}``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if __name__ == "__main__":
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

sys.path.insert(0, str(Path(__file__).resolve().parent))

import argparse  # noqa: E402
import importlib.metadata  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import g1_workload as wl  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
import placo  # noqa: E402

# Whole-tick figures of the workload description, same machine kind (median, p99 in us).
REFERENCE = {"placo-soft": (60, 104), "placo-hard": (91, 144)}


class PlacoG1:
    """The workload in placo; ``tick(k)`` performs one whole control tick."""

    def __init__(self, tg: wl.Targets, hard: bool, urdf_text: str | None = None):
        self.tg = tg
        self.hard = hard
        text = urdf_text if urdf_text is not None else wl.urdf_text_without_geometry()
        # placo loads the visual model even with Flags.ignore_collisions; the URDF text without
        # <visual>/<collision> avoids resolving package:// mesh paths (the path is then only a name).
        self.robot = robot = placo.RobotWrapper(str(wl.urdf_path()), placo.Flags.ignore_collisions, text)
        if tuple(robot.model.names[2:]) != wl.JOINT_NAMES or robot.model.nv != wl.NV:
            raise RuntimeError("placo model does not have the expected joint order")
        robot.state.q = tg.q0.copy()
        robot.update_kinematics()

        self.solver = solver = placo.KinematicsSolver(robot)
        solver.mask_fbase(False)  # floating base free
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)
        solver.dt = tg.dt
        # Damping on all 35 dq: Problem.regularization is added to the diagonal of the QP Hessian
        # (default 1e-8).  In the hard variant it applies to the free coordinates left by the QR
        # elimination of the equalities, which is the same as damping all of dq (orthogonal change of basis).
        solver.problem.regularization = wl.DAMPING

        self.com = solver.add_com_task(tg.p_world_com_target[0].copy())
        self.com.configure("com", "soft", wl.COST_COM**2)
        self.feet = []
        for frame, t_target in tg.foot_targets.items():
            task = solver.add_frame_task(frame, t_target.copy())
            if hard:
                task.configure(frame, "hard")
            else:
                task.configure(frame, "soft", wl.COST_FOOT**2, wl.COST_FOOT**2)
            self.feet.append(task)
        self.posture = solver.add_joints_task()
        self.posture_dicts = [
            dict(zip(wl.JOINT_NAMES, row.tolist(), strict=True)) for row in tg.q_posture_target
        ]
        self.posture.set_joints(self.posture_dicts[0])
        self.posture.configure("posture", "soft", wl.COST_POSTURE**2)
        self.com_targets = tg.p_world_com_target

    def set_targets(self, k: int) -> None:
        self.com.target_world = self.com_targets[k]
        self.posture.set_joints(self.posture_dicts[k])

    def tick(self, k: int) -> None:
        self.com.target_world = self.com_targets[k]
        self.posture.set_joints(self.posture_dicts[k])
        self.robot.update_kinematics()
        self.solver.solve(True)


# ------------------------------------------------------------------------- numpy reference of the QP


class ReferenceQP:
    """The weighted QP of one tick, built with pinocchio and solved in numpy (see g1_workload docstring)."""

    def __init__(self, model, tg: wl.Targets):
        self.model, self.data, self.tg = model, model.createData(), tg
        self.fids = [model.getFrameId(f) for f in wl.FOOT_FRAMES]
        self.t_feet = [tg.T_world_left_ankle_roll_link, tg.T_world_right_ankle_roll_link]

    def tasks(self, q: np.ndarray, k: int):
        """[(name, J, e)] of the tick at configuration q: CoM, foot positions/orientations, posture."""
        m, d, tg = self.model, self.data, self.tg
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        j_com = pin.jacobianCenterOfMass(m, d, q, False)
        out = [("com", j_com, tg.p_world_com_target[k] - d.com[0])]
        for frame, fid, ref in zip(wl.FOOT_FRAMES, self.fids, self.t_feet, strict=True):
            j = pin.getFrameJacobian(m, d, fid, pin.LOCAL_WORLD_ALIGNED)
            oMf = d.oMf[fid]
            out.append((frame + ":position", j[:3], ref[:3, 3] - oMf.translation))
            out.append((frame + ":orientation", j[3:], pin.log3(ref[:3, :3] @ oMf.rotation.T)))
        j_post = np.zeros((wl.N_JOINTS, wl.NV))
        j_post[:, 6:] = np.eye(wl.N_JOINTS)
        out.append(("posture", j_post, tg.q_posture_target[k] - q[7:]))
        return out

    def problem(self, q, k, hard, foot_cost=wl.COST_FOOT, cost_power=2):
        """(H, g, C, d, lo, hi) of min 1/2 x'Hx + g'x s.t. Cx = d, lo <= x <= hi (x = dq)."""
        costs = {"com": wl.COST_COM, "posture": wl.COST_POSTURE}
        H = wl.DAMPING * np.eye(wl.NV)
        g = np.zeros(wl.NV)
        C, dd = [], []
        for name, j, e in self.tasks(q, k):
            is_foot = name.split(":")[0] in wl.FOOT_FRAMES
            if is_foot and hard:
                C.append(j)
                dd.append(e)
                continue
            w = (foot_cost if is_foot else costs[name]) ** cost_power
            H += w * j.T @ j
            g -= w * j.T @ e
        tg = self.tg
        lo = np.full(wl.NV, -np.inf)
        hi = np.full(wl.NV, np.inf)
        lo[6:] = np.maximum(tg.q_min - q[7:], -tg.dt * tg.v_max)
        hi[6:] = np.minimum(tg.q_max - q[7:], tg.dt * tg.v_max)
        C = np.vstack(C) if C else np.zeros((0, wl.NV))
        dd = np.concatenate(dd) if dd else np.zeros(0)
        return H, g, C, dd, lo, hi


def solve_box_eq_qp(H, g, C, d, lo, hi, max_iter=100):
    """Exact solution of min 1/2 x'Hx + g'x s.t. Cx = d, lo <= x <= hi (H positive definite).

    Simple primal active set on the bounds, returns (x, n_active_bounds, kkt_residual) once the KKT
    conditions (stationarity, feasibility, multiplier signs) hold, or None if it did not get there.
    """
    n, m = len(g), len(d)
    fixed = np.zeros(n, dtype=bool)
    value = np.zeros(n)
    for _ in range(max_iter):
        free = ~fixed
        nf = int(free.sum())
        kkt = np.zeros((nf + m, nf + m))
        kkt[:nf, :nf] = H[np.ix_(free, free)]
        kkt[:nf, nf:] = C[:, free].T
        kkt[nf:, :nf] = C[:, free]
        xF = value[fixed]
        rhs = np.concatenate([-g[free] - H[np.ix_(free, fixed)] @ xF, d - C[:, fixed] @ xF])
        sol = np.linalg.solve(kkt, rhs)
        x = value.copy()
        x[free] = sol[:nf]
        lam = sol[nf:]
        viol = np.maximum(lo - x, x - hi)
        viol[fixed] = 0.0
        if np.any(viol > 1e-13):
            idx = np.where(viol > 1e-13)[0]
            fixed[idx] = True
            value[idx] = np.where(x[idx] < lo[idx], lo[idx], hi[idx])
            continue
        # multipliers of the fixed bounds: grad = Hx + g + C'lam  (= mu_lo - mu_hi)
        grad = H @ x + g + C.T @ lam
        at_lo = fixed & (value == lo)
        wrong = (at_lo & (grad < -1e-12)) | (fixed & ~at_lo & (grad > 1e-12))
        if np.any(wrong):
            fixed[np.argmax(np.abs(grad) * wrong)] = False
            continue
        stat = grad.copy()
        stat[fixed] = 0.0
        feas = max(float(np.max(np.maximum(lo - x, x - hi))), 0.0)
        eq = float(np.max(np.abs(C @ x - d))) if m else 0.0
        return x, int(fixed.sum()), max(float(np.max(np.abs(stat))), feas, eq)
    return None


# ------------------------------------------------------------------------------------- verification


def check_task_matrices(backend: PlacoG1, ref: ReferenceQP, k: int) -> dict[str, float]:
    """Compare placo's task matrices (A, b of A dq = b, after solve) with the pinocchio ones."""
    q = backend.robot.state.q.copy()
    backend.set_targets(k)
    backend.robot.update_kinematics()
    for task in [backend.com, backend.posture] + [t.position() for t in backend.feet]:
        task.update()
    for t in backend.feet:
        t.orientation().update()
    mine = {name: (j, e) for name, j, e in ref.tasks(q, k)}
    placo_tasks = {"com": backend.com, "posture": backend.posture}
    for frame, t in zip(wl.FOOT_FRAMES, backend.feet, strict=True):
        placo_tasks[frame + ":position"] = t.position()
        placo_tasks[frame + ":orientation"] = t.orientation()
    out = {}
    for name, task in placo_tasks.items():
        j, e = mine[name]
        a, b = np.array(task.A), np.array(task.b).ravel()
        if name == "posture":  # placo keeps the joints in a std::map: rows sorted by joint name
            order = np.argsort(np.argmax(np.abs(a), axis=1))
            a, b = a[order], b[order]
        out[name] = max(float(np.max(np.abs(a - j))), float(np.max(np.abs(b - e))))
    return out


def verify(hard: bool, tg: wl.Targets, model, n_ticks: int, timed_from: int) -> dict:
    """Untimed pass: log q, compare each placo step with the numpy reference QP, evaluate the run."""
    backend = PlacoG1(tg, hard)
    ref = ReferenceQP(model, tg)
    matrices = check_task_matrices(PlacoG1(tg, hard), ref, 1)
    q_before = np.empty((n_ticks, wl.NQ))
    q_after = np.empty((n_ticks, wl.NQ))
    diff_free, diff_active, kkt_max, n_active_ticks = 0.0, 0.0, 0.0, 0
    diff_cost1 = []  # weights = cost (not cost**2): shows which mapping placo follows
    ret_vs_diff, qd_vs_ret = 0.0, 0.0
    for k in range(n_ticks):
        backend.set_targets(k)
        backend.robot.update_kinematics()
        q = backend.robot.state.q.copy()
        dq = np.array(backend.solver.solve(True))
        q_new = backend.robot.state.q.copy()
        q_before[k], q_after[k] = q, q_new
        ret_vs_diff = max(ret_vs_diff, float(np.max(np.abs(pin.difference(model, q, q_new) - dq))))
        qd_vs_ret = max(qd_vs_ret, float(np.max(np.abs(backend.robot.state.qd * tg.dt - dq))))
        res = solve_box_eq_qp(*ref.problem(q, k, hard))
        if res is None:
            raise RuntimeError(f"numpy reference active set did not converge at tick {k}")
        x, n_act, kkt = res
        kkt_max = max(kkt_max, kkt)
        err = float(np.max(np.abs(x - dq)))
        if n_act:
            n_active_ticks += 1
            diff_active = max(diff_active, err)
        else:
            diff_free = max(diff_free, err)
            if len(diff_cost1) < 50 and k % 20 == 1:
                res1 = solve_box_eq_qp(*ref.problem(q, k, hard, cost_power=1))
                if res1 is not None and res1[1] == 0:
                    diff_cost1.append(float(np.max(np.abs(res1[0] - dq))))
    timed = slice(timed_from, n_ticks)
    ks = np.arange(n_ticks)[timed]
    ev = wl.evaluate_run(model, q_after[timed], tg, ks, q_before=q_before[timed])
    ev.update(
        {
            "task_matrix_max_abs_diff": matrices,
            "max_abs_dq_diff_vs_numpy_limits_inactive": diff_free,
            "max_abs_dq_diff_vs_numpy_limits_active": diff_active,
            "ticks_with_active_bounds_in_reference": n_active_ticks,
            "numpy_reference_max_kkt_residual": kkt_max,
            "min_abs_dq_diff_vs_numpy_if_weight_were_cost": min(diff_cost1) if diff_cost1 else float("nan"),
            "solve_return_minus_difference_q": ret_vs_diff,
            "state_qd_times_dt_minus_solve_return": qd_vs_ret,
        }
    )
    return {"eval": ev, "q_final": q_after[-1].copy()}


def breakdown(tg: wl.Targets, n_ticks: int, warmup: int) -> dict[str, dict[str, float]]:
    """Median duration (us) of the three phases of a tick, timed separately on fresh solvers."""
    perf = time.perf_counter_ns
    out = {}
    for name, hard in (("placo-soft", False), ("placo-hard", True)):
        b = PlacoG1(tg, hard)
        t = np.empty((n_ticks, 3))
        for k in range(n_ticks):
            t0 = perf()
            b.com.target_world = b.com_targets[k]
            b.posture.set_joints(b.posture_dicts[k])
            t1 = perf()
            b.robot.update_kinematics()
            t2 = perf()
            b.solver.solve(True)
            t3 = perf()
            t[k] = (t1 - t0, t2 - t1, t3 - t2)
        med = np.median(t[warmup:], axis=0) * 1e-3
        out[name] = {"set_targets_us": med[0], "update_kinematics_us": med[1], "solve_apply_us": med[2]}
    return out


# -------------------------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ticks", type=int, default=wl.TICKS)
    ap.add_argument("--rounds", type=int, default=wl.ROUNDS)
    ap.add_argument("--warmup", type=int, default=wl.WARMUP)
    ap.add_argument("--block", type=int, default=100, help="ticks per interleaving block")
    ap.add_argument("--json", type=Path, required=True, help="output: {name: {median_us, p99_us, ...}}")
    ap.add_argument("--checks-json", type=Path, help="optional output of the correctness checks")
    ap.add_argument("--no-verify", action="store_true", help="skip the untimed correctness pass")
    ap.add_argument("--breakdown", action="store_true", help="also time the phases of a tick separately")
    args = ap.parse_args(argv)

    threads = {v: os.environ.get(v) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    print(f"placo {importlib.metadata.version('placo')}, pinocchio {pin.__version__}, {threads}")
    model = wl.build_model()
    n = wl.total_ticks(args.ticks, args.rounds, args.warmup)
    tg = wl.make_targets(n, model=model)
    backends = {"placo-soft": PlacoG1(tg, hard=False), "placo-hard": PlacoG1(tg, hard=True)}

    t0 = time.perf_counter()
    samples = wl.run_interleaved(
        {name: b.tick for name, b in backends.items()},
        ticks=args.ticks,
        rounds=args.rounds,
        warmup=args.warmup,
        block=args.block,
    )
    wall = time.perf_counter() - t0
    stats = {name: wl.timing_stats(s) for name, s in samples.items()}
    print(f"\n{args.rounds} rounds x {args.ticks} ticks after {args.warmup} warm-up ticks,")
    print(f"interleaved in blocks of {args.block} ticks ({wall:.1f} s wall); whole ticks:\n")
    print(wl.format_table(stats, REFERENCE))
    for name, s in stats.items():
        ref = REFERENCE[name][0]
        print(
            f"{name}: median {s['median_us']:.1f} us = {s['median_us'] / ref:.2f} x the .md figure ({ref} us)"
        )
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(stats, indent=2) + "\n")
    print(f"\nwrote {args.json}")
    if args.breakdown:
        print("\nphases of a tick, timed separately (medians, us):")
        for name, parts in breakdown(tg, n, args.warmup).items():
            print(f"  {name}: " + ", ".join(f"{k} {v:.1f}" for k, v in parts.items()))

    if args.no_verify:
        return 0
    checks = {}
    ok = True
    for name, b in backends.items():
        v = verify(name.endswith("hard"), tg, model, n, args.warmup)
        ev = v["eval"]
        ev["timed_final_q_max_abs_diff_vs_untimed"] = float(np.max(np.abs(b.robot.state.q - v["q_final"])))
        checks[name] = ev
        print(f"\n{name} correctness over the timed ticks {args.warmup}..{n - 1}:")
        for key, val in ev.items():
            if isinstance(val, dict):
                print(f"  {key}: " + ", ".join(f"{k2} {v2:.1e}" for k2, v2 in val.items()))
            elif isinstance(val, list):
                print(f"  {key}: " + " ".join(f"{v2:.3e}" for v2 in val))
            else:
                print(f"  {key}: {val:.3e}" if isinstance(val, float) else f"  {key}: {val}")
        ok &= ev["max_limit_violation_rad"] < 1e-9 and ev["max_abs_dq_diff_vs_numpy_limits_inactive"] < 1e-6
        ok &= ev["max_abs_dq_diff_vs_numpy_limits_active"] < 1e-6
    if args.checks_json:
        args.checks_json.write_text(json.dumps(checks, indent=2) + "\n")
    print("\nchecks", "passed" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
