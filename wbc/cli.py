"""The `wbc` command line."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from wbc import argtypes
from wbc.errors import WbcError
from wbc.jsonio import dumps


def _cmd_robots(args: argparse.Namespace) -> int:
    from wbc.config import available_robots
    from wbc.model import RobotModel

    rows = []
    for name in available_robots():
        model = RobotModel(name)
        rows.append(
            {
                "name": name,
                "joints": model.nj,
                "mass_kg": round(model.mass, 3),
                "description": model.config.description,
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(f"{'robot':<8} {'joints':>6} {'mass [kg]':>10}  description")
        for r in rows:
            print(f"{r['name']:<8} {r['joints']:>6} {r['mass_kg']:>10.2f}  {r['description']}")
    return 0


def _cmd_stand(args: argparse.Namespace) -> int:
    from wbc.standing import stand

    result = stand(args.robot, seconds=args.seconds, timestep=args.timestep)
    if args.json:
        print(dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>22}: {v}")
    return 1 if result["fell"] else 0


def _imitation_config(args: argparse.Namespace, controller: str):
    from wbc.balance import SteppingConfig
    from wbc.closed_loop import ImitationConfig, with_options
    from wbc.config import load_config

    toml = load_config(args.robot)
    follow = args.swing_follow_human  # (None: the robot's choices, recorded resolved in metrics.json)
    cfg = ImitationConfig(
        controller=controller,
        rate=args.rate,
        seconds=args.seconds,
        video=not getattr(args, "no_video", True),
        video_size=args.video_size,
        video_overlays=not args.no_overlays,
        qp_stack=args.qp_stack,
        stepping=SteppingConfig(
            min_single_support=args.min_single_support,
            balance_plan=args.balance_plan,
            swing_follow_human=toml.swing_follow_human if follow is None else follow,
            kick_follow_human=toml.kick_follow_human if follow is None else follow,
            single_support_pace=args.single_support_pace,
        ),
        zmp_source=args.zmp_source,
    )
    return with_options(cfg, dict(args.set)) if args.set else cfg


def _reference(robot, args: argparse.Namespace):
    """The motion reference from the options of `_add_motion_args`."""
    from wbc.mocap.prepare import load_reference

    return load_reference(
        robot,
        args.motion,
        args.rate,
        args.format,
        args.scale,
        args.mirror,
        time_scale=args.time_scale,
        start=args.start,
        stop=args.stop,
    )


def _cmd_imitate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from wbc.errors import ConfigError
    from wbc.model import RobotModel
    from wbc.pipeline import imitate

    robot = RobotModel(args.robot)
    motion = _reference(robot, args)
    export = Path(args.export) if args.export else None
    if export is not None and export.suffix.lower() not in (".npz", ".csv", ".pkl"):
        raise ConfigError(f"--export {export}: expected a .npz, .csv or .pkl file name")
    cfg = _imitation_config(args, args.controller)
    record = Path(args.record) if args.record else None
    if record is not None and record.suffix.lower() != ".rrd":
        raise ConfigError(f"--record {record}: expected a .rrd file name (a rerun recording)")
    metrics = imitate(
        robot,
        motion,
        cfg,
        Path(args.out),
        progress=True,
        export=export,
        record=record,
        overwrite=args.overwrite,
    )
    print(dumps({k: metrics[k] for k in metrics if k != "config"}, indent=2))
    return 1 if metrics["fell"] else 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from pathlib import Path

    from wbc.model import RobotModel
    from wbc.pipeline import compare

    robot = RobotModel(args.robot)
    motion = _reference(robot, args)
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    table = compare(
        robot,
        motion,
        controllers,
        Path(args.out),
        _imitation_config(args, "qp"),
        source=str(args.motion or "embedded default"),
        overwrite=args.overwrite,
    )
    print(table)
    return 0


def _cmd_audit(args: argparse.Namespace) -> int:
    from pathlib import Path

    from wbc.model import RobotModel
    from wbc.pipeline import audit_motion

    robot = RobotModel(args.robot)
    result = audit_motion(robot, args.motion, direct=not args.no_direct)
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(dumps(result, indent=2))
    for k, v in result.items():
        print(f"{k:>32}: {v:.4g}" if isinstance(v, float) else f"{k:>32}: {v}")
    return 0


def _add_motion_args(p: argparse.ArgumentParser, required: bool) -> None:
    p.add_argument("--robot", required=True, help="robot name (see `wbc robots`) or path to a .toml config")
    p.add_argument(
        "--motion",
        required=required,
        default=None,
        help="mocap file (BVH, NTU .skeleton, UTKinect/MSR .txt, .npz) or a robot-space motion (GMR .pkl or "
        "its .npz, robot .csv)"
        + ("" if required else "; default: the embedded waving-while-squatting motion"),
    )
    p.add_argument(
        "--format",
        default=None,
        help="file format when the extension does not tell (bvh, ntu, utkinect, msr, npz)",
    )
    p.add_argument(
        "--scale",
        type=argtypes.scale,
        default=None,
        help="metres per file unit, or m/cm/mm/inch/cmu for BVH (default: detected for BVH, 1 otherwise)",
    )
    p.add_argument("--mirror", action="store_true", help="mirror the human (left ↔ right)")
    p.add_argument("--rate", type=argtypes.positive, default=500.0, help="control rate [Hz] (default 500)")
    p.add_argument(
        "--time-scale",
        type=argtypes.positive,
        default=1.0,
        help="play the motion this many times slower (default 1; the paper's walking demonstrator "
        "moved slowly)",
    )
    p.add_argument(
        "--start",
        type=float,
        default=0.0,
        help="play the recording from this time [s from its first frame] (default 0; e.g. 4.13 for the walk "
        "in 131_01.bvh)",
    )
    p.add_argument(
        "--stop",
        type=argtypes.positive,
        default=None,
        help="play the recording up to this time [s] (default: its end)",
    )
    p.add_argument(
        "--seconds",
        type=argtypes.positive,
        default=None,
        help="only the first S seconds of the motion [s, played: after --time-scale]",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the outputs of a previous run in --out (without it such a folder is refused)",
    )
    p.add_argument("--no-video", action="store_true", help="do not render video.mp4")
    p.add_argument(
        "--video-size",
        type=argtypes.video_size,
        default=(1280, 720),
        metavar="WxH",
        help="video size (1280x720)",
    )
    p.add_argument(
        "--no-overlays",
        action="store_true",
        help="video without the ZMP, the support polygon, the human skeleton and the text",
    )
    p.add_argument(
        "--min-single-support",
        type=argtypes.positive,
        default=0.5,
        metavar="S",
        help="the shortest human single support [s, played] the robot steps (default 0.5; shorter ones stay "
        "double support). 0.25 takes every step of the walking clips at their recorded speed",
    )
    p.add_argument(
        "--balance-plan",
        choices=("reactive", "preview"),
        default="reactive",
        help="how the CoG moves for a step: 'reactive' (default) shifts the weight when the plan asks and the "
        "motion waits for it; 'preview' plans it over the coming supports by ZMP preview control (Kajita "
        "2003), the swing sole to the human's step, at the human's pace (it falls on walks with more steps "
        "or slowed down where reactive stands: see the CHANGELOG)",
    )
    p.add_argument(
        "--swing-follow-human",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="a reactive step's swing sole rises to the human's sole height (above the 7-cm step) as balance "
        "allows, by 1 - λⁿ (QP controllers), and is down by the end of the planned single support: a kick's "
        "foot goes up with the human's (default: the robot's [stepping] in its TOML: on for TALOS, off for the "
        "G1's steps, whose 5-cm sole rolled with it, on for its kicks at a third of the pace)",
    )
    p.add_argument(
        "--single-support-pace",
        type=argtypes.pace,
        default=1.0,
        metavar="P",
        help="the motion's pace (0, 1] from every planned single support's lift to its touch-down (default 1: "
        "the human's; a kick's is the robot's [stepping] kick_pace, 1/3 for the G1: see the README); below 1 "
        "with the reactive balance plan only",
    )
    argtypes.add_set(p)
    p.add_argument(
        "--zmp-source",
        choices=("sensors", "torques"),
        default="sensors",
        help="the measured ZMP from the sole pressure sensors (default) or from the joint torques and the "
        "model (what a robot without sole sensors, like the G1, can measure)",
    )
    p.add_argument(
        "--qp-stack",
        choices=("eq19", "eq13"),
        default=None,
        help="the QP controllers' task stack: eq19 (the λ level of Eqs. 14 and 19 between balance and "
        "imitation) or eq13 (Section II alone: imitation in the null space of balance, no λ); default eq19 "
        "under qp, eq13 under qp-strict (its strict hierarchy falls with the λ level)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wbc",
        description="Human motion capture to dynamically stable humanoid motion (QP and analytic "
        "whole-body balance control, MuJoCo simulation, DMP/PoWER refinement).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser(
        "robots",
        help="list the robots with a config, their joint count and mass",
        description="List the robots that have a config in robots/, with joint count and mass.",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_cmd_robots)

    p = sub.add_parser(
        "stand",
        help="simulate the robot standing in MuJoCo holding its nominal pose",
        description="Simulate the robot standing in MuJoCo with its servos holding the nominal "
        "pose, and report base height drop, least CoP margin inside the support polygon, "
        "force balance over the last second, and the real-time factor.",
    )
    p.add_argument("--robot", required=True, help="robot name (see `wbc robots`) or path to a .toml config")
    p.add_argument("--seconds", type=argtypes.positive, default=5.0, help="simulated time [s] (default 5)")
    p.add_argument(
        "--timestep", type=argtypes.positive, default=0.002, help="physics step [s] (default 0.002)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_stand)

    from wbc.choices import CONTROLLERS

    p = sub.add_parser(
        "imitate",
        help="play a human motion on the robot in MuJoCo through a balance controller",
        description="Retarget a human motion (or the embedded default: waving while squatting) to the robot "
        "and play it in MuJoCo at the control rate through a controller; writes metrics.json, "
        "trajectories.npz, PNG plots (ZMP in the support polygons, human vs robot joints, λ) and video.mp4.",
    )
    _add_motion_args(p, required=False)
    p.add_argument(
        "--controller",
        default="qp",
        choices=CONTROLLERS,
        help="qp (weighted QP), qp-strict (strict hierarchy), analytic (Eq. 15), analytic-eq19, "
        "direct (θ_K copied to the servos, no balance control); default qp",
    )
    p.add_argument(
        "--record",
        default=None,
        metavar="RUN.rrd",
        help="also write a rerun recording (link poses, human skeleton, ZMP, polygon, CoG, λ, joints per tick); "
        'needs the rerun-sdk package: pip install "wbc-imitate[viz]"',
    )
    p.add_argument(
        "--export",
        default=None,
        metavar="FILE",
        help="also write what the robot did (root pose, joint angles, at the motion's frame rate) as a "
        "robot-space motion: .npz, .csv (root xyz, quaternion xyzw, joints) or .pkl (GMR's keys)",
    )
    p.set_defaults(func=_cmd_imitate)

    p = sub.add_parser(
        "audit",
        help="the quality of a motion: joint limits, floating and penetrating feet, skating, jitter, ZMP, "
        "whether direct playback falls",
        description="Audit a motion (a robot-space file: GMR .pkl/.npz, robot .csv; or a mocap file, "
        "retargeted): the metrics of wbc.audit (defined in the README), printed as a table or JSON.",
    )
    p.add_argument("--robot", required=True, help="robot name (see `wbc robots`) or path to a .toml config")
    p.add_argument("--motion", required=True, help="motion file (robot-space or mocap)")
    p.add_argument("--json", default=None, metavar="OUT", help="also write the metrics to OUT (JSON)")
    p.add_argument("--no-direct", action="store_true", help="skip the direct playback in MuJoCo")
    p.set_defaults(func=_cmd_audit)

    p = sub.add_parser(
        "compare",
        help="run several controllers on the same motion and tabulate their metrics",
        description="Run the controllers on the same motion; writes OUT/compare.md, OUT/compare.json, "
        "OUT/compare.png (ZMP margin, base tilt and tracking error over time per controller) and one run folder "
        "per controller.",
    )
    _add_motion_args(p, required=False)
    p.add_argument(
        "--controllers",
        default="direct,analytic,qp,qp-strict",
        help=f"comma-separated, from: {', '.join(CONTROLLERS)}",
    )
    p.set_defaults(func=_cmd_compare)

    from wbc.learning import cli as learning_cli
    from wbc.live import cli as live_cli
    from wbc.mocap import retarget_cli

    retarget_cli.add_parser(sub)
    learning_cli.add_parsers(sub)
    live_cli.add_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except WbcError as exc:
        print(f"wbc: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        # an output folder that cannot be made or written (a file in the way, no permission)
        logging.getLogger("wbc").debug("OSError", exc_info=True)
        print(f"wbc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
