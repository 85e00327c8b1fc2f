"""`wbc stand`: the robot holds its nominal pose in MuJoCo; measures sinking, CoP margin and force balance."""

from __future__ import annotations

import math
import time

import numpy as np

from wbc.config import SIDES
from wbc.errors import ConfigError
from wbc.model import RobotModel
from wbc.sim import GRAVITY, Plant


def stand(
    robot: str | RobotModel,
    seconds: float = 5.0,
    timestep: float = 0.002,
    push_force: np.ndarray | None = None,
    push_window: tuple[float, float] = (1.0, 1.2),
    check_wrench: bool = False,
) -> dict:
    """Simulate standing with the servos holding the nominal pose; optionally push the base.

    Returns `base_height_drop_m` (start minus end), `min_cop_margin_m` (least distance of the measured CoP,
    Eq. 1, inside the support polygon, from the first tick with contact), `force_balance_error`
    (mean over the last second of |Σ sole normal forces − m g| / m g), `real_time_factor` (simulated over
    the wall time of the physics steps plus the sensor read-out and CoP; the analysis is not timed),
    `max_cop_vs_wrench_m` (only with `check_wrench`: per foot, sensor CoP vs the CoP of MuJoCo's full
    contact wrench), `fell`.
    """
    for name, value in (("seconds", seconds), ("timestep", timestep)):
        if not (math.isfinite(value) and value > 0.0):
            raise ConfigError(f"stand: {name} must be a finite number > 0 [s], got {value}")
    if timestep > seconds:
        raise ConfigError(f"stand: timestep {timestep} s is longer than the {seconds} s simulated")
    model = robot if isinstance(robot, RobotModel) else RobotModel(robot)
    plant = Plant(model, timestep=timestep)
    weight = model.mass * GRAVITY
    n = int(round(seconds / timestep))
    z0 = plant.base_height()
    margins: list[float] = []
    balance: list[float] = []
    cop_diff: list[float] = []
    last_second = n - int(round(1.0 / timestep))
    wall = 0.0
    for k in range(n):
        t = k * timestep
        if push_force is not None:
            active = push_window[0] <= t < push_window[1]
            plant.push(np.asarray(push_force, dtype=float) if active else np.zeros(3))
        t0 = time.perf_counter()
        plant.step()
        feet = [plant.foot(s) for s in SIDES]
        cop = plant.cop()
        wall += time.perf_counter() - t0
        total = sum(f.total for f in feet)
        if total > 0.0 or margins:
            polygon = plant.support_polygon()
            margins.append(polygon.distance(cop) if polygon is not None and cop is not None else -np.inf)
        if k >= last_second:
            balance.append(abs(total - weight) / weight)
        for side, f in zip(SIDES, feet, strict=True) if check_wrench else ():
            c_sensor, c_wrench = f.cop(), plant.contact_wrench_cop(side)
            if c_sensor is not None and c_wrench is not None and f.total > 0.05 * weight:
                cop_diff.append(float(np.linalg.norm(c_sensor - c_wrench)))
    drop = z0 - plant.base_height()
    return {
        "robot": model.config.name,
        "seconds": seconds,
        "timestep": timestep,
        "base_height_drop_m": float(drop),
        "min_cop_margin_m": float(min(margins)) if margins else None,
        "force_balance_error": float(np.mean(balance)) if balance else None,
        "max_cop_vs_wrench_m": float(max(cop_diff)) if cop_diff else None,
        "real_time_factor": float(seconds / wall),
        "fell": bool(drop > 0.2 * z0),
    }
