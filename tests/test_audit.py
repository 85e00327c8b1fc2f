"""`wbc.audit`, robot-space motions as references (GMR), `wbc imitate --export` and `wbc audit`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import MOCAP_DIR, REPO, mocap_file

from wbc.audit import AUDIT_KEYS, audit_frames
from wbc.cli import main
from wbc.errors import ConfigError
from wbc.mocap.prepare import is_robot_motion, load_reference, robot_frames
from wbc.mocap.robot_motion import load_robot_motion
from wbc.pipeline import audit_motion

GMR = "gmr/walk1_subject1_unitree_g1.pkl"
SHARED = sorted(
    p.name
    for p in MOCAP_DIR.glob("*")
    if p.suffix in (".bvh", ".skeleton", ".txt") and p.name not in ("actionLabel.txt",)
)


def test_every_audit_key_is_documented_in_the_readme():
    readme = (REPO / "README.md").read_text()
    missing = [k for k in (*AUDIT_KEYS, "direct_fell", "direct_fall_time_s") if f"`{k}`" not in readme]
    assert not missing, f"README lacks {missing}"


def test_the_audit_sees_penetration_floating_limits_and_skating(g1):
    """On the robot standing still: nothing is flagged; lowered 2 cm into the floor, raised 3 cm, a joint past
    its limit, sliding at 0.5 m/s: each is measured with its size."""
    t = np.arange(0.0, 1.0, 1 / 30)
    q = np.tile(g1.q_nominal, (len(t), 1))
    still = audit_frames(g1, t, q)
    assert still["foot_floating_fraction"] == 0.0 and still["ground_penetration_fraction"] == 0.0
    assert still["joint_limit_violation_fraction"] == 0.0 and still["foot_skating_speed_p95_mps"] < 1e-9
    assert still["kinematic_zmp_inside_fraction"] == 1.0 and still["kinematic_zmp_min_margin_m"] > 0.02
    low = q.copy()
    low[:, 2] -= 0.02
    assert audit_frames(g1, t, low)["ground_penetration_max_m"] == pytest.approx(0.02, abs=1e-3)
    high = q.copy()
    high[:, 2] += 0.03
    assert audit_frames(g1, t, high)["foot_floating_fraction"] == 1.0
    bent = q.copy()
    bent[5:10, 7] = g1.q_upper[0] + 0.1
    out = audit_frames(g1, t, bent)
    assert out["joint_limit_violation_fraction"] == pytest.approx(5 / len(t))
    assert out["joint_limit_violation_max_rad"] == pytest.approx(0.1)
    slide = q.copy()
    slide[:, 0] += 0.5 * t
    assert audit_frames(g1, t, slide)["foot_skating_speed_mean_mps"] == pytest.approx(0.5, rel=1e-6)


def test_a_gmr_motion_is_a_robot_motion_and_its_reference_has_its_joint_angles(g1):
    path = mocap_file(GMR)
    assert is_robot_motion(path) and is_robot_motion(path.with_suffix(".npz"))
    assert not is_robot_motion(mocap_file("walk1_subject1.bvh"))
    motion = load_robot_motion(path)
    ref = load_reference(g1, path, 500.0, max_rate=0.0)
    assert np.array_equal(ref.theta_mocap, motion.in_robot_order(g1.joint_names))
    assert ref.t[-1] == pytest.approx(motion.times[-1] - motion.times[0])
    assert np.allclose(ref.theta[::50][:3], motion.in_robot_order(g1.joint_names)[::3][:3], atol=1e-9)
    # the support plan from the robot's own soles: the walk's three single supports (0.13, 0.40, 0.43 s)
    phase = np.asarray(ref.phase)
    starts = np.flatnonzero(np.diff(np.r_[0, phase != 0].astype(int)) == 1)
    assert [int(phase[i]) for i in starts] == [1, 2, 1]


def test_a_g1_motion_on_talos_is_a_clear_error(talos):
    with pytest.raises(ConfigError, match=r"the robot's joints \[.*\] are not in the motion"):
        load_reference(talos, mocap_file(GMR), 500.0)


@pytest.mark.parametrize("robot", ["g1", "talos"], indirect=True)
@pytest.mark.parametrize("name", SHARED)
def test_audit_runs_on_every_shared_recording(robot, name):
    out = audit_motion(robot, mocap_file(name), direct=False)
    assert set(AUDIT_KEYS) <= set(out) and out["frames"] > 10
    for k in AUDIT_KEYS:
        assert out[k] is None or np.isfinite(out[k]), (k, out[k])
    assert out["foot_floating_fraction"] == 0.0  # retargeted: standing on the lower sole at every frame


def test_imitate_stabilizes_the_gmr_walk_and_exports_it(g1, tmp_path, capsys):
    """`direct` falls on GMR's walk (input audit); `wbc imitate` (qp) does not, and the exported motion audits
    to the numbers its metrics.json reports; the CSV export reads back."""
    path = mocap_file(GMR)
    rc = main(["audit", "--robot", "g1", "--motion", str(path), "--json", str(tmp_path / "in.json")])
    assert rc == 0
    before = json.loads((tmp_path / "in.json").read_text())
    assert before["direct_fell"] and before["foot_floating_fraction"] > 0.5
    out = tmp_path / "run"
    export = tmp_path / "walk.csv"
    args = ["imitate", "--robot", "g1", "--motion", str(path), "--no-video", "--out", str(out)]
    assert main([*args, "--export", str(export)]) == 0, capsys.readouterr()
    metrics = json.loads((out / "metrics.json").read_text())
    assert not metrics["fell"] and metrics["export"] == str(export)
    done = load_robot_motion(export)
    assert done.fps == pytest.approx(30.0) and done.joint_names == tuple(g1.joint_names)
    after = audit_frames(
        g1,
        done.times,
        np.concatenate([done.p_world_root, done.quat_world_root_xyzw, done.joint_angles], axis=1),
    )
    for k in AUDIT_KEYS:
        assert after[k] == pytest.approx(metrics[k], rel=1e-9, abs=1e-12), k
    assert after["foot_floating_fraction"] < before["foot_floating_fraction"]
    assert main([*args, "--export", str(tmp_path / "walk.bvh")]) == 2
    assert "--export" in capsys.readouterr().err and not (tmp_path / "walk.bvh").exists()


def test_robot_frames_use_the_motion_root(g1):
    motion = load_robot_motion(mocap_file(GMR))
    q = robot_frames(g1, motion)
    assert np.array_equal(q[:, :3], motion.p_world_root) and np.array_equal(
        q[:, 3:7], motion.quat_world_root_xyzw
    )
    assert Path(motion.source).name.startswith("walk1_subject1")
