"""The torque ZMP (`wbc.balance.contact_wrench`): its sensor spread, and its ZMP against MuJoCo's sole sensors."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.balance.contact_wrench import TorqueWrenchEstimator, spread_force
from wbc.closed_loop import ImitationConfig
from wbc.errors import ConfigError
from wbc.live.inproc import InProcessRobot
from wbc.sim import Plant


@pytest.mark.parametrize(
    "cop", [(0.0, 0.0), (0.05, -0.01), (-0.08, 0.02), (0.08, 0.029), (-0.085, -0.025), (0.3, 0.3)]
)
def test_spread_force_sums_to_the_normal_force_with_the_cop_as_centroid(robot, cop) -> None:
    sensors = robot.config.soles["left"].sensors[:, :2]
    f = spread_force(sensors, 250.0, np.array(cop))
    assert f.sum() == pytest.approx(250.0)
    assert np.all(f >= 0.0)
    centroid = f @ sensors / f.sum()
    lo, hi = sensors.min(axis=0), sensors.max(axis=0)
    inside = bool(np.all(np.array(cop) >= lo) and np.all(np.array(cop) <= hi))
    if inside:  # (inside the sensors' box, which for these soles is inside their quadrilateral but a sliver)
        assert np.allclose(centroid, cop, atol=1e-3)
    else:  # clipped onto the quadrilateral
        assert np.all(centroid >= lo - 1e-9) and np.all(centroid <= hi + 1e-9)
    assert not spread_force(sensors, -5.0, np.array(cop)).any()


def _zmp(forces: np.ndarray, points: np.ndarray) -> np.ndarray:
    f = forces.reshape(8)
    return f @ points.reshape(8, 3)[:, :2] / f.sum()


def test_torque_zmp_matches_the_sole_sensors_standing_and_swinging_the_arms(robot) -> None:
    """Both robots, MuJoCo: standing still, the torque ZMP is the sensors' to < 1 mm; with the upper body
    swinging (0.3 rad at 1 Hz, through the servos), p95 error < 5 mm with the dynamics, and the static
    estimate (no rates or accelerations) is worse."""
    plant = Plant(robot)
    link = InProcessRobot(plant, 0.002)
    dyn, static = TorqueWrenchEstimator(robot), TorqueWrenchEstimator(robot)
    upper = robot.indices(robot.config.groups["upper_body"])
    theta0 = robot.q_nominal[7:].copy()
    err_dyn, err_static = [], []
    for k in range(1000):
        target = theta0.copy()
        if k >= 250:
            target[upper] += 0.3 * np.sin(2 * np.pi * (k - 250) * 0.002) * np.cos(np.arange(upper.size))
        link.send_command(target, np.zeros(robot.nj))
        rs = link.read_state()
        f_dyn = dyn.estimate(
            rs.theta, rs.quat_wxyz, rs.tau, theta_dot=rs.theta_dot, gyro=rs.gyro,
            theta_ddot=rs.theta_ddot, accel=rs.accel, t=rs.t,
        )  # fmt: skip
        f_static = static.estimate(rs.theta, rs.quat_wxyz, rs.tau)
        truth = _zmp(rs.forces, rs.sensor_points)
        if k == 249:  # still, settled
            assert np.linalg.norm(_zmp(f_dyn, rs.sensor_points) - truth) < 1e-3
            assert np.linalg.norm(_zmp(f_static, rs.sensor_points) - truth) < 1e-3
            assert f_dyn.sum() == pytest.approx(rs.forces.sum(), rel=0.02)
        if k >= 260:
            err_dyn.append(np.linalg.norm(_zmp(f_dyn, rs.sensor_points) - truth))
            err_static.append(np.linalg.norm(_zmp(f_static, rs.sensor_points) - truth))
    p95_dyn, p95_static = np.percentile(err_dyn, 95), np.percentile(err_static, 95)
    print(
        f"{robot.config.name}: torque ZMP p95 error {1e3 * p95_dyn:.2f} mm (static {1e3 * p95_static:.2f} mm)"
    )
    assert p95_dyn < 5e-3
    assert p95_dyn < p95_static


def test_zmp_source_is_checked_and_needs_torques(robot) -> None:
    with pytest.raises(ConfigError, match="unknown zmp_source 'feet'; valid: sensors, torques"):
        ImitationConfig(zmp_source="feet")
    from wbc.closed_loop import ClosedLoop, MotionSample

    loop = ClosedLoop(robot, ImitationConfig(zmp_source="torques"))
    plant = Plant(robot)
    rs = InProcessRobot(plant, 0.002).read_state()
    rs.tau = None
    loop.reset(plant.q())
    theta = robot.q_nominal[7:]
    sample = MotionSample(theta_K=theta, theta_dot_K=np.zeros(robot.nj), height=None)
    with pytest.raises(ConfigError, match="carries no joint torques"):
        loop.tick(rs, sample)
