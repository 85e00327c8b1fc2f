"""A compiled row program: the rows of a list of tasks in one compiled call (numba, `wbc.jit`).

The QP's hot path stacks its tasks' rows every tick (`wbc.qp.QPSolver`). Task by task, each `residual` is a
few numpy operations or a compiled call, and their Python cost was most of the rows' time. A task that can be
described by arrays (`Task.program`: a frame pose, the CoG, a joint selection) is evaluated here instead, with
the numbers of its `residual` (the same operations in the same order: `tests/test_task_program.py` checks them
bit for bit); any other task (`Task.program` None) still gives its rows through `residual`, which the program
copies into place. A task's per-tick parameters (``params``: the gain, then the targets, which each task keeps
up to date in place) are read where they are when every task's lie in one arena (`tasks.base.param_array`, where
the library's tasks keep them), else gathered into the program's float array by one copy before each call.

Kinds and their floats (after the gain, `floats[0]`):

- ``EXTERNAL``: rows from `residual`, after the compiled ones, with their count given (``{"kind": EXTERNAL,
  "rows": m}``). A task with no `program` at all is external too, its count taken from one `residual` when
  the program is made.
- ``CENTROIDAL`` (`tasks.kinematic.AngularMomentumTask`): floats[0] is its scale 1 / (M h²), then ω_des (3);
  rows = A_G's angular rows × scale. Computing A_G (`KinematicState.A_G`, pinocchio's centroidal map) also
  refreshes pinocchio's CoG: the CoG tasks before it in the list read the CoG of before, those after it the
  refreshed one, as their residuals in that order would.
- ``FRAME`` (`tasks.kinematic.FrameTask`): R_des row by row (9), p_des (3); the frame's placement is read from
  `KinematicState.frame_poses`; rows = the kept rows of the 6 (`FrameTask.set_mask`).
- ``COG`` (`tasks.kinematic.CoGTask`): p_des (3), v_des (3) [m, m/s]; rows = its axes of `J_com`, its columns
  only when it has `joints`.
- ``SELECTION`` (`tasks.kinematic.PostureTask`): θ_des (m), θ̇_des (m) [rad, rad/s]; its b only (a selection
  task's A is implied by its indices).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tasks.base import Task, arena_offset, layout_epoch
from tasks.kernels import frame_rows_local
from wbc.jit import AVAILABLE, njit

EXTERNAL, FRAME, COG, SELECTION, CENTROIDAL = 0, 1, 2, 3, 4
# the int columns of a task's row in `ints`: its kind, first row (into b, and A for a dense task), row count,
# first float, `_AUX` (FRAME: the frame id; COG: 1 when it comes after a centroidal task), Jlog6 (FRAME), first
# index in `idx` and the count of its first index list
_KIND, _ROW0, _NROWS, _F0, _AUX, _LOGJ, _I0, _NI = range(8)


@njit
def _run(ints, idx, floats, colmask, poses, J_world, com, J_com, q, A_G, com_after, A, b):
    """Every non-external task's rows into A, b (dense tasks) or b (selection tasks: their values only)."""
    nv = J_world.shape[1]
    J6 = np.empty((6, nv))
    b6 = np.empty(6)
    R = np.empty((3, 3))
    p = np.empty(3)
    R_des = np.empty((3, 3))
    p_des = np.empty(3)
    for t in range(ints.shape[0]):
        kind, r0, m, f0 = ints[t, _KIND], ints[t, _ROW0], ints[t, _NROWS], ints[t, _F0]
        i0, ni = ints[t, _I0], ints[t, _NI]
        gain = floats[f0]
        if kind == FRAME:
            fid = ints[t, _AUX]
            for i in range(3):
                for j in range(3):
                    R[i, j] = poses[fid, i + 3 * j]
                    R_des[i, j] = floats[f0 + 1 + 3 * i + j]
                p[i] = poses[fid, 9 + i]
                p_des[i] = floats[f0 + 10 + i]
            frame_rows_local(
                R, p, R_des, p_des, J_world, idx[i0 : i0 + ni], gain, ints[t, _LOGJ] != 0, J6, b6
            )
            rows = idx[i0 + ni : i0 + ni + m]
            for k in range(m):
                r = rows[k]
                for j in range(nv):
                    A[r0 + k, j] = J6[r, j]
                b[r0 + k] = b6[r]
        elif kind == COG:
            rows = idx[i0 : i0 + m]
            masked = ni != 0
            c = com_after if ints[t, _AUX] != 0 else com
            for k in range(m):
                a = rows[k]
                if masked:
                    for j in range(nv):
                        A[r0 + k, j] = J_com[a, j] * colmask[t, j]
                else:
                    for j in range(nv):
                        A[r0 + k, j] = J_com[a, j]
                b[r0 + k] = (floats[f0 + 1 + a] - c[a]) * gain + floats[f0 + 4 + a]
        elif kind == SELECTION:
            for k in range(m):
                b[r0 + k] = (q[idx[i0 + k]] - floats[f0 + 1 + k]) * -gain + floats[f0 + 1 + m + k]
        elif kind == CENTROIDAL:
            for k in range(3):
                for j in range(nv):
                    A[r0 + k, j] = A_G[3 + k, j] * gain
                b[r0 + k] = floats[f0 + 1 + k]


