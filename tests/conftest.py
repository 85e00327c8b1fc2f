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
