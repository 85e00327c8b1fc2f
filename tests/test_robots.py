"""Robot configs: loading and the errors for bad configs."""

from __future__ import annotations

from pathlib import Path

import pytest

from wbc.config import CONFIG_DIR, available_robots, load_config
from wbc.errors import ConfigError, ModelError, UnknownRobotError
from wbc.model import RobotModel


def _variant(tmp_path: Path, old: str, new: str, count: int = 1) -> Path:
    text = (CONFIG_DIR / "g1.toml").read_text()
    assert old in text
    path = tmp_path / "variant.toml"
    path.write_text(text.replace(old, new, count))
    return path


def test_available_robots():
    assert {"g1", "talos"} <= set(available_robots())


def test_unknown_robot_lists_known_ones():
    with pytest.raises(UnknownRobotError, match=r"unknown robot 'nao'; known robots: .*g1.*talos"):
        load_config("nao")


def test_frame_not_in_urdf_names_it_and_the_file(tmp_path):
    path = _variant(tmp_path, 'parent = "left_ankle_roll_link"', 'parent = "left_foot_plate"')
    with pytest.raises(ConfigError, match=r"variant\.toml.*'left_foot_plate' is not a link of the URDF"):
        RobotModel(path)


def test_existing_frame_name_not_in_urdf(tmp_path):
    text = (
        (CONFIG_DIR / "talos.toml").read_text().replace('frame = "left_sole_link"', 'frame = "left_sole"', 1)
    )
    path = tmp_path / "t.toml"
    path.write_text(text)
    with pytest.raises(
        ConfigError, match=r"t\.toml.*frame 'left_sole' is not in the URDF talos_reduced\.urdf"
    ):
        RobotModel(path)


def test_joint_not_in_urdf_names_it_and_the_file(tmp_path):
    path = _variant(tmp_path, "left_knee_joint", "left_knee", count=-1)
    with pytest.raises(ConfigError, match=r"variant\.toml: joints \['left_knee'\] are not in the URDF"):
        RobotModel(path)


def test_joint_order_must_match_urdf(tmp_path):
    path = _variant(
        tmp_path,
        '"left_hip_pitch_joint", "left_hip_roll_joint"',
        '"left_hip_roll_joint", "left_hip_pitch_joint"',
    )
    with pytest.raises(ConfigError, match=r"must list every actuated URDF joint in URDF order"):
        RobotModel(path)


def test_urdf_path_that_does_not_exist(tmp_path):
    path = _variant(tmp_path, "g1_29dof_rev_1_0.urdf", "g1_missing.urdf")
    with pytest.raises(ModelError, match=r"URDF file .*g1_missing\.urdf does not exist"):
        load_config(path)


def test_config_file_that_does_not_exist(tmp_path):
    with pytest.raises(UnknownRobotError, match=r"robot config file .*nothere\.toml does not exist"):
        load_config(tmp_path / "nothere.toml")


def test_nominal_unknown_joint(tmp_path):
    path = _variant(tmp_path, "left_elbow_joint = 0.3", "left_elbow = 0.3")
    with pytest.raises(ConfigError, match=r"\[nominal\] names joints not in `joints`: \['left_elbow'\]"):
        load_config(path)


def test_stepping_defaults_per_robot_and_their_errors(tmp_path):
    """[stepping] swing_follow_human: off in the G1's TOML, on (the default) for TALOS; swing_yield_d_min: 1 cm
    for the G1, 1.5 cm for TALOS; kicks: the G1's follow the human at a third of the pace, balance weighted 3x,
    TALOS's at its pace (the defaults: kick_follow_human false, kick_pace 1, kick_balance_weight 1); a bad value
    or key names the file, what was wrong and the valid choice."""
    g1, talos = load_config("g1"), load_config("talos")
    assert g1.swing_follow_human is False
    assert talos.swing_follow_human is True
    assert g1.swing_yield_d_min == 0.01
    assert talos.swing_yield_d_min == 0.015
    assert (g1.kick_follow_human, g1.kick_pace, g1.kick_balance_weight) == (True, pytest.approx(1 / 3), 3.0)
    assert (talos.kick_follow_human, talos.kick_pace, talos.kick_balance_weight) == (False, 1.0, 1.0)
    numbers = (  # (the line in the G1's TOML, bad values, what the message says is expected)
        ("kick_balance_weight = 3.0", ("0.5", "nan", "true"), r"a number >= 1 \(a factor on w_balance\)"),
        (
            "kick_pace = 0.3333333333333333",
            ("0", "1.5", "true", '"fast"'),
            r"a number in \(0, 1\] \(1: the human's pace\)",
        ),
        ("swing_yield_d_min = 0.01", ("-0.01", "true", '"1cm"'), r"a number >= 0 \[m\]"),
    )
    for line, bads, expected in numbers:
        key = line.split(" = ")[0]
        for bad in bads:
            path = _variant(tmp_path, line, f"{key} = {bad}")
            with pytest.raises(
                ConfigError, match=rf"variant\.toml: \[stepping\] {key} must be {expected}, got"
            ):
                load_config(path)
    for line in ("kick_follow_human = true", "swing_follow_human = false"):
        key = line.split(" = ")[0]
        path = _variant(tmp_path, line, f"{key} = 1")
        with pytest.raises(
            ConfigError, match=rf"variant\.toml: \[stepping\] {key} must be true or false, got 1$"
        ):
            load_config(path)
    path = _variant(tmp_path, "swing_follow_human = false", "swing_follow = false")
    with pytest.raises(
        ConfigError,
        match=(
            r"variant\.toml: unknown key\(s\) in \[stepping\]: swing_follow; "
            r"valid: swing_follow_human, swing_yield_d_min, kick_follow_human, kick_pace, kick_balance_weight$"
        ),
    ):
        load_config(path)


def test_analytic_defaults_per_robot_and_their_errors(tmp_path):
    """[analytic] w_angular_momentum: 30 for the G1, 75 for TALOS, 0 (Eq. 14) without the table; a bad value or
    key names the file, what was wrong and the valid choice."""
    assert load_config("g1").analytic_w_angular_momentum == 30.0
    assert load_config("talos").analytic_w_angular_momentum == 75.0
    path = _variant(tmp_path, "[analytic]\nw_angular_momentum = 30\n", "")
    assert load_config(path).analytic_w_angular_momentum == 0.0
    for bad in ("-1", "true", '"30"', "nan"):
        path = _variant(tmp_path, "w_angular_momentum = 30", f"w_angular_momentum = {bad}")
        with pytest.raises(
            ConfigError, match=r"variant\.toml: \[analytic\] w_angular_momentum must be a number >= 0, got"
        ):
            load_config(path)
    path = _variant(tmp_path, "w_angular_momentum = 30", "w_angular = 30")
    with pytest.raises(
        ConfigError,
        match=r"variant\.toml: unknown key\(s\) in \[analytic\]: w_angular; valid: w_angular_momentum$",
    ):
        load_config(path)


def test_invalid_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("name = ")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_config(path)


def test_limits_and_groups(robot):
    assert robot.nj == len(robot.joint_names) == robot.nq - 7 == robot.nv - 6
    assert (robot.q_lower < robot.q_upper).all()
    assert (robot.v_max > 0).all()
    groups = robot.config.groups
    covered = set(groups["left_leg"]) | set(groups["right_leg"]) | set(groups["upper_body"])
    assert covered == set(robot.joint_names)


def test_workload_model_facts(g1):
    assert (g1.nq, g1.nv, g1.nj) == (36, 35, 29)
    assert g1.mass == pytest.approx(33.34, abs=0.01)
