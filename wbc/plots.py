"""PNG plots of a run: ZMP in the support polygons by phase (paper Fig. 3), human vs robot joints (Fig. 4), λ."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

PHASE_COLOURS = {0: "tab:green", 1: "tab:blue", 2: "tab:red"}
PHASE_NAMES = {0: "double support", 1: "left support", 2: "right support"}


def _default_joints(robot, n: int = 4) -> list[int]:
    """The joints `joints.png` shows by default: the right shoulder's and elbow's, the left knee and hip
    flexion, then the torso's (by retarget chain and joint role from the robot's config)."""
    cfg = robot.config
    names: list[str] = []
    for c in cfg.raw.get("retarget", {}).get("chains", []):
        if c["name"] in ("right_shoulder", "right_elbow"):
            names.append(c["joints"][0])
    names += [
        cfg.roles[side][r] for side, r in (("left", "knee"), ("left", "hip_flexion")) if side in cfg.roles
    ]
    out = [robot.joint_index[j] for j in names if j in robot.joint_index][:n]
    return out or list(range(min(n, robot.nj)))


def plot_run(out: Path, robot, runlog, joints: list[int] | None = None) -> dict[str, Path]:
    t = np.asarray(runlog.t)
    paths = {}
    # Fig. 3: ZMP in the support polygons, coloured by the support phase
    fig, (ax, axt) = plt.subplots(1, 2, figsize=(12, 5), gridspec_kw={"width_ratios": [1.2, 1]})
    zmp = np.asarray(runlog.zmp)
    phase = np.asarray(runlog.phase)
    step = max(1, len(runlog.polygon) // 40)
    for i in range(0, len(runlog.polygon), step):
        poly = runlog.polygon[i]
        if poly is not None:
            closed = np.vstack([poly, poly[:1]])
            ax.plot(
                closed[:, 0], closed[:, 1], color=PHASE_COLOURS.get(int(phase[i]), "grey"), alpha=0.25, lw=0.8
            )
    for code, colour in PHASE_COLOURS.items():
        sel = phase == code
        if sel.any():
            ax.plot(zmp[sel, 0], zmp[sel, 1], ".", ms=1.5, color=colour, label=PHASE_NAMES[code])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("measured ZMP (sole sensors) in the support polygons")
    ax.legend(loc="best", fontsize=8)
    margin = np.asarray(runlog.margin)
    axt.plot(t, np.where(np.isfinite(margin), margin, np.nan) * 100, lw=0.8, color="k")
    axt.axhline(0.0, color="r", lw=0.8)
    for code, colour in PHASE_COLOURS.items():
        sel = phase == code
        if sel.any():
            axt.fill_between(
                t, 0, 1, where=sel, color=colour, alpha=0.15, transform=axt.get_xaxis_transform()
            )
    axt.set_xlabel("t [s]")
    axt.set_ylabel("ZMP margin inside the polygon [cm]")
    fig.tight_layout()
    paths["zmp"] = out / "zmp.png"
    fig.savefig(paths["zmp"], dpi=110)
    plt.close(fig)

    # Fig. 4: human (θ_K) vs robot joint trajectories
    joints = joints or _default_joints(robot)
    q = np.asarray(runlog.q)
    th = np.asarray(runlog.theta_K)
    fig, axes = plt.subplots(len(joints), 1, figsize=(9, 2.0 * len(joints)), sharex=True, squeeze=False)
    for ax, j in zip(axes[:, 0], joints, strict=True):
        ax.plot(t, th[:, j], color="tab:blue", lw=1.0, label="human (retargeted θ_K)")
        ax.plot(t, q[:, 7 + j], color="tab:green", lw=1.0, label="robot (measured)")
        ax.axhline(robot.q_lower[j], color="grey", ls=":", lw=0.8)
        ax.axhline(robot.q_upper[j], color="grey", ls=":", lw=0.8)
        ax.set_ylabel(f"{robot.joint_names[j].replace('_joint', '')}\n[rad]", fontsize=8)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    paths["joints"] = out / "joints.png"
    fig.savefig(paths["joints"], dpi=110)
    plt.close(fig)

    # λ over time
    fig, ax = plt.subplots(figsize=(9, 2.8))
    ax.plot(t, np.asarray(runlog.lam), color="tab:purple", lw=1.0)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("λ(x_ZMP)")
    ax.set_title("λ (Eq. 16): 0 at the polygon centre, 1 within d_min of its edge")
    fig.tight_layout()
    paths["lambda"] = out / "lambda.png"
    fig.savefig(paths["lambda"], dpi=110)
    plt.close(fig)
    return paths


def plot_compare(out: Path, runs: dict[str, Path], fall_times: dict[str, float | None]) -> Path:
    """`out`/compare.png: per controller over time, the ZMP's margin inside the measured support polygon [cm]
    (clipped at −2 cm; outside or no contact at the bottom), the base tilt [deg] and the joints' RMS tracking
    error |θ − θ_K| [rad]; a fall is marked with a cross. `runs` maps a controller to its run folder
    (trajectories.npz)."""
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    floor = -2.0
    for k, (name, folder) in enumerate(runs.items()):
        data = np.load(Path(folder) / "trajectories.npz")
        t = data["time"]
        if t.size == 0:
            continue
        colour = f"C{k}"
        margin = np.clip(np.nan_to_num(100.0 * data["margin"], neginf=floor, posinf=floor), floor, None)
        axes[0].plot(t, margin, color=colour, lw=0.8, label=name)
        if "base_tilt_deg" in data:
            axes[1].plot(t, data["base_tilt_deg"], color=colour, lw=0.8)
        err = data["q"][:, 7:] - data["theta_K"]
        axes[2].plot(t, np.sqrt(np.mean(err * err, axis=1)), color=colour, lw=0.8)
        fall = fall_times.get(name)
        if fall is not None:
            for ax in axes:
                ax.axvline(fall, color=colour, ls=":", lw=1.0)
            axes[0].plot([fall], [floor], "x", color=colour, ms=9, mew=2)
    axes[0].axhline(0.0, color="k", lw=0.6)
    axes[0].set_ylabel("ZMP margin [cm]")
    axes[0].legend(loc="upper right", fontsize=8, ncol=max(1, len(runs)))
    axes[0].set_title("controllers on the same motion (dotted line, cross: fall)")
    axes[1].set_ylabel("base tilt [deg]")
    axes[2].set_ylabel("RMS |θ − θ_K| [rad]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(out) / "compare.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
