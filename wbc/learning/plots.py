"""PNG figures of a learning run: Delta_KIN and Delta_ZMP per iteration (paper Figs. 5 and 7) and the
initial / learned / human joint trajectories of a few DoFs (paper Figs. 4 and 6)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_learning_curves", "plot_trajectories"]


def _values(entries: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([np.nan if e.get(key) is None else float(e[key]) for e in entries])


def plot_learning_curves(entries: Sequence[dict[str, Any]], path: str | Path, title: str = "") -> Path:
    """Delta_KIN [rad²] (left) and Delta_ZMP [cm²] (right) of the current primitive per iteration
    (Figs. 5/7); ``entries`` are the ``learning.json`` iteration records (iteration 0 = the initial DMP).
    Iterations whose primitive was discarded are drawn hollow; the number of discarded candidate rollouts
    per iteration is shown as grey bars."""
    path = Path(path)
    it = _values(entries, "iteration")
    kin = _values(entries, "delta_kin")
    zmp = _values(entries, "delta_zmp") * 1e4
    disc = _values(entries, "discarded")
    valid = np.array([bool(e.get("valid", True)) for e in entries])
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, y, label in ((axes[0], kin, "Δ_KIN [rad²] (Eq. 26)"), (axes[1], zmp, "Δ_ZMP [cm²] (Eq. 25)")):
        ax.plot(it, y, color="tab:red", lw=1.2)
        ax.plot(it[valid], y[valid], "o", color="tab:red", ms=3)
        if (~valid).any():
            ax.plot(it[~valid], y[~valid], "o", mfc="none", color="tab:red", ms=4, label="discarded")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_xlabel("iteration")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if np.isfinite(disc).any() and np.nansum(disc) > 0:
            ax2 = ax.twinx()
            ax2.bar(it, np.nan_to_num(disc), color="grey", alpha=0.25, width=0.8)
            ax2.set_ylabel("discarded rollouts", color="grey", fontsize=8)
            ax2.tick_params(axis="y", colors="grey", labelsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_trajectories(
    initial: tuple[np.ndarray, np.ndarray],
    learned: tuple[np.ndarray, np.ndarray],
    human: tuple[np.ndarray, np.ndarray],
    names: Sequence[str],
    path: str | Path,
    joints: Sequence[int] | None = None,
    limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> Path:
    """Initial robot movement (green), learned stable DMP (red) and the human demonstration (blue) for a
    few DoFs (Figs. 4/6). Each of ``initial``, ``learned`` (measured joint angles) and ``human`` (mocap) is
    a pair ``(t (N,) [s], q (N, D) [rad])``; ``names`` (D,); ``joints`` which of the D columns to draw
    (default: the 4 with the largest human range of motion); ``limits`` (lower, upper) (D,) [rad]."""
    path = Path(path)
    if joints is None:
        ref = human[1] if len(human[1]) else initial[1]
        span = np.ptp(ref, axis=0)
        joints = [int(j) for j in np.argsort(-span, kind="stable")[: min(4, len(names))]]
    fig, axes = plt.subplots(len(joints), 1, figsize=(9, 2.0 * len(joints) + 0.4), sharex=True, squeeze=False)
    for ax, j in zip(axes[:, 0], joints, strict=True):
        ax.plot(human[0], human[1][:, j], color="tab:blue", lw=1.0, label="human (mocap)")
        ax.plot(
            initial[0], initial[1][:, j], color="tab:green", lw=1.0, label="initial (stabilized imitation)"
        )
        ax.plot(learned[0], learned[1][:, j], color="tab:red", lw=1.0, label="learned DMP")
        if limits is not None:
            ax.axhline(limits[0][j], color="grey", ls=":", lw=0.8)
            ax.axhline(limits[1][j], color="grey", ls=":", lw=0.8)
        ax.set_ylabel(f"{names[j].replace('_joint', '')}\n[rad]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
