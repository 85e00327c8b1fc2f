"""The analytic reference controller's tick on the reference G1 workload.

Usage::

    python benchmarks/analytic_tick.py [--ticks 2000] [--rounds 3] [--warmup 200] [--mode eq13] --json OUT

Same start pose and moving targets as `g1_workload.py` (../shared/benchmarks/g1_tick_workload.md): the
CoM target is the CoG task's target and the posture target is θ_K; the feet are the hard constraint (the
left sole eliminated as the main support foot, Eq. 9; the right sole's 6-D constraint, Eq. 10), gains 1/dt.
The pseudoinverse path has no joint limits (that is the point of the QP controller). One tick = set targets
+ update kinematics + the control law (Eq. 13, or Eqs. 13-15 / 19) + integrate q. Prints and writes
median_us, p99_us, min_us, max_us, and the largest joint-limit violation of the run [rad].
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if __name__ == "__main__":
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import json  # noqa: E402

import g1_workload as wl  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

from wbc.model import RobotModel  # noqa: E402
from wbc.reference import AnalyticConfig, AnalyticController, Reference  # noqa: E402
from wbc.state import KinematicState  # noqa: E402


class AnalyticG1:
    def __init__(self, robot: RobotModel, tg: wl.Targets, mode: str):
        gain = 1.0 / wl.DT
        self.robot, self.tg = robot, tg
        self.ctrl = AnalyticController(
            robot, AnalyticConfig(mode=mode, posture_gain=gain, cog_gain=gain, foot_gain=gain, dt=wl.DT)
        )
        self.state = KinematicState(robot)
        self.q = tg.q0.copy()
        self.worst = 0.0

    def tick(self, k: int) -> None:
        self.state.update(self.q)
        ref = Reference(theta_K=self.tg.q_posture_target[k], p_com_des=self.tg.p_world_com_target[k], lam=0.0)
        v = self.ctrl.step(self.state, ref)
        self.q = pin.integrate(self.robot.model, self.q, v * wl.DT)

    def checked_tick(self, k: int) -> None:
        self.tick(k)
        th = self.q[7:]
        self.worst = max(
            self.worst, float(np.max(self.robot.q_lower - th)), float(np.max(th - self.robot.q_upper))
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ticks", type=int, default=wl.TICKS)
    p.add_argument("--rounds", type=int, default=wl.ROUNDS)
    p.add_argument("--warmup", type=int, default=wl.WARMUP)
    p.add_argument("--mode", default="eq13", choices=["eq13", "eq15", "eq19"])
    p.add_argument("--json", required=True)
    args = p.parse_args(argv)
    robot = RobotModel("g1")
    n_total = wl.total_ticks(args.ticks, args.rounds, args.warmup)
    tg = wl.make_targets(n_total)
    check = AnalyticG1(robot, tg, args.mode)
    for k in range(n_total):
        check.checked_tick(k)
    bench = AnalyticG1(robot, tg, args.mode)
    times = wl.run_interleaved({"analytic": bench.tick}, args.ticks, args.rounds, args.warmup)["analytic"]
    stats = wl.timing_stats(times)
    stats["max_limit_violation_rad"] = max(check.worst, 0.0)
    stats["mode"] = args.mode
    print(
        f"analytic ({args.mode}) median {stats['median_us']:.1f} µs, p99 {stats['p99_us']:.1f}, "
        f"min {stats['min_us']:.1f}, max {stats['max_us']:.1f}; joint-limit violation {stats['max_limit_violation_rad']:.3f} rad"
    )
    Path(args.json).write_text(json.dumps(stats, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
