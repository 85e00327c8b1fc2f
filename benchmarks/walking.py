"""Stepping on the shared walking clips (issue #6): how far the G1 gets, per clip, time scale and controller.

    PYTHONPATH=. python benchmarks/walking.py [--json OUT.json] [--scales 1,2,3,4,6] [--controllers qp,analytic]
        [--set FIELD=VALUE ...]   (ImitationConfig fields, nested ones dotted; VALUE as JSON: --set stabilizer.zmp_admittance=0)

Clips (``../shared/mocap`` or ``$WBC_MOCAP_DIR``): ``walk1_subject1.bvh`` (all 3.03 s) and the walking part of
``131_01.bvh``: 4.13-6.9 s of the recording, from the double support before the first full walking step
(the subject has risen from the dip at 3.7 s; single supports right 4.23 s, left 4.75 s, right 5.34 s,
left 5.87 s) to the stop (double support from 6.54 s). Each clip is played ``--time-scale`` times slower
(the paper's demonstrator walked slowly for its robot), with `wbc imitate`'s defaults.

Per run: the planned single supports, the steps taken (`RunLog.steps`: wait for the weight shift, margin
at the lift, executed single support, highest swing clearance, largest stance-sole tilt, how the sole touched
down), lifts per foot (a sole's lowest sensor point > 2 cm above its start height and back under 0.5 cm),
the highest clearance per foot, the fall time on the run clock and how much of the motion was played.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, set before numpy is imported

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import wbc  # noqa: E402,F401  (before mujoco)
from wbc import argtypes  # noqa: E402
from wbc.closed_loop import ImitationConfig, with_options  # noqa: E402
from wbc.model import RobotModel  # noqa: E402
from wbc.pipeline import load_reference, run_imitation  # noqa: E402

DEFAULT_DIR = Path(os.environ.get("WBC_MOCAP_DIR", REPO.parent / "shared" / "mocap"))
CLIPS = {  # name: (file, start [s], stop [s] of the recording)
    "walk1_subject1": ("walk1_subject1.bvh", 0.0, None),
    "131_01 walk": ("131_01.bvh", 4.13, 6.9),
}
STEP_KEYS = (
    "stance",
    "t_plan",
    "planned_s",
    "lifted",
    "lift_wait_s",
    "zmp_margin_at_lift_m",
    "t_lift",
    "single_support_s",
    "max_swing_clearance_m",
    "max_stance_tilt_deg",
    "touchdown",
    "z_contact",
)


def run(
    robot: RobotModel,
    path: Path,
    start: float,
    stop: float | None,
    scale: float,
    controller: str,
    overrides: dict | None = None,
) -> dict:
    ref = load_reference(robot, path, 500.0, time_scale=scale, start=start, stop=stop)
    t0 = time.perf_counter()
    metrics, log = run_imitation(
        robot, ref, with_options(ImitationConfig(controller=controller), overrides or {})
    )
    wall = time.perf_counter() - t0
    played = (log.t_motion[-1] - log.t_motion[0]) if log.t_motion else 0.0
    total = float(ref.t[-1] - ref.t[0])
    return {
        "controller": controller,
        "time_scale": scale,
        "fell": metrics["fell"],
        "fall_time_s": None if metrics["fall_time_s"] is None else metrics["fall_time_s"] - float(ref.t[0]),
        "motion_played_s": float(played),
        "motion_s": total,
        "motion_played_recording_s": float(played) / scale,
        "wait_s": metrics["wait_seconds"],
        "lifts_per_foot": metrics["foot_lifts"],
        "max_clearance_m": metrics["max_foot_clearance_m"],
        "steps_planned": metrics["steps_planned"],
        "steps_reached": metrics["steps_reached"],
        "steps_lifted": metrics["steps_lifted"],
        "zmp_inside_fraction": metrics["zmp_inside_fraction"],
        "steps": [{k: st.get(k) for k in STEP_KEYS} for st in log.steps],
        "wall_s": wall,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--scales", default="1,2,3,4,6", help="time scales, comma-separated")
    ap.add_argument("--controllers", default="qp,analytic")
    ap.add_argument("--mocap", type=Path, default=DEFAULT_DIR)
    argtypes.add_set(ap)
    args = ap.parse_args()
    overrides = dict(args.set)
    logging.basicConfig(level=logging.ERROR)
    warnings.simplefilter("ignore")
    robot = RobotModel("g1")
    scales = [float(s) for s in args.scales.split(",") if s]
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    rows = []
    head = (
        f"{'clip':16} {'ctrl':9} {'scale':>5} {'steps':>7} {'lifts L/R':>9} {'max clr L/R [cm]':>17} "
        f"{'fall [s]':>8} {'played [s]':>11} {'wait [s]':>8}"
    )
    print(head)
    print("-" * len(head))
    for name, (file, start, stop) in CLIPS.items():
        for controller in controllers:
            for scale in scales:
                r = run(robot, args.mocap / file, start, stop, scale, controller, overrides)
                r["clip"] = name
                rows.append(r)
                clr = r["max_clearance_m"] or [0.0, 0.0]
                fall = "-" if r["fall_time_s"] is None else f"{r['fall_time_s']:.2f}"
                print(
                    f"{name:16} {controller:9} {scale:5g} {r['steps_lifted']:>3}/{r['steps_planned']:<3} "
                    f"{r['lifts_per_foot'][0]:>4}/{r['lifts_per_foot'][1]:<4} "
                    f"{100 * clr[0]:8.1f}/{100 * clr[1]:<8.1f} {fall:>8} "
                    f"{r['motion_played_s']:5.2f}/{r['motion_s']:<5.2f} {r['wait_s']:8.2f}",
                    flush=True,
                )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2, default=float))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
