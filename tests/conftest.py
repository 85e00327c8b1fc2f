"""Shared fixtures: robot models are built once per session (they are constant)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from wbc.model import RobotModel

REPO = Path(__file__).resolve().parents[1]
MOCAP_DIR = Path(os.environ.get("WBC_MOCAP_DIR", REPO.parent / "shared" / "mocap"))


@pytest.fixture(scope="session")
def g1() -> RobotModel:
    return RobotModel("g1")


@pytest.fixture(scope="session")
def talos() -> RobotModel:
    return RobotModel("talos")


@pytest.fixture(scope="session", params=["g1", "talos"])
def robot(request: pytest.FixtureRequest) -> RobotModel:
    return request.getfixturevalue(request.param)


def mocap_file(name: str) -> Path:
    """A shared recording; fails (not skips) under CI when the folder is missing."""
    path = MOCAP_DIR / name
    if not path.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"shared mocap file {path} is missing (CI is set, so this is an error)")
        pytest.skip(f"shared mocap file {path} not found")
    return path


def chain_joint(robot: RobotModel, chain: str, k: int = 0) -> int:
    """Index of the k-th joint of the robot config's retarget chain `chain` (e.g. "right_elbow"), so that a
    test names body parts, not one robot's joints."""
    for c in robot.config.raw["retarget"]["chains"]:
        if c["name"] == chain:
            return robot.joint_index[c["joints"][k]]
    raise KeyError(f"{robot.config.name} has no retarget chain {chain!r}")


def part_joint(robot: RobotModel, child: str, axis: str) -> int:
    """Index of the joint about `axis` ("x", "y", "z") of the retarget chain that moves body part `child`
    (e.g. "torso": the waist's pitch is `part_joint(robot, "torso", "y")`)."""
    for c in robot.config.raw["retarget"]["chains"]:
        if c["child"] == child and axis in c["axes"]:
            return robot.joint_index[c["joints"][c["axes"].index(axis)]]
    raise KeyError(f"{robot.config.name} has no joint about {axis} moving {child!r}")


def role_joint(robot: RobotModel, side: str, role: str) -> int:
    """Index of the joint of `side` with `role` ([roles] of the robot's TOML)."""
    return robot.joint_index[robot.config.role(side, role)]


def both_robots(talos_xfail: str | None = None):
    """Parametrize a test's `robot` over G1 and TALOS; a TALOS case that fails is xfail with the measured
    reason."""
    marks = [pytest.mark.xfail(reason=talos_xfail, strict=False)] if talos_xfail else []
    return pytest.mark.parametrize("robot", ["g1", pytest.param("talos", marks=marks)], indirect=True)


def xfail_on_talos(request: pytest.FixtureRequest, robot: RobotModel, reason: str | None) -> None:
    """Mark this run xfail on TALOS with the measured `reason` (a fall is a result, kept visible)."""
    if reason and robot.config.name == "talos":
        request.node.add_marker(pytest.mark.xfail(reason=f"TALOS: {reason}", strict=False))
