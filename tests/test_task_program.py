"""The compiled row program (`tasks.program`): the same rows as the tasks' own `residual`, bit for bit, and the
same QP answers with it as without."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from tasks.kinematic import AngularMomentumTask, CoGTask, FootContactTask, FrameTask, PostureTask
from tasks.limits import JointPositionLimits, JointVelocityLimits
from tasks.program import RowProgram
from wbc import fastqp
from wbc.controller import QPConfig, QPController
from wbc.model import RobotModel
from wbc.qp import QPSolver, StackEntry, TaskStack
from wbc.reference import Reference
from wbc.state import KinematicState


class _PlainFrame(FrameTask):
    """A task without a program: the program takes its rows from `residual`."""

    def program(self):
        return None


class _PlainPosture(PostureTask):
    def program(self):
        return None


def _random_state(robot: RobotModel, state: KinematicState, rng) -> None:
    q = pin.randomConfiguration(robot.model, -1.5 * np.ones(robot.nq), 1.5 * np.ones(robot.nq))
    q[3:7] = pin.Quaternion(pin.SE3.Random().rotation).coeffs()
    state.update(pin.normalize(robot.model, q))


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
def test_program_rows_are_the_residuals_bit_for_bit(robot_name) -> None:
    """Every kind (frame with and without Jlog6, a masked frame, CoG on all axes and on some axes and joints,
    centroidal angular momentum, selection) and external tasks (without a program) over random states and
    targets: A and b equal to the residuals stacked in the list's order, exactly."""
    robot = RobotModel(robot_name)
    state = KinematicState(robot)
    rng = np.random.default_rng(5)
    upright = FrameTask(robot, 1, gain=3.0, log_jacobian=True)
    upright.set_mask(np.array([False, False, False, True, True, False]))
    dense = [
        FootContactTask(robot, "left"),
        FrameTask(robot, robot.sole_frame_id["right"], gain=20.0, log_jacobian=True),
        upright,
        CoGTask(gain=7.0),
        CoGTask(gain=3.0, axes=(0, 1), joints=np.arange(12, robot.nj)),
        _PlainFrame(robot, robot.model.nframes - 1, gain=2.0),
        AngularMomentumTask(robot),  # (its A_G refreshes pinocchio's CoG: the CoG task after it reads that)
        CoGTask(gain=5.0, axes=(1,)),
    ]
    sel = [
        PostureTask(robot, gain=5.0),
        PostureTask(robot, robot.joint_names[3:9], gain=2.0),
        _PlainPosture(robot, robot.joint_names[:4], gain=1.0),
    ]
    contacts = [FootContactTask(robot, "right")]
    prog = RowProgram(contacts, dense, sel, robot.nv)
    ref_state = KinematicState(
        robot
    )  # the residuals in the stack's order, on a state the program did not touch
    for _ in range(25):
        _random_state(robot, state, rng)
        ref_state.update(state.q)
        for task in dense:
            if isinstance(task, FrameTask):
                task.set_target(pin.SE3.Random())
            elif isinstance(task, CoGTask):
                task.set_target(rng.normal(size=3), rng.normal(size=3))
            else:
                task.set_target(rng.normal(size=3))
        for task in sel:
            task.set_target(rng.normal(size=robot.nj), rng.normal(size=robot.nj))
        contacts[0].set_target(pin.SE3.Random())
        prog.run(state)
        A_c, b_c = contacts[0].residual(ref_state)
        assert np.array_equal(prog.contact_rows[0], A_c) and np.array_equal(prog.contact_rows[1], b_c)
        rows = [task.residual(ref_state) for task in dense]
        A, b = prog.dense_rows
        assert np.array_equal(A, np.concatenate([r[0] for r in rows]))
        assert np.array_equal(b, np.concatenate([r[1] for r in rows]))
        b_sel = np.concatenate([task.residual(ref_state)[1] for task in sel])
        assert np.array_equal(prog.selection_b, b_sel)
    assert prog.contact_counts.tolist() == [6]
    assert prog.dense_counts.tolist() == [6, 6, 2, 3, 2, 6, 3, 1]


