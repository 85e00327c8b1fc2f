"""A run's files: metrics.json, trajectories.npz, reference.npz and the plots."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from wbc.jsonio import dumps
from wbc.metrics import RunLog
from wbc.mocap.prepare import MotionLike
from wbc.model import RobotModel
from wbc.state import base_tilt_deg

MANIFEST = ".wbc-outputs.json"
#: What a run writes into its folder (for folders from before the manifest): files and run subfolders.
RUN_FILES = ("metrics.json", "trajectories.npz", "reference.npz", "timing.npz", "video.mp4", "compare.md")


def _files(out: Path) -> set[str]:
    return {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()} if out.is_dir() else set()


def prepare_output(out: Path, overwrite: bool = False) -> set[str]:
    """Make the output folder `out`. If it holds a previous run's outputs (its manifest, or a metrics.json or
    compare.json), refuse (`ConfigError`) unless `overwrite`, then remove exactly the files that run wrote (its
    manifest's list; without one, the known outputs and the run subfolders holding a metrics.json). Returns the
    files left in the folder (not ours), for `write_manifest`."""
    import shutil

    from wbc.errors import ConfigError

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / MANIFEST
    previous = manifest.is_file() or (out / "metrics.json").is_file() or (out / "compare.json").is_file()
    if previous and not overwrite:
        raise ConfigError(
            f"{out} holds the outputs of a previous run; pass --overwrite to replace them, or choose another --out"
        )
    if previous:
        if manifest.is_file():
            import json

            listed = json.loads(manifest.read_text()).get("files", [])
        else:
            listed = [
                f for f in _files(out) if Path(f).name in RUN_FILES or f.endswith((".png", ".json", ".npz"))
            ]
        for rel in listed:
            p = out / rel
            if p.is_file():
                p.unlink()
        manifest.unlink(missing_ok=True)
        for sub in sorted((d for d in out.rglob("*") if d.is_dir()), key=lambda d: -len(d.parts)):
            if not any(sub.iterdir()):
                shutil.rmtree(sub)
    return _files(out)


def write_manifest(out: Path, before: set[str]) -> None:
    """Record the files this run wrote into `out` (all but those `prepare_output` found there)."""
    import json

    files = sorted(_files(out) - before - {MANIFEST})
    (Path(out) / MANIFEST).write_text(json.dumps({"files": files}, indent=1))


def format_cell(v: Any, digits: int = 4) -> str:
    """A metric in a Markdown table: – for None, yes/no, floats to `digits` significant digits."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def config_dict(cfg: Any) -> dict:
    """A run config as JSON-ready data (the controllers' own option objects only where set, e.g. by
    `--set qp.w_balance=300`: unset, the controller's defaults)."""
    out = {k: v for k, v in asdict(cfg).items() if k not in ("qp", "analytic") or v is not None}
    if out.get("qp_stack", "") is None:  # the stack the run used, not "per controller"
        out["qp_stack"] = cfg.resolved_qp_stack
    return out


def save_reference(path: Path, motion: MotionLike, robot: RobotModel) -> None:
    """The motion reference the run followed (θ_K at the control rate and at the mocap sample times)."""
    np.savez(
        path,
        time=np.asarray(motion.t),
        theta_K=np.asarray(motion.theta),
        theta_dot_K=np.asarray(motion.theta_dot),
        phase=np.asarray(motion.phase),
        t_mocap=np.asarray(motion.t_mocap),
        theta_mocap=np.asarray(motion.theta_mocap),
        joint_names=np.array(robot.joint_names),
    )


def save_run(
    out: Path,
    robot: RobotModel,
    metrics: dict,
    runlog: RunLog,
    cfg: Any,
    motion: MotionLike | None = None,
) -> None:
    """metrics.json, trajectories.npz, reference.npz (the motion reference) and the plots."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(dumps({**metrics, "config": config_dict(cfg)}, indent=2))
    n = len(runlog.t)
    # per tick, where the run logged them: the motion clock, the soles' and the base's tilt [deg]
    extra: dict[str, Any] = {}
    if len(runlog.t_motion) == n:
        extra["t_motion"] = np.asarray(runlog.t_motion)
    if n and len(runlog.foot_tilt) == n:
        extra["sole_tilt_deg"] = np.asarray(runlog.foot_tilt, dtype=float)
    q = np.asarray(runlog.q)
    if n and q.ndim == 2 and len(q) == n:
        extra["base_tilt_deg"] = base_tilt_deg(q)
    np.savez(
        out / "trajectories.npz",
        time=np.asarray(runlog.t),
        q=np.asarray(runlog.q),
        q_cmd=np.asarray(runlog.q_cmd),
        theta_K=np.asarray(runlog.theta_K),
        zmp=np.asarray(runlog.zmp),
        cog=np.asarray(runlog.cog),
        lam=np.asarray(runlog.lam),
        phase=np.asarray(runlog.phase),
        margin=np.asarray(runlog.margin),
        centre=np.asarray(runlog.centre),
        foot_height=np.asarray(runlog.foot_height),
        joint_names=np.array(robot.joint_names),
        **extra,
    )
    if motion is not None:
        save_reference(out / "reference.npz", motion, robot)
    from wbc.plots import plot_run

    plot_run(out, robot, runlog)
