"""The `wbc` command line."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from wbc.errors import WbcError


def _cmd_robots(args: argparse.Namespace) -> int:
    from robots import available_robots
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
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>22}: {v}")
    return 1 if result["fell"] else 0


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
    p.add_argument("--seconds", type=float, default=5.0, help="simulated time [s] (default 5)")
    p.add_argument("--timestep", type=float, default=0.002, help="physics step [s] (default 0.002)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_stand)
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


if __name__ == "__main__":
    sys.exit(main())
