"""The MuJoCo plant against the pinocchio model, standing, and the pressure sensors (Eq. 1)."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from wbc.config import SIDES
from wbc.sim import GRAVITY, Plant
from wbc.standing import stand


@pytest.fixture(scope="module")
def plants(g1, talos):
    return {"g1": Plant(g1), "talos": Plant(talos)}


def test_models_agree_at_random_configurations(robot, plants):
    plant = plants[robot.config.name]
    assert plant.model.body_subtreemass[plant.root_body] == pytest.approx(robot.mass, abs=1e-9)
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = robot.random_configuration(rng)
        robot.update(q)
        plant.data.qpos[:] = plant.map.qpos_from_q(q)
        mujoco.mj_kinematics(plant.model, plant.data)
        mujoco.mj_comPos(plant.model, plant.data)
        assert np.linalg.norm(robot.p_world_com() - plant.p_world_com()) < 1e-6
        for side in SIDES:
            T = robot.T_world_frame(robot.sole_frame_id[side])
            site = plant.sole_site[side]
            assert np.linalg.norm(T.translation - plant.data.site_xpos[site]) < 1e-6
            R_mj = plant.data.site_xmat[site].reshape(3, 3)
            assert np.linalg.norm(pin.log3(T.rotation.T @ R_mj)) < 1e-6


def test_state_conversion_round_trips(robot, plants):
    smap = plants[robot.config.name].map
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = robot.random_configuration(rng)
        qpos = smap.qpos_from_q(q)
        assert np.array_equal(smap.q_from_qpos(qpos), q)
        assert np.array_equal(qpos[3:7], [q[6], q[3], q[4], q[5]])  # MuJoCo w, x, y, z
        v = rng.normal(size=robot.nv)
        np.testing.assert_allclose(smap.v_from_qvel(qpos, smap.qvel_from_v(qpos, v)), v, atol=1e-12)


def test_velocity_conversion_matches_mujoco_kinematics(robot, plants):
    """A base twist set through the map gives MuJoCo the sole velocity pinocchio predicts."""
    plant = plants[robot.config.name]
    rng = np.random.default_rng(5)
    q = robot.random_configuration(rng)
    v = rng.normal(size=robot.nv)
    plant.data.qpos[:] = plant.map.qpos_from_q(q)
    plant.data.qvel[:] = plant.map.qvel_from_v(plant.data.qpos, v)
    mujoco.mj_forward(plant.model, plant.data)
    robot.update(q)
    fid = robot.sole_frame_id["left"]
    v_pin = robot.J_frame(fid) @ v
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(
        plant.model, plant.data, mujoco.mjtObj.mjOBJ_SITE, plant.sole_site["left"], vel, 0
    )
    np.testing.assert_allclose(vel[3:], v_pin[:3], atol=1e-9)  # mj: [angular; linear], world axes
    np.testing.assert_allclose(vel[:3], v_pin[3:], atol=1e-9)


@pytest.mark.parametrize("name", ["g1", "talos"])
def test_stands_ten_seconds(name):
    result = stand(name, seconds=10.0)
    assert result["base_height_drop_m"] < 0.02
    assert result["min_cop_margin_m"] >= 0.01
    assert result["force_balance_error"] < 0.02
    assert not result["fell"]


@pytest.mark.parametrize(("name", "push_n"), [("g1", 40.0), ("talos", 120.0)])
def test_sensor_cop_equals_contact_wrench_cop(name, push_n):
    """Standing and while the base is pushed sideways for 0.2 s, per foot, < 1 mm."""
    quiet = stand(name, seconds=1.0, check_wrench=True)
    assert quiet["max_cop_vs_wrench_m"] < 1e-3
    pushed = stand(
        name, seconds=2.0, check_wrench=True, push_force=np.array([0.0, push_n, 0.0]), push_window=(0.5, 0.7)
    )
    assert pushed["max_cop_vs_wrench_m"] < 1e-3
    assert not pushed["fell"]


def test_push_moves_the_cop(g1):
    """The sensors see the push: the CoP shifts sideways while the base is pushed."""
    plant = Plant(g1)
    plant.step(250)
    y0 = plant.cop()[1]
    plant.push(np.array([0.0, 40.0, 0.0]))
    plant.step(100)
    y1 = plant.cop()[1]
    plant.push(np.zeros(3))
    assert abs(y1 - y0) > 0.005


def test_sensor_forces_carry_the_weight(g1):
    plant = Plant(g1)
    plant.step(500)
    total = sum(plant.foot(s).total for s in SIDES)
    assert total == pytest.approx(g1.mass * GRAVITY, rel=0.02)
    for side in SIDES:
        assert (plant.foot(side).forces > 0).all()  # all four sensors loaded when standing
    polygon = plant.support_polygon()
    assert polygon is not None and len(polygon.vertices) >= 4
    assert polygon.distance(plant.cop()) > 0.01


def test_read_soles_equals_the_separate_readouts(g1):
    """The loop's one-pass sensor read-out gives feet(), cop() and feet_in_contact(), standing, pushed
    onto one foot and with a foot lifted (no load on it)."""
    plant = Plant(g1)
    plant.step(250)
    seen = set()
    for push in (0.0, 60.0, 200.0):
        plant.push(np.array([0.0, push, 0.0]))
        for _ in range(40):
            plant.step(5)
            feet, zmp, loaded = plant.read_soles()
            ref_feet = plant.feet()
            for a, b in zip(feet, ref_feet, strict=True):
                np.testing.assert_array_equal(a.forces, b.forces)
                np.testing.assert_array_equal(a.points, b.points)
            ref_zmp = plant.cop()
            assert (zmp is None) == (ref_zmp is None)
            if zmp is not None:
                np.testing.assert_allclose(zmp, ref_zmp, atol=1e-15)
            assert loaded == plant.feet_in_contact()
            seen.add(tuple(loaded))
    plant.push(np.zeros(3))
    assert len(seen) >= 2  # both feet, and one foot (pushed off the other)


def test_q_from_qpos_of_a_stack_equals_one_by_one(g1):
    plant = Plant(g1)
    rng = np.random.default_rng(2)
    qposes = np.stack([plant.map.qpos_from_q(g1.random_configuration(rng)) for _ in range(5)])
    batch = plant.map.q_from_qpos(qposes)
    for qpos, q in zip(qposes, batch, strict=True):
        np.testing.assert_array_equal(q, plant.map.q_from_qpos(qpos))


def _mesh_boxes(plant: Plant) -> np.ndarray:
    """World bounding boxes (min corner, max corner) of each mesh geom's vertices at the initial pose."""
    m, d = plant.model, plant.data
    mujoco.mj_kinematics(m, d)
    out = []
    for g in np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_MESH):
        k = m.geom_dataid[g]
        v = m.mesh_vert[m.mesh_vertadr[k] : m.mesh_vertadr[k] + m.mesh_vertnum[k]]
        w = v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        out.append(np.r_[w.min(axis=0), w.max(axis=0)])
    return np.array(out)


def test_video_meshes_are_decimated_in_place(g1):
    """The render-only scene's meshes keep about a tenth of their faces, where they were: each mesh's world
    bounding box within 2 cm of the full mesh's (decimation trims thin parts by up to 1.4 cm; a misplaced or
    mis-scaled mesh is off by far more)."""
    full, light = Plant(g1, visual=True), Plant(g1, visual=True, mesh_fraction=0.1)
    assert light.model.nmeshface < 0.2 * full.model.nmeshface
    a, b = _mesh_boxes(full), _mesh_boxes(light)
    assert len(a) > 20 and np.abs(a - b).max() < 0.02