def test_frame_poses_are_the_frame_placements() -> None:
    """`KinematicState.frame_poses`: row k = oMf[k]'s rotation column by column and its translation, after
    every update; read-only."""
    robot = RobotModel("g1")
    state = KinematicState(robot)
    rng = np.random.default_rng(2)
    assert state.frame_poses is not None and state.frame_poses.shape == (robot.model.nframes, 12)
    for _ in range(3):
        _random_state(robot, state, rng)
        for k in (0, robot.sole_frame_id["left"], robot.model.nframes - 1):
            M = state.oMf[k]
            assert np.array_equal(state.frame_poses[k, :9], M.rotation.reshape(9, order="F"))
            assert np.array_equal(state.frame_poses[k, 9:], M.translation)
    with pytest.raises(ValueError, match="read-only"):
        state.frame_poses[0, 0] = 1.0


def test_a_mask_change_makes_the_program_again() -> None:
    robot = RobotModel("g1")
    state = KinematicState(robot)
    task = FrameTask(robot, robot.sole_frame_id["left"])
    prog = RowProgram([], [task], [], robot.nv)
    prog.run(state)
    assert prog.dense_rows[0].shape == (6, robot.nv) and not prog.stale()
    task.set_mask(np.array([False, False, True, True, True, False]))
    assert prog.stale()
    again = RowProgram([], [task], [], robot.nv)
    again.run(state)
    A = again.dense_rows[0]
    assert np.array_equal(A, task.residual(state)[0]) and A.shape == (3, robot.nv)


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
@pytest.mark.parametrize("mode", ["weighted", "strict"])
def test_the_qp_with_row_programs_answers_as_without(robot_name, mode) -> None:
    """The QP controller over changing targets, λ and supports (double, then single on each side): the same
    joint rates with the row programs as with the tasks' residuals, bit for bit, every tick."""
    robot = RobotModel(robot_name)
    cfg = QPConfig(mode=mode, stack="eq13" if mode == "strict" else "eq19")
    on, off = QPController(robot, cfg), QPController(robot, dataclasses.replace(cfg, row_programs=False))
    s_on, s_off = KinematicState(robot), KinematicState(robot)
    q_on, q_off = robot.q_nominal.copy(), robot.q_nominal.copy()
    rng = np.random.default_rng(11)
    theta = robot.q_nominal[7:].copy()
    for k in range(240):
        support = ("double", "left", "double", "right")[k // 60]
        theta = theta + 0.02 * rng.normal(size=robot.nj)
        lam = float(rng.uniform())  # (λ weights the upper-body CoG and angular-momentum rows)
        ref = Reference(theta_K=theta, theta_dot_K=np.zeros(robot.nj), support=support, lam=lam)
        s_on.update(q_on)
        s_off.update(q_off)
        v_on, v_off = on.step(s_on, ref), off.step(s_off, ref)
        assert np.array_equal(v_on, v_off), (k, np.abs(v_on - v_off).max())
        q_on = pin.integrate(robot.model, q_on, v_on * cfg.dt)
        q_off = pin.integrate(robot.model, q_off, v_off * cfg.dt)
    assert on.solver.programs and not off.solver.programs


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
def test_the_fused_qp_answers_as_the_calls_one_by_one(robot_name, monkeypatch) -> None:
    """The weighted QP's row program, joint-rate bounds and QP in one compiled call (`fastqp.solve_program`) give
    the joint rates of the three calls, bit for bit, every tick: changing targets, λ and supports, joints driven
    into their limits (bounds active)."""
    calls = []
    fused_call = fastqp.solve_program
    monkeypatch.setattr(fastqp, "solve_program", lambda *a: calls.append(1) or fused_call(*a))
    robot = RobotModel(robot_name)
    cfg = QPConfig()
    on, off = QPController(robot, cfg), QPController(robot, dataclasses.replace(cfg, fused=False))
    s_on, s_off = KinematicState(robot), KinematicState(robot)
    q_on, q_off = robot.q_nominal.copy(), robot.q_nominal.copy()
    rng = np.random.default_rng(5)
    theta = robot.q_nominal[7:].copy()
    at_bound = 0
    for k in range(240):
        support = ("double", "left", "double", "right")[k // 60]
        theta = np.clip(theta + 0.05 * rng.normal(size=robot.nj), robot.q_lower - 0.2, robot.q_upper + 0.2)
        ref = Reference(
            theta_K=theta, theta_dot_K=np.zeros(robot.nj), support=support, lam=float(rng.uniform())
        )
        s_on.update(q_on)
        s_off.update(q_off)
        n = len(calls)
        v_on, v_off = on.step(s_on, ref), off.step(s_off, ref)
        assert len(calls) == n + 1, k  # (the fused call, once; none for `off`)
        assert np.array_equal(v_on, v_off), (k, np.abs(v_on - v_off).max())
        at_bound += on.solver.info.active_set_hits > 0
        q_on = pin.integrate(robot.model, q_on, v_on * cfg.dt)
        q_off = pin.integrate(robot.model, q_off, v_off * cfg.dt)
    assert at_bound > 20, at_bound


def _held_feet(robot: RobotModel, dtheta: float) -> tuple[KinematicState, list[FootContactTask]]:
    """The state at the nominal posture with every joint moved by dtheta [rad], both soles held there."""
    state = KinematicState(robot)
    q = robot.q_nominal.copy()
    q[7:] += dtheta
    state.update(q)
    feet = [FootContactTask(robot, s) for s in ("left", "right")]
    for foot in feet:
        foot.hold(state)
    return state, feet


def test_a_task_without_a_program_or_other_bounds_take_the_calls_one_by_one(monkeypatch) -> None:
    """The fused call needs every row from the program and the controllers' pair of bounds: with a task that has
    no program, or another list of bounds, the solver makes the calls one by one, with the same answer as a
    solver that never fuses."""
    calls = []
    fused_call = fastqp.solve_program
    monkeypatch.setattr(fastqp, "solve_program", lambda *a: calls.append(1) or fused_call(*a))
    robot = RobotModel("g1")
    state, feet = _held_feet(robot, 0.1)

    def solver(posture_type, bounds, fused):
        posture = posture_type(robot, gain=1.0 / 0.002)
        posture.set_target(robot.q_nominal[7:])
        stack = TaskStack(bounds=bounds)
        stack.hard_contacts = feet
        stack.add(CoGTask(gain=10.0), level=1, weight=10.0)
        stack.add(posture, level=1, weight=1.0)
        return QPSolver(stack, fused=fused)

    pair = [JointPositionLimits(robot, 0.002), JointVelocityLimits(robot)]
    for posture_type, bounds in ((PostureTask, pair), (_PlainPosture, pair), (PostureTask, pair[:1])):
        n = len(calls)
        v = solver(posture_type, bounds, True).solve(state)
        assert len(calls) == n + (posture_type is PostureTask and len(bounds) == 2)
        assert np.array_equal(v, solver(posture_type, bounds, False).solve(state))


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
def test_the_fused_call_kept_from_the_last_tick_follows_every_change_of_the_stack(robot_name) -> None:
    """The last tick's fused call is reused only for the same entries, contacts, bounds and row layout: with an
    entry switched off and on, weights changed in place, an entry added and removed, the contacts list and the
    bounds list edited in place (an item removed and put back, an item replaced by another object: the same
    lengths and weights) and a task's mask changed, each tick's joint rates are those of a solver made afresh
    for that tick."""
    robot = RobotModel(robot_name)
    state, feet = _held_feet(robot, 0.05)
    hand = FrameTask(robot, robot.model.getFrameId(robot.model.frames[-1].name), gain=50.0)
    hand.set_target(pin.SE3(state.oMf[hand.frame_id].rotation, state.oMf[hand.frame_id].translation + 0.02))
    posture = PostureTask(robot, gain=1.0 / 0.002)
    posture.set_target(robot.q_nominal[7:] + 0.3)
    pair = [JointPositionLimits(robot, 0.002), JointVelocityLimits(robot)]
    stack = TaskStack(bounds=list(pair))
    stack.hard_contacts = list(feet)
    e_cog = stack.add(CoGTask(gain=10.0), level=1, weight=10.0)
    e_hand = stack.add(hand, level=1, weight=3.0)
    stack.add(posture, level=1, weight=1.0)
    other_posture = PostureTask(robot, gain=1.0 / 0.002)
    other_posture.set_target(robot.q_nominal[7:] - 0.3)
    other_foot = FootContactTask(robot, "right")
    other_foot.set_target(pin.SE3(feet[1].T_des.rotation, feet[1].T_des.translation + 0.01))
    kept = QPSolver(stack)
    edits = [
        lambda: None,
        lambda: setattr(e_hand, "weight", 0.0),
        lambda: setattr(e_hand, "weight", 3.0),
        lambda: setattr(e_cog, "weight", 40.0),
        lambda: stack.add(PostureTask(robot, joints=robot.joint_names[-3:], gain=20.0), weight=5.0),
        lambda: stack.entries.pop(),
        lambda: stack.hard_contacts.pop(),
        lambda: stack.hard_contacts.append(feet[1]),
        lambda: stack.bounds.pop(),
        lambda: stack.bounds.append(pair[1]),
        # the same lengths and weights, other objects
        lambda: stack.entries.__setitem__(2, StackEntry(other_posture, level=1, weight=1.0)),
        lambda: stack.hard_contacts.__setitem__(1, other_foot),
        lambda: stack.bounds.__setitem__(1, JointVelocityLimits(robot, scale=0.5)),
        lambda: hand.set_mask(np.array([True, True, True, False, False, False])),
        lambda: None,
    ]
    seen = set()
    for k, edit in enumerate(edits):
        edit()
        v = kept.solve(state)
        fresh = QPSolver(stack).solve(state)
        assert np.array_equal(v, fresh), (k, np.abs(v - fresh).max())
        seen.add(v.tobytes())
    assert len(seen) >= 9  # (the edits change the answer)


def _cog_posture_stack(robot: RobotModel, dtheta: float) -> tuple[KinematicState, TaskStack]:
    """Both soles held at the nominal posture moved by dtheta [rad], the CoG (weight 10) and a posture task over
    every joint (weight 1, its target 0.3 rad away on two joints: their rate bounds active), the pair of bounds."""
    state, feet = _held_feet(robot, dtheta)
    stack = TaskStack(bounds=[JointPositionLimits(robot, 0.002), JointVelocityLimits(robot)])
    stack.hard_contacts = feet
    stack.add(CoGTask(gain=10.0), weight=10.0)
    posture = PostureTask(robot, gain=1.0 / 0.002)
    target = robot.q_nominal[7:].copy()
    target[[14, 20]] += 0.3
    posture.set_target(target)
    stack.add(posture, weight=1.0)
    return state, stack


def test_a_copied_or_pickled_solver_makes_its_fused_call_again() -> None:
    """A deep copy or a pickle of a stack and its solver after a tick: the copy's tasks are its own (its fused call
    is not the original's, which would pass the identity check and read the original's parameters): a gain
    changed on the copy reaches its answer, as a solver made afresh on the copied stack gives it."""
    import copy
    import pickle

    robot = RobotModel("g1")
    state, stack = _cog_posture_stack(robot, 0.05)
    solver = QPSolver(stack)
    solver.solve(state)
    for twin in (copy.deepcopy((stack, solver)), pickle.loads(pickle.dumps((stack, solver)))):
        stack_c, solver_c = twin
        stack_c.entries[0].task.gain = 40.0
        v = solver_c.solve(state)
        assert np.array_equal(v, QPSolver(stack_c).solve(state))
        assert not np.array_equal(v, solver.solve(state))  # (the original's gain is 10)


def test_a_compiled_qp_that_did_not_settle_leaves_no_residual_in_the_info() -> None:
    """The fused call's active set stopped before it settled (no iteration allowed): the Python path answers,
    and the info holds that answer's residuals as without the fused call, not the unsettled iterate's."""
    robot = RobotModel("g1")
    state, stack = _cog_posture_stack(robot, 0.05)
    infos = []
    for fused in (True, False):
        solver = QPSolver(stack, fused=fused)
        solver.max_active_set_iterations = 0
        v = solver.solve(state)
        infos.append((v, solver.info.max_eq_residual, solver.info.max_bound_violation, solver.info.compiled))
    (v_on, *info_on), (v_off, *info_off) = infos
    assert np.array_equal(v_on, v_off) and info_on == info_off and not info_on[2]


def test_a_weight_changed_in_place_reaches_the_kept_fused_call() -> None:
    """A weight kept as a 0-d array and changed in place between ticks (the same object, another value)."""
    robot = RobotModel("g1")
    state, stack = _cog_posture_stack(robot, 0.05)
    stack.entries[0].weight = np.array(10.0)
    solver = QPSolver(stack)
    solver.solve(state)
    stack.entries[0].weight[...] = 2.0
    assert np.array_equal(solver.solve(state), QPSolver(stack).solve(state))


def test_an_arena_is_freed_with_its_last_task() -> None:
    import gc
    import weakref

    from tasks import base

    robot = RobotModel("g1")
    base.param_array(base._ARENA_FLOATS)  # (a full arena: the tasks below start a new one)
    tasks = [PostureTask(robot) for _ in range(3)]
    arena = weakref.ref(base.arena_offset(tasks[0]._params)[0])
    base.param_array(base._ARENA_FLOATS)  # (another: theirs is no longer the one being filled)
    del tasks
    gc.collect()
    assert arena() is None


def test_parameters_in_one_arena_are_read_in_place_and_any_others_copied() -> None:
    """Tasks made by the library keep their parameters in one arena, which the program reads in place (no copy
    per tick); tasks in two arenas, or one with a parameter array of its own, are copied in: the same rows
    every way, after the targets change."""
    from tasks import base

    robot = RobotModel("g1")
    state = KinematicState(robot)
    cog, foot = CoGTask(gain=4.0), FrameTask(robot, robot.sole_frame_id["left"])
    posture = PostureTask(robot, gain=3.0)
    arena, offset = base.arena_offset(cog._params)
    assert np.shares_memory(arena, posture._params) and arena[offset + 1 : offset + 4] is not cog.p_des
    base.param_array(base._ARENA_FLOATS)  # (fills an arena: the next task's parameters lie in another)
    other = CoGTask(gain=2.0, axes=(0, 1))
    assert base.arena_offset(other._params)[0] is not arena
    own = CoGTask(gain=4.0)  # (its parameters in an array of its own, as a task of before the arena)
    own._params = np.array(own._params)
    own._p_des, own._v_des = own._params[1:4], own._params[4:7]
    assert base.arena_offset(own._params) is None and base.arena_offset(cog._params[1:4][::-1]) is None
    progs = {
        "one arena": RowProgram([foot], [cog], [posture], robot.nv),
        "two arenas": RowProgram([foot], [cog, other], [posture], robot.nv),
        "its own": RowProgram([foot], [own], [posture], robot.nv),
    }
    for prog in progs.values():
        prog.run(state)
    assert [p.in_place for p in progs.values()] == [True, False, False]
    for p_des in ([0.1, -0.2, 0.7], [0.3, 0.0, 0.5]):
        cog.p_des = other.p_des = own.p_des = np.array(p_des)
        posture.theta_des = np.full(robot.nj, p_des[0])
        foot.set_target(pin.SE3(np.eye(3), np.array(p_des)))
        want_b = np.concatenate([foot.residual(state)[1], cog.residual(state)[1], posture.residual(state)[1]])
        for name, prog in progs.items():
            prog.run(state)
            got = prog.b if name != "two arenas" else np.delete(prog.b, [9, 10])  # (`other`'s two rows)
            assert np.array_equal(got, want_b), name


def test_gains_and_targets_set_any_way_reach_the_program() -> None:
    """A gain set as an attribute, a target set through `set_target`, through its attribute or followed from
    another task: the program's rows are the residuals' (the parameters are kept in place)."""
    robot = RobotModel("talos")
    state = KinematicState(robot)
    cog, upper = CoGTask(gain=4.0), CoGTask(gain=2.0, axes=(0, 1), joints=np.arange(12, robot.nj))
    posture, foot = PostureTask(robot, gain=3.0), FrameTask(robot, robot.sole_frame_id["left"])
    prog = RowProgram([foot], [cog, upper], [posture], robot.nv)
    prog.run(state)
    cog.gain, posture.gain, foot.gain = 9.0, 0.5, 40.0
    cog.p_des = np.array([0.1, -0.2, 0.7])
    upper.follow(cog)
    posture.theta_des = np.full(robot.nj, 0.3)
    foot.set_target(pin.SE3(pin.utils.rpyToMatrix(0.1, 0.0, 0.2), np.array([0.0, 0.1, 0.05])))
    prog.run(state)
    assert np.array_equal(upper.p_des, cog.p_des) and upper.p_des is not cog.p_des
    assert np.array_equal(prog.contact_rows[1], foot.residual(state)[1])
    assert np.array_equal(
        prog.dense_rows[1], np.concatenate([cog.residual(state)[1], upper.residual(state)[1]])
    )
    assert np.array_equal(prog.selection_b, posture.residual(state)[1])


_FIRST_TICKS = """
import json, sys
import numpy as np
from tasks import kernels, program
from wbc import fastqp
from wbc.balance import polygon, reference as balance_reference
from wbc.controller import QPConfig, QPController
from wbc.model import RobotModel
from wbc.reference import Reference
from wbc.state import KinematicState

from wbc.reference import AnalyticController

robot = RobotModel(sys.argv[1])
ctrls = [QPController(robot, QPConfig()), AnalyticController(robot)]
used = (
    program._run, kernels.frame_rows_local, fastqp.solve_tasks, fastqp.solve_program, polygon.lambda_tick,
    balance_reference._balance_step,
)
before = [len(k.signatures) for k in used]
for ctrl in ctrls:
    state = KinematicState(robot)
    for support in ("double", "left", "double", "right"):
        zmp = state.p_world_com[:2].copy()  # (a measured ZMP: the compiled λ with its lead)
        ctrl.step(state, Reference(theta_K=robot.q_nominal[7:].copy(), support=support, zmp=zmp))
print(json.dumps([before, [len(k.signatures) for k in used]]))
"""


@pytest.mark.parametrize("robot_name", ["g1", "talos"])
def test_no_control_tick_compiles(robot_name) -> None:
    """In a fresh process, the QP and analytic controllers load every compiled kernel their ticks call at
    construction (`tasks.program.warm_up`, `tasks.kernels.warm_up`, `wbc.fastqp.warm_up`, `wbc.balance.polygon.
    warm_up`, `BalanceReference`'s): their first ticks,
    in double and single support, add no compiled signature (`fastqp.solve_program` included:
    `fastqp.warm_up_program`) (a live loop's first tick stalled 0.83 s past its
    watchdog when the row kernel compiled there)."""
    import json
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", _FIRST_TICKS, robot_name],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    before, after = json.loads(out.stdout.strip().splitlines()[-1])
    assert before == after and min(before) >= 1, (before, after)
