"""The torque ZMP (`wbc.balance.contact_wrench`) against the sole sensors' ZMP in MuJoCo (issue #17).

    PYTHONPATH=. python benchmarks/zmp_estimator.py [--robot g1] [--clips cmu-13_26.bvh Boxing_Toes.bvh]
        [--seconds 10] [--controller qp] [--json OUT.json]

Each clip is imitated with ``zmp_source = "torques"``: the controller balances on the estimate from the joint
torques (MuJoCo's actuator forces, as the G1's ``tau_est``) while the sole sensors' ZMP is logged beside it.
Per clip: fell, and over the ticks both ZMPs exist, in double support and in all: the median and p95 of
the distance between the two [m], and the share of ticks where one ZMP is within 5 mm of the support
polygon's edge (the polygon the loop measured that tick) and the other is not.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wbc.balance import SupportPolygon  # noqa: E402
from wbc.model import RobotModel  # noqa: E402
from wbc.pipeline import ImitationConfig, load_reference, run_imitation  # noqa: E402

DEFAULT_DIR = Path(os.environ.get("WBC_MOCAP_DIR", REPO.parent / "shared" / "mocap"))
EDGE = 0.005


def accuracy(runlog) -> dict:
    """The estimate-vs-sensors figures of one run log (see the module doc)."""
    est = np.asarray(runlog.zmp, dtype=float)
    sen = np.asarray(runlog.zmp_sensors, dtype=float)
    n = min(len(est), len(sen))
    est, sen = est[:n], sen[:n]
    phase = np.asarray(runlog.phase[:n])
    both = np.all(np.isfinite(est), axis=1) & np.all(np.isfinite(sen), axis=1)
    err = np.linalg.norm(est - sen, axis=1)
    near_est = np.zeros(n, dtype=bool)
    near_sen = np.zeros(n, dtype=bool)
    for k in np.flatnonzero(both):
        verts = runlog.polygon[k]
        if verts is None:
            continue
        poly = SupportPolygon(np.asarray(verts))
        near_est[k] = poly.distance(est[k]) < EDGE
        near_sen[k] = poly.distance(sen[k]) < EDGE
    out: dict = {"ticks": int(n), "ticks_both": int(both.sum())}
    for name, mask in (("double", both & (phase == 0)), ("all", both)):
        e = err[mask]
        out[f"error_m_median_{name}"] = float(np.median(e)) if e.size else None
        out[f"error_m_p95_{name}"] = float(np.percentile(e, 95)) if e.size else None
        out[f"edge_disagree_fraction_{name}"] = (
            float(np.mean(near_est[mask] != near_sen[mask])) if e.size else None
        )
    out["edge_fraction_estimate"] = float(np.mean(near_est[both])) if both.any() else None
    out["edge_fraction_sensors"] = float(np.mean(near_sen[both])) if both.any() else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="g1")
    ap.add_argument("--clips", nargs="+", default=["cmu-13_26.bvh", "Boxing_Toes.bvh"])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--controller", default="qp")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    robot = RobotModel(args.robot)
    cfg = ImitationConfig(controller=args.controller, seconds=args.seconds, zmp_source="torques")
    rows = []
    for clip in args.clips:
        path = Path(clip) if Path(clip).exists() else DEFAULT_DIR / clip
        ref = load_reference(robot, str(path), cfg.rate)
        metrics, runlog = run_imitation(robot, ref, cfg)
        row = {"clip": path.name, "fell": metrics["fell"], "fall_time_s": metrics["fall_time_s"]}
        row.update(accuracy(runlog))
        row["delta_kin"] = metrics.get("delta_kin")
        rows.append(row)
        print(
            f"{path.name}: fell {row['fell']}; error double support median "
            f"{1e3 * (row['error_m_median_double'] or np.nan):.2f} mm, p95 {1e3 * (row['error_m_p95_double'] or np.nan):.2f} mm; "
            f"all ticks median {1e3 * (row['error_m_median_all'] or np.nan):.2f} mm, "
            f"p95 {1e3 * (row['error_m_p95_all'] or np.nan):.2f} mm; edge (5 mm) disagreement "
            f"{100 * (row['edge_disagree_fraction_all'] or 0):.1f} % of ticks "
            f"(estimate near the edge {100 * (row['edge_fraction_estimate'] or 0):.1f} %, "
            f"sensors {100 * (row['edge_fraction_sensors'] or 0):.1f} %)"
        )
    if args.json:
        args.json.write_text(
            json.dumps({"robot": args.robot, "controller": args.controller, "rows": rows}, indent=2)
        )


if __name__ == "__main__":
    main()
