"""``wbc retarget``: a mocap file (or the built-in default motion) -> the robot's motion reference NPZ.

    wbc retarget --robot g1 --motion 131_01.bvh --out ref.npz [--rate 500] [--mirror] [--plot]

Writes OUT.npz (`wbc.mocap.retarget.MotionReference`: keys theta_K, theta_dot_K, time, joint_names,
phase, main_foot, t_mocap, theta_mocap) and, with ``--plot``, OUT.png (the joints that move most and
the support phases).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from wbc import argtypes
from wbc.choices import FILTERS
from wbc.errors import ConfigError

if TYPE_CHECKING:
    from wbc.mocap.retarget import MotionReference, RetargetResult

PHASE_COLOURS = {0: ("double", "0.85"), 1: ("left", "tab:blue"), 2: ("right", "tab:red")}


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``retarget`` command on an argparse subparsers object."""
    p = subparsers.add_parser(
        "retarget",
        help="retarget a mocap file to a robot: θ_K and θ̇_K at the control rate, support phases (NPZ)",
        description="Retarget a motion-capture file to a robot (relative body-part orientations -> the "
        "robot's joint angles, paper Sec. II), infer the support phases from the human's feet, "
        "resample to the control rate and write the motion reference NPZ (keys theta_K, "
        "theta_dot_K, time, joint_names, phase, main_foot, t_mocap, theta_mocap).",
    )
    p.add_argument("--robot", required=True, help="robot name (see `wbc robots`) or path to a .toml config")
    p.add_argument(
        "--motion",
        required=True,
        help="mocap file (.bvh, NTU .skeleton, UTKinect joints_*.txt, MSR *_skeleton3D.txt, .npz), "
        "or 'default' for the built-in waving-while-squatting motion",
    )
    p.add_argument(
        "--format", default=None, help="file format (bvh, ntu, utkinect, msr, npz); default from the name"
    )
    p.add_argument(
        "--scale",
        type=argtypes.scale,
        default=None,
        help="metres per file unit (BVH also: m, cm, mm, inch, cmu); default detected for BVH, 1 otherwise",
    )
    p.add_argument("--out", required=True, type=Path, help="output NPZ path")
    p.add_argument("--rate", type=argtypes.positive, default=500.0, help="control rate [Hz] (default 500)")
    p.add_argument("--mirror", action="store_true", help="swap left and right (mirrored display)")
    p.add_argument(
        "--filter",
        choices=FILTERS,
        default=None,
        help="causal per-joint filter; default from the robot config (one_euro)",
    )
    p.add_argument(
        "--plot", action="store_true", help="also write OUT.png: joint trajectories and support phases"
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``wbc retarget`` with parsed arguments; returns the exit code (errors raise WbcError)."""
    from wbc.mocap import infer_support, load_motion
    from wbc.mocap.default_motion import default_motion
    from wbc.mocap.retarget import Retargeter, make_reference
    from wbc.model import RobotModel

    out = Path(args.out)
    if out.is_dir():
        raise ConfigError(f"--out {out} is a folder; expected the output file, e.g. {out / 'reference.npz'}")
    if out.suffix != ".npz":
        out = out.with_suffix(out.suffix + ".npz") if out.suffix else out.with_suffix(".npz")
    robot = RobotModel(args.robot)
    if str(args.motion) == "default":
        skeleton = default_motion()
    else:
        skeleton = load_motion(args.motion, format=args.format, scale=args.scale)
    retargeter = Retargeter(robot, mirror=args.mirror, filter=args.filter)
    result = retargeter.retarget(skeleton, progress=sys.stderr.isatty(), chunk_frames=2000)
    support = infer_support(skeleton)
    reference = make_reference(result, support, rate=args.rate)
    out.parent.mkdir(parents=True, exist_ok=True)
    reference.save(out)
    clamped = {k: v for k, v in result.clamped_counts.items() if v}
    print(
        f"{skeleton.source}: {skeleton.n_frames} frames, {skeleton.duration:.2f} s -> {robot.config.name}, "
        f"{reference.t.size} samples at {args.rate:g} Hz, {int(result.observed_mask.sum())} of "
        f"{robot.nj} joints observed; wrote {out}"
    )
    if clamped:
        print(
            "clamped samples: "
            + ", ".join(f"{k} {v}" for k, v in sorted(clamped.items(), key=lambda kv: -kv[1]))
        )
    if args.plot:
        png = out.with_suffix(".png")
        plot_reference(reference, result, png)
        print(f"wrote {png}")
    return 0


def plot_reference(reference: MotionReference, result: RetargetResult, path: Path, n_joints: int = 6) -> None:
    """PNG of the `n_joints` observed joints with the widest range (θ_K at the control rate and the mocap
    samples) over coloured support-phase bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    observed = np.flatnonzero(result.observed_mask)
    span = np.ptp(reference.theta[:, observed], axis=0) if reference.t.size else np.zeros(observed.size)
    chosen = observed[np.argsort(-span)[:n_joints]]
    fig, axes = plt.subplots(
        len(chosen), 1, figsize=(10, 1.6 * len(chosen) + 1.0), sharex=True, squeeze=False
    )
    t = reference.t
    edges = np.flatnonzero(np.diff(reference.phase) != 0) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [t.size]])
    for ax, j in zip(axes[:, 0], chosen, strict=True):
        for a, b in zip(starts, stops, strict=True):
            _, colour = PHASE_COLOURS.get(int(reference.phase[a]), ("?", "white"))
            ax.axvspan(t[a], t[min(b, t.size - 1)], color=colour, alpha=0.25, lw=0)
        ax.plot(t, reference.theta[:, j], lw=1.2, color="k")
        ax.plot(reference.t_mocap, reference.theta_mocap[:, j], ".", ms=2, color="tab:orange")
        ax.set_ylabel(reference.joint_names[j].replace("_joint", ""), fontsize=8, rotation=0, ha="right")
        ax.tick_params(labelsize=8)
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.4) for _, c in PHASE_COLOURS.values()]
    axes[0, 0].legend(handles, [n for n, _ in PHASE_COLOURS.values()], loc="upper right", fontsize=7, ncol=3)
    axes[0, 0].set_title(f"{reference.source}: θ_K [rad] ({result.robot}); bands: support phase", fontsize=9)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