_WARM = [False]


def warm_up() -> None:
    """Load `_run` from numba's cache (compiling it on a machine's first run, some seconds) for the argument
    types `RowProgram.run` passes, on scratch arrays: `QPSolver` calls it at construction, so that no control
    tick pays for it (a live loop's first tick would otherwise stall past its watchdogs)."""
    if _WARM[0] or not AVAILABLE:
        return
    _run(*scratch_args(7))
    _WARM[0] = True


def scratch_args(nv: int) -> tuple:
    """`_run`'s arguments for an empty program over nv velocities, of the types `RowProgram.kernel_args` gives
    (for the warm-ups of `_run` and of the kernels that call it)."""
    poses = np.zeros((1, 12))
    poses.flags.writeable = False  # (as `KinematicState.frame_poses`)
    c3 = np.zeros(3)
    return (
        np.zeros((0, 8), dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros(1), np.zeros((1, nv)), poses,
        np.zeros((6, nv), order="F"), c3, np.zeros((3, nv)), np.zeros(nv + 1), np.zeros((6, nv)), c3,
        np.zeros((0, nv)), np.zeros(0),
    )  # fmt: skip


class RowProgram:
    """The rows of three groups of tasks, evaluated by `run(state)` in one compiled call into arrays it owns
    (overwritten by every `run`: copy them to keep them): hard contacts (`contact_rows`: A, b), dense tasks
    (`dense_rows`: A, b, and `dense_counts`, each task's number of rows, int64) and selection tasks
    (`selection_b`: their values only; a selection task's A is implied by its indices), each group stacked in
    the order given. `stale()` is True once a task's row layout may have changed (`FrameTask.set_mask`): the
    program must then be made again."""

    def __init__(self, contacts: list[Task], dense: list[Task], selection: list[Task], nv: int):
        self.tasks = [*contacts, *dense, *selection]
        self.groups = (len(contacts), len(dense), len(selection))
        self.nv = nv
        self._specs = [t.program() if AVAILABLE else None for t in self.tasks]
        self.epoch = layout_epoch()
        self.cache: dict[str, Any] = {}  # the caller's views of the groups (made once, the arrays are ours)
        self._built = False

    def _build(self, state: Any) -> None:
        n_c, n_d, _ = self.groups
        counts = []
        for t, (task, spec) in enumerate(zip(self.tasks, self._specs, strict=True)):
            if spec is None:  # no program: its row count from one residual (see EXTERNAL for side effects)
                A, bb = task.residual(state)
                counts.append(len(bb) if t >= n_c + n_d else A.shape[0])
            else:
                counts.append(spec["rows"])
        self.ints = np.zeros((len(self.tasks), 8), dtype=np.int64)
        self.colmask = np.zeros((max(len(self.tasks), 1), self.nv))
        self.external: list[tuple[Task, int, int, bool]] = []
        rows_c, rows_d = sum(counts[:n_c]), sum(counts[n_c : n_c + n_d])
        self.A = np.zeros((rows_c + rows_d, self.nv))  # the selection tasks' values follow in b only
        self.b = np.zeros(sum(counts))
        params = [spec["params"] for spec in self._specs if spec is not None and spec["kind"] != EXTERNAL]
        floats = np.zeros(max(sum(len(a) for a in params), 1))
        # the tasks' parameters read where they are when they all lie in one arena (no copy per tick)
        where = [arena_offset(a) for a in params]
        arena = where[0][0] if where and where[0] is not None else None
        self.in_place = arena is not None and all(w is not None and w[0] is arena for w in where)
        idx: list[int] = []
        row = f0 = k = 0
        self.centroidal = False  # a centroidal task met so far (then: after the loop, any)
        for t, (task, spec) in enumerate(zip(self.tasks, self._specs, strict=True)):
            m = counts[t]
            ints = self.ints[t]
            ints[_ROW0], ints[_NROWS], ints[_F0], ints[_I0] = row, m, f0, len(idx)
            if spec is None or spec["kind"] == EXTERNAL:
                ints[_KIND] = EXTERNAL
                self.external.append((task, row, m, t >= n_c + n_d))
            else:
                ints[_KIND] = spec["kind"]
                ints[_AUX] = spec.get("frame", int(self.centroidal and spec["kind"] == COG))
                ints[_LOGJ] = int(spec.get("log_jacobian", False))
                first, second = spec.get("index", ()), spec.get("index2", ())
                columns = spec.get("columns")
                ints[_NI] = len(first) if spec["kind"] != COG else int(columns is not None)
                idx.extend(int(i) for i in first)
                idx.extend(int(i) for i in second)
                # a CoG task on some joints: its other columns 0 (as `CoGTask.jacobian`)
                if columns is not None:
                    self.colmask[t, np.asarray(columns, dtype=int)] = 1.0
                if self.in_place:
                    ints[_F0] = where[k][1]  # type: ignore[index]
                f0 += len(spec["params"])
                k += 1
                self.centroidal = self.centroidal or spec["kind"] == CENTROIDAL
            row += m
        self.compiled = bool(params)
        if self.in_place:
            self.floats, self._params, self._used = arena, [], floats[:0]
        else:
            self.floats = floats
            self._params = params  # the tasks' own arrays, copied into `floats` by every run
            self._used = floats[:f0]
        self.idx = np.array(idx if idx else [0], dtype=np.int64)
        self._no_A_G = np.zeros((6, self.nv))
        # the groups' views into A and b (made once: the arrays are the program's own)
        self.contact_counts = np.array(counts[:n_c], dtype=np.int64)
        self.contact_rows = (self.A[:rows_c], self.b[:rows_c])
        self.dense_counts = np.array(counts[n_c : n_c + n_d], dtype=np.int64)
        self.dense_rows = (self.A[rows_c:], self.b[rows_c : rows_c + rows_d])
        self.selection_b = self.b[rows_c + rows_d :]
        # (the contact rows, the dense rows, the main contact's rows) for a kernel that splits A and b itself
        self.split = (rows_c, rows_d, int(counts[0]) if n_c else 0)
        self.fusable = self.compiled and not self.external  # all its rows from `kernel_args`' one call
        self._built = True

    def stale(self) -> bool:
        """True once some task's row layout changed since the program was made (`tasks.base.layout_epoch`)."""
        return self.epoch != layout_epoch()

    def build(self, state: Any) -> RowProgram:
        """Lay the program out (once, on its first `run` otherwise); returns it."""
        if not self._built:
            self._build(state)
        return self

    def kernel_args(self, state: Any) -> tuple:
        """`_run`'s arguments at `state`, this tick's gains and targets copied in (a built, compiled program)."""
        return (self.ints, self.idx, *self.tick_args(state))

    def tick_args(self, state: Any) -> tuple:
        """`kernel_args` without the program's constant `ints` and `idx`, for a kernel that calls `_run` with them
        packed (`wbc.fastqp.solve_program`)."""
        if self._params:  # this tick's gains and targets, in one copy (none when read in their arena)
            np.concatenate(self._params, out=self._used)
        com = state.p_world_com
        if self.centroidal:  # (A_G refreshes the CoG that `com` views: the value of before, copied)
            com, A_G = com.copy(), state.A_G
        else:
            A_G = self._no_A_G
        return (
            *(self.floats, self.colmask, state.frame_poses, state.J_world, com, state.J_com, state.q, A_G),
            *(state.p_world_com, self.A, self.b),
        )

    def run(self, state: Any) -> None:
        """Every group's rows at `state` (a `KinematicState` with `frame_poses`)."""
        if not self._built:
            self._build(state)
        A, b = self.A, self.b
        if self.compiled:
            _run(*self.kernel_args(state))
        for task, r0, m, values_only in self.external:
            A_t, b_t = task.residual(state)
            if not values_only:
                A[r0 : r0 + m] = A_t
            b[r0 : r0 + m] = b_t


__all__ = ["CENTROIDAL", "COG", "EXTERNAL", "FRAME", "SELECTION", "RowProgram", "scratch_args", "warm_up"]
