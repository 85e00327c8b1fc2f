"""The compiled row kernels (`tasks.kernels`) against pinocchio's own functions."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tasks.kernels import _jlog6, _log3, frame_rows_local, supporting_columns
from tasks.kinematic import FootContactTask, FrameTask
from wbc.model import RobotModel
from wbc.state import KinematicState


def _random_state(robot: RobotModel, rng: np.random.Generator) -> KinematicState:
    model = robot.model
    q = pin.randomConfiguration(
        model, model.lowerPositionLimit.clip(-3, 3), model.upperPositionLimit.clip(-3, 3)
    )
    q[:3] = rng.normal(size=3)
    state = KinematicState(robot)
    state.update(q)
    return state


def _target(M: pin.SE3, kind: int, rng: np.random.Generator) -> pin.SE3:
    if kind == 0:  # near the frame: a contact's drift (1e-10 .. 1e-2), the series branches
        return M * pin.exp6(rng.normal(size=6) * 10 ** rng.uniform(-10, -2))
    if kind == 1:
        return M * pin.exp6(rng.normal(size=6))
    if kind == 2:  # rotations towards π
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        return M * pin.SE3(pin.exp3(axis * (np.pi - 10 ** rng.uniform(-12, -1))), rng.normal(size=3))
    return pin.SE3.Random()


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
def test_frame_rows_equal_pinocchios_log6_and_local_jacobian(robot_name) -> None:
    """J = getFrameJacobian(LOCAL) to 1e-13 and b = −gain·log6(T_des⁻¹ T) to 1e-11 (relative: near π
    pinocchio's own log3 errs by ~6e-12), on both soles and a hand, over random poses and targets."""
    robot = RobotModel(robot_name)
    rng = np.random.default_rng(7)
    frames = list(robot.sole_frame_id.values()) + [robot.model.nframes - 1]
    worst_J = worst_b = 0.0
    for trial in range(120):
        state = _random_state(robot, rng)
        fid = frames[trial % len(frames)]
        M = state.oMf[fid]
        T = _target(M, trial % 4, rng)
        cols = supporting_columns(robot.model, robot.model.frames[fid].parentJoint)
        J, b = np.full((6, robot.nv), np.nan), np.full(6, np.nan)  # every entry written (0 off the columns)
        frame_rows_local(
            M.rotation, M.translation, T.rotation, T.translation, state.J_world, cols, 7.0, False, J, b
        )
        J_ref = pin.getFrameJacobian(robot.model, state.data, fid, pin.LOCAL)
        b_ref = -7.0 * pin.log6(T.actInv(M)).vector
        worst_J = max(worst_J, float(np.abs(J - J_ref).max()))
        worst_b = max(worst_b, float(np.abs(b - b_ref).max() / max(1.0, np.abs(b_ref).max())))
    assert worst_J < 1e-13 and worst_b < 1e-11, (worst_J, worst_b)


def test_log3_is_exact_up_to_pi() -> None:
    """θ·axis back from exp3 to 1e-14 for θ from 1e-12 to π − 1e-12 (where the skew part alone loses it)."""
    rng = np.random.default_rng(3)
    worst = 0.0
    for theta in np.concatenate(
        (10.0 ** np.arange(-12, 0), [1.0, 2.0, 2.5, 3.0], np.pi - 10.0 ** np.arange(-12, -1))
    ):
        for _ in range(20):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            w = np.empty(3)
            t = _log3(pin.exp3(axis * theta), w)
            worst = max(worst, float(np.abs(w - axis * theta).max()), abs(t - theta))
    assert worst < 1e-14, worst


def _jlog6_fd(M: pin.SE3, h: float = 1e-5) -> np.ndarray:
    """Jlog6 by central differences of log6 on the manifold: column k = d log6(M exp6(ε e_k)) / dε."""
    J = np.zeros((6, 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        J[:, k] = (pin.log6(M * pin.exp6(e)).vector - pin.log6(M * pin.exp6(-e)).vector) / (2 * h)
    return J


def test_jlog6_is_the_derivative_of_log6() -> None:
    """Jlog6 against central differences of log6 (to 1e-8, the differences' own error) for rotations of 1e-6 to
    3 rad, and against pinocchio's Jlog6 (to 1e-10) from 0.01 rad, where pinocchio's series stop costing it
    accuracy (at 1e-3 rad pinocchio's is 1e-6 off the differences)."""
    rng = np.random.default_rng(5)
    worst_fd = worst_pin = 0.0
    for scale in (1e-6, 1e-4, 1e-3, 1e-2, 0.1, 1.0, 3.0):
        for _ in range(10):
            x = np.concatenate((2.0 * rng.normal(size=3), rng.normal(size=3)))
            x[3:] *= scale / np.linalg.norm(x[3:])
            M = pin.exp6(x)
            w = np.empty(3)
            t = _log3(M.rotation, w)
            J = np.empty((6, 6))
            _jlog6(t, w, np.array(M.translation), J)
            worst_fd = max(worst_fd, float(np.abs(J - _jlog6_fd(M)).max()))
            if scale >= 1e-2:
                worst_pin = max(worst_pin, float(np.abs(J - pin.Jlog6(M)).max()))
    assert worst_fd < 1e-8 and worst_pin < 1e-10, (worst_fd, worst_pin)


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
def test_frame_task_with_jlog6_is_pinocchios(robot_name) -> None:
    """`FrameTask(log_jacobian=True).residual` (the kernel) equals Jlog6 · J_local and −gain·log6 through pinocchio
    for targets 0.1-1 rad away, all rows and orientation only (the pelvis task's mask)."""
    robot = RobotModel(robot_name)
    rng = np.random.default_rng(13)
    for trial in range(10):
        state = _random_state(robot, rng)
        fid = robot.sole_frame_id["right" if trial % 2 else "left"]
        task = FrameTask(robot, fid, gain=3.0, log_jacobian=True)
        T = state.oMf[fid] * pin.exp6(rng.normal(size=6) * rng.uniform(0.1, 1.0))
        task.set_target(T)
        delta = T.actInv(state.oMf[fid])
        J_ref = pin.Jlog6(delta) @ pin.getFrameJacobian(robot.model, state.data, fid, pin.LOCAL)
        b_ref = -3.0 * pin.log6(delta).vector
        if trial % 3 == 2:
            task.set_mask(np.array([0, 0, 0, 1, 1, 1], dtype=bool))
            J_ref, b_ref = J_ref[3:], b_ref[3:]
        A, b = task.residual(state)
        np.testing.assert_allclose(A, J_ref, atol=1e-10)
        np.testing.assert_allclose(b, b_ref, atol=1e-12)


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
def test_frame_task_residual_without_jlog6_is_the_kernels(robot_name) -> None:
    """`FrameTask(log_jacobian=False).residual` (the kernel) equals its definition through pinocchio, with all
    rows and with a mask; the foot contact's drift feedback points back to its target."""
    robot = RobotModel(robot_name)
    rng = np.random.default_rng(11)
    state = _random_state(robot, rng)
    fid = robot.sole_frame_id["left"]
    task = FrameTask(robot, fid, gain=5.0, log_jacobian=False)
    T = state.oMf[fid] * pin.exp6(rng.normal(size=6) * 0.1)
    task.set_target(T)
    J_ref = pin.getFrameJacobian(robot.model, state.data, fid, pin.LOCAL)
    b_ref = -5.0 * pin.log6(T.actInv(state.oMf[fid])).vector
    A, b = task.residual(state)
    np.testing.assert_allclose(A, J_ref, atol=1e-13)
    np.testing.assert_allclose(b, b_ref, atol=1e-13)
    task.set_mask(np.array([0, 0, 0, 1, 1, 1], dtype=bool))
    A, b = task.residual(state)
    np.testing.assert_allclose(A, J_ref[3:], atol=1e-13)
    np.testing.assert_allclose(b, b_ref[3:], atol=1e-13)
    contact = FootContactTask(robot, "right", gain=100.0)
    contact.hold(state)
    p0 = state.oMf[robot.sole_frame_id["right"]].translation.copy()
    state.update(pin.integrate(robot.model, state.q, 1e-3 * rng.normal(size=robot.nv)))
    A, b = contact.residual(state)
    v = np.linalg.lstsq(A, b, rcond=None)[0]
    p1 = state.oMf[robot.sole_frame_id["right"]].translation.copy()
    state.update(pin.integrate(robot.model, state.q, v * 1e-3))
    p2 = state.oMf[robot.sole_frame_id["right"]].translation
    assert np.linalg.norm(p2 - p0) < np.linalg.norm(p1 - p0)
