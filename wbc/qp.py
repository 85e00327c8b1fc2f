"""QP problems from a task stack: one weighted QP, or a strict hierarchy of lexicographic QPs.

Letters follow qpsolvers: minimize ½ xᵀ H x + fᵀ x subject to E x = e, G x ≤ h, lb ≤ x ≤ ub.

Variables. By default x = v (nv) and every hard contact is a block of equality rows (Eq. 10). With
`eliminate=True` the first hard contact (the main support foot F) is eliminated exactly: x = θ̇ (nj),
v = S x + s₀ (`wbc.reference.SupportBasis`, Eq. 9), and the other hard contacts become equality rows.
The optimum is the same; the first costs fewer Python-level operations per tick. A task's rows A v ≈ b become (A S) x ≈ b − A s₀, and each task
enters the objective as weight² ‖A x − b‖² (costs are on the residual). `damping` adds damping·‖v‖².

Strict mode. Levels are solved in increasing order; each is solved over x = x_k + Z_k y, where Z_k spans
the null space of every equality and every higher level's rows, so the higher levels' optima are held
exactly as equalities (an infeasible level keeps its least-squares optimum: its slack is held, not
zeroed). Bounds and inequalities are kept at every level.

Shortcut. Each QP is first solved with its equalities only (a KKT system). If that point satisfies every
bound and inequality it is the exact optimum of the QP (convexity), and the backend is not called. When a
bound would be violated, the backend solves the full QP. `shortcut=False` always calls the backend.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import operator
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dgesv, dposv

from tasks import program
from tasks.base import Bounds, Inequality, Task, layout_epoch
from tasks.kinematic import FrameTask
from tasks.limits import combined_rate_bounds, rate_bounds_args
from tasks.program import RowProgram
from wbc import fastqp
from wbc.errors import ConfigError, SolverError
from wbc.reference import SupportBasis
from wbc.state import KinematicState

log = logging.getLogger(__name__)

BACKENDS = ("daqp", "proxqp", "osqp")
# Regularization (relative to the Hessian's largest diagonal) of the strict hierarchy's levels above the last,
# whose Hessians are rank-deficient by nature. DAQP (1e-12) and ProxQP (0: it is proximal itself) solve them
# to 1e-8; OSQP (first order)
# does not converge on such ill-conditioned levels below ~1e-7, which limits its strict-mode accuracy to ~1e-6.
_LEVEL_REG = {"daqp": 0.0, "proxqp": -1e-12, "osqp": 1e-7 - 1e-12}  # on top of the 1e-12 of every level
MODES = ("weighted", "strict")
_INF = 1e20


def _fresh_rows(arrays: list[np.ndarray]) -> np.ndarray:
    """The arrays stacked along their first axis for a compiled kernel: a single one as it is when it is already
    C-ordered, writeable float64 (numba compiles one signature per layout and per read-only flag), else a copy."""
    if len(arrays) == 1:
        a = arrays[0]
        if a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable:
            return a
    return np.concatenate(arrays).astype(np.float64, copy=False)


def available_backends() -> list[str]:
    mods = {"daqp": "daqp", "proxqp": "proxsuite", "osqp": "osqp"}
    return [b for b in BACKENDS if importlib.util.find_spec(mods[b]) is not None]


def check_backend(name: str) -> str:
    valid = [*BACKENDS, "placo"]
    if name not in valid:
        raise SolverError(f"unknown QP backend {name!r}; valid backends: {', '.join(valid)}")
    if name != "placo" and name not in available_backends():
        raise SolverError(
            f"QP backend {name!r} is not installed; installed backends: {', '.join(available_backends())}"
        )
    return name


@dataclass(eq=False)  # (entries are compared by identity: a plan or call is kept per set of them)
class StackEntry:
    task: Task
    level: int = 1
    weight: float = 1.0


@dataclass
class TaskStack:
    """Tasks with a priority level (lower is more important) and a weight; hard contacts; constraints."""

    entries: list[StackEntry] = field(default_factory=list)
    hard_contacts: list[Task] = field(default_factory=list)  # first one is eliminated (main support foot)
    bounds: list[Bounds] = field(default_factory=list)
    inequalities: list[Inequality] = field(default_factory=list)

    def add(self, task: Task, level: int = 1, weight: float = 1.0) -> StackEntry:
        entry = StackEntry(task, level, weight)
        self.entries.append(entry)
        return entry

    def active(self) -> list[StackEntry]:
        """Entries with a positive weight."""
        return [e for e in self.entries if e.weight > 0]

    def levels(self) -> list[list[StackEntry]]:
        out: dict[int, list[StackEntry]] = {}
        for e in self.entries:
            if e.weight > 0:
                out.setdefault(e.level, []).append(e)
        return [out[k] for k in sorted(out)]


class _FusedCall:
    """A weighted tick's one compiled call (`QPSolver._solve_fused`), made once per set of entries, hard contacts
    and bounds: the row program, the entries it stacks, the call's packed arguments (`fastqp.pack_program`:
    lay, fp, and the weights' views into fp) and the objects it was made for (`attach`: the stack's entries,
    of which `dense` and `sel` are those of a positive weight, and the weights last copied in)."""

    __slots__ = (
        *("prog", "dense", "sel", "ws", "w2s", "lay", "fp", "contacts", "bounds", "epoch"),
        *("entries", "weights", "positive", "no_poses", "dense_at", "sel_at"),
    )

    def __init__(self, prog, dense, sel, ws, w2s, lay, fp, contacts, bounds, epoch):
        self.prog, self.dense, self.sel, self.ws, self.w2s = prog, dense, sel, ws, w2s
        self.lay, self.fp = lay, fp
        self.contacts, self.bounds, self.epoch = contacts, bounds, epoch
        self.entries: list[StackEntry] = []
        self.weights: list[float] = []
        self.positive: list[bool] = []
        self.no_poses = False
        self.dense_at: list[int] = []
        self.sel_at: list[int] = []

    def attach(self, entries: list[StackEntry], weights: list[float], no_poses: bool) -> None:
        """Made current for the stack's `entries` (their `weights`, in order)."""
        self.entries, self.no_poses = list(entries), no_poses
        at = {id(en): i for i, en in enumerate(entries)}
        self.dense_at = [at[id(en)] for en in self.dense]
        self.sel_at = [at[id(en)] for en in self.sel]
        self.positive = [w > 0 for w in weights]
        self.take(weights)

    def take(self, weights: list[float]) -> None:
        """This tick's weights (the entries', in order) copied in: w for the dense tasks, w² for the selection
        tasks (as `QPSolver._stacked`)."""
        self.weights = list(map(float, weights))  # (values: a weight changed in place is seen as changed)
        self.ws[:] = [weights[i] for i in self.dense_at]
        self.w2s[:] = [weights[i] * weights[i] for i in self.sel_at]


@dataclass
class QPInfo:
    status: str = "ok"
    backend_calls: int = 0
    shortcut_hits: int = 0
    active_set_hits: int = 0
    max_eq_residual: float = 0.0
    max_bound_violation: float = 0.0
    kkt_residual: float | None = None
    compiled: bool = False  # this tick's QPs were all settled by wbc.fastqp


class QPSolver:
    """Builds and solves the stack's QP(s) each tick; `solve(state) -> v` (nv,)."""

    def __init__(
        self,
        stack: TaskStack,
        mode: str = "weighted",
        backend: str = "daqp",
        damping: float = 1e-6,
        tolerance: float = 1e-9,
        shortcut: bool = True,
        eliminate: bool = False,
        compiled: bool = True,
        row_programs: bool = True,
        fused: bool = True,
    ):
        """`eliminate`: solve over θ̇ with the main contact eliminated (v = S θ̇ + s₀) instead of over v with
        every hard contact as equality rows. Both give the same optimum; over v costs fewer operations per
        tick in Python (no S, no per-task reduction, damping on the diagonal) for one larger KKT solve.

        `compiled` (with `shortcut`, and no general inequality in the stack): each QP is built and solved
        by `wbc.fastqp` in one compiled call (main contact eliminated, exact bound active set); a QP it cannot
        settle (active set not converged, singular or non-finite) goes through the Python path below, and
        the backend. The same optimum either way (tested to 1e-10).

        `row_programs` (compiled path): the contact and task rows of the tasks that describe themselves by
        arrays (`Task.program`) in one compiled call per set of tasks (`tasks.program.RowProgram`) instead of
        each task's `residual`; the same numbers (tested bit for bit).

        `fused` (weighted mode, row programs): the row program, the joint-rate bounds and the QP in one compiled
        call (`fastqp.solve_program`) when the tick's tasks all have programs and the bounds are the controllers'
        pair [JointPositionLimits, JointVelocityLimits]; the same numbers as the calls one by one (tested bit for
        bit), without the Python between them."""
        if mode not in MODES:
            raise ConfigError(f"unknown QP mode {mode!r}; valid modes: {', '.join(MODES)}")
        check_backend(backend)
        if backend == "placo":
            raise SolverError("the 'placo' backend is wbc.placo_backend.PlacoSolver, not QPSolver")
        self.stack, self.mode, self.backend = stack, mode, backend
        self.damping, self.tol, self.shortcut, self.eliminate = damping, tolerance, shortcut, eliminate
        self.info = QPInfo()
        self._sel_cache: dict[tuple[int, int], np.ndarray] = {}
        self._slot_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray | slice]] = {}
        self._eq_buffers: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._dependent_stack = False  # strict mode: some level repeats directions of the levels above
        self._bound_template: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.compiled = compiled and fastqp.AVAILABLE
        if self.compiled:
            fastqp.warm_up()
        self.max_active_set_iterations = 30  # compiled path; each adds the violated bounds or frees one
        self._no_rows: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._fixed_template: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._sel_struct: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}  # selection tasks' stacked indices
        self._row_plans: dict[tuple, tuple] = {}  # per set of entries (ids): see _task_rows_unheld
        self._row_counts: dict[tuple, np.ndarray] = {}  # the dense tasks' row counts as an array (read only)
        self._level_plans: dict[tuple, tuple] = {}  # strict: per set of (entry, level), see _level_rows
        self.row_programs = row_programs
        if self.compiled and row_programs:
            program.warm_up()
            fastqp.warm_up_program()
        self.fused = fused
        self._fused_calls: dict[tuple, _FusedCall | None] = {}  # per (entries, contacts, bounds): _fused_call
        self._last_fused: _FusedCall | None = None
        self._programs: dict[tuple, RowProgram] = {}  # per (selection, tasks' ids): see _program

    def __getstate__(self) -> dict:
        # A copy (deepcopy, pickle) has its own stack and tasks, compared by identity: the last tick's fused call,
        # whose program reads the original tasks' parameters, would pass that check and go stale. It is made
        # again on the copy's first tick (the id-keyed caches miss: the copy's objects have other ids).
        state = self.__dict__.copy()
        state["_last_fused"] = None
        return state

    # -- problem data ------------------------------------------------------------------------------

    def _variables(self, state: KinematicState):
        """(basis or None, E, e): the eliminated main contact and the remaining hard equality rows."""
        stack = self.stack
        if not stack.hard_contacts:
            return None, None, None
        if not self.eliminate:
            rows = [c.residual(state) for c in stack.hard_contacts]
            if len(rows) == 1:
                return None, rows[0][0], rows[0][1]
            m = sum(r[0].shape[0] for r in rows)
            buf = self._eq_buffers.get(m)
            if buf is None:
                buf = self._eq_buffers[m] = (np.empty((m, rows[0][0].shape[1])), np.empty(m))
            E, e = buf[0].copy(), buf[1].copy()  # the solver may keep E across levels: no aliasing
            i = 0
            for A, b in rows:
                E[i : i + A.shape[0]] = A
                e[i : i + A.shape[0]] = b
                i += A.shape[0]
            return None, E, e
        main = stack.hard_contacts[0]
        basis = SupportBasis.compute(state, main)
        rows = [basis.reduce(*c.residual(state)) for c in stack.hard_contacts[1:]]
        if not rows:
            return basis, None, None
        if len(rows) == 1:
            return basis, rows[0][0], rows[0][1]
        return basis, np.vstack([r[0] for r in rows]), np.concatenate([r[1] for r in rows])

    def _constraints(
        self,
        state: KinematicState,
        basis: SupportBasis | None,
        n: int,
        ineq_rows: list[tuple[np.ndarray, np.ndarray]],
    ):
        lb_j: np.ndarray | None
        ub_j: np.ndarray | None
        if self.stack.bounds:
            lb_j, ub_j = self.stack.bounds[0].joint_rate_bounds(state)
            for bnd in self.stack.bounds[1:]:
                lo, hi = bnd.joint_rate_bounds(state)
                lb_j, ub_j = np.maximum(lb_j, lo), np.minimum(ub_j, hi)
        else:
            lb_j = ub_j = None
        lb: np.ndarray | None
        ub: np.ndarray | None
        if lb_j is None or ub_j is None:
            lb = ub = None
        elif basis is None:  # x = v: the base is unbounded
            lb, ub = self._base_free_bounds(n)
            lb[6:], ub[6:] = lb_j, ub_j
        else:
            lb, ub = lb_j, ub_j
        G = h = None
        if ineq_rows:
            Gs, hs = [], []
            for Gi, hi_ in ineq_rows:
                if basis is not None:
                    Gi, hi_ = basis.reduce(Gi, hi_)
                Gs.append(Gi)
                hs.append(hi_)
            G, h = np.vstack(Gs), np.concatenate(hs)
        return lb, ub, G, h

    def _inequality_rows(self, state: KinematicState) -> list[tuple[np.ndarray, np.ndarray]]:
        """The stack's inequality rows over v that are not empty (an inequality may have none this tick)."""
        out = []
        for ineq in self.stack.inequalities:
            G, h = ineq.rows(state)
            if G.shape[0]:
                out.append((G, h))
        return out

    # -- solving -------------------------------------------------------------------------------

    def solve(self, state: KinematicState) -> np.ndarray:
        info = self.info
        info.status, info.backend_calls, info.shortcut_hits, info.kkt_residual = "ok", 0, 0, None
        info.active_set_hits, info.compiled = 0, False
        info.max_eq_residual = info.max_bound_violation = 0.0
        ineq_rows = self._inequality_rows(state) if self.stack.inequalities else []
        if self.compiled and self.shortcut:
            try:
                v = self._solve_compiled(state)
            except np.linalg.LinAlgError as exc:  # singular or non-finite: the Python path decides
                log.debug("compiled QP: %s; solving on the Python path", exc)
                v = None
            # an optimum without the inequalities that meets them is the optimum with them (at every level)
            if v is not None and (not ineq_rows or all(np.all(G @ v <= h + self.tol) for G, h in ineq_rows)):
                info.compiled = True
                return v
            info.shortcut_hits = info.active_set_hits = 0
        basis, E, e = self._variables(state)
        n = state.robot.nj if basis is not None else state.robot.nv
        lb, ub, G, h = self._constraints(state, basis, n, ineq_rows)
        if self.mode == "weighted":
            H, f, _ = self._objective(state, basis, n, self.stack.active(), damping=True)
            x = self._qp(H, f, E, e, lb, ub, G, h)
        else:
            x = self._strict(state, basis, E, e, lb, ub, G, h, n)
        return basis.velocity(x) if basis is not None else x

    # -- compiled path ---------------------------------------------------------------------------

    def _solve_compiled(self, state: KinematicState) -> np.ndarray | None:
        """Every QP of the tick in `wbc.fastqp`; None when one needs the backend.

        Strict mode holds a solved level's selection tasks as fixed joint rates and its other rows as
        equalities; a held row whose columns are all fixed joints is implied by them and dropped (so the
        λ level's upper-body CoG rows, whose joints the upper-body imitation then fixes, do not make the
        held set dependent)."""
        if self.mode == "weighted" and self.fused:
            call = self._fused_call(state)
            if call is not None:
                return self._solve_fused(state, call)
        nv, nj = state.robot.nv, state.robot.nj
        active = self.stack.active()
        if self.mode == "weighted":
            plan = self._unheld_plan(active)
        elif self.stack.hard_contacts:
            plan = self._levels_plan(state, active)
        else:
            plan = None
        prog = self._tick_program(state, plan)
        J0, e0, E, e = self._contact_rows(state, nv, prog)
        lb, ub = self._joint_bounds(state)
        info = self.info
        v = np.empty(nv)
        iters = self.max_active_set_iterations
        if self.mode == "weighted":
            fixed, theta_fixed = self._no_fixed(nj)
            rows, _ = self._task_rows(state, active, damping=True, held=False, prog=prog, plan=plan)
            status, _, eq_res, viol = fastqp.solve_tasks(  # type: ignore[call-arg]
                *rows, J0, e0, E, e, lb, ub, fixed, theta_fixed, 0.0, self.tol, iters, v
            )
            if status < 0 or not self._accept(eq_res, viol):
                return None
            info.shortcut_hits += status == 0
            info.active_set_hits += status == 1
            return v
        if J0.shape[0] == 6:  # every level in one compiled call
            ok, n_eq, n_as, eq_res, viol = fastqp.solve_levels(  # type: ignore[call-arg]
                *self._level_rows(state, prog, plan), J0, e0, E, e, lb, ub, self.tol, self._slack, iters, v
            )
            info.max_eq_residual = max(info.max_eq_residual, eq_res)
            info.max_bound_violation = max(info.max_bound_violation, viol)
            if not ok:
                return None
            info.shortcut_hits += n_eq
            info.active_set_hits += n_as
            return v
        fixed, theta_fixed = self._no_fixed(nj)
        levels = self.stack.levels()
        held: list[tuple[np.ndarray, np.ndarray | None, np.ndarray]] = []  # (rows, joint columns, values)
        owned = False
        E_k, e_k = E, e
        for k, entries in enumerate(levels):
            last = k == len(levels) - 1
            rows, parts = self._task_rows(state, entries, damping=last, held=not last)
            # above the last level: a tiny regularization makes the KKT system regular (exact to ~1e-12)
            reg = 0.0 if last else 1e-12
            status, _, eq_res, viol = fastqp.solve_tasks(  # type: ignore[call-arg]
                *rows, J0, e0, E_k, e_k, lb, ub, fixed, theta_fixed, reg, self.tol, iters, v
            )
            if status < 0 or not self._accept(eq_res, viol):
                return None
            info.shortcut_hits += status == 0
            info.active_set_hits += status == 1
            if last:
                break
            changed = False
            if J0.shape[0] == 0:  # no hard contact: a held 6-D frame task (a soft foot) is eliminated instead
                for i, (A, cols, sel) in enumerate(parts):
                    if (
                        sel is None
                        and cols is None
                        and A.shape[0] == 6
                        and isinstance(entries[i].task, FrameTask)
                    ):
                        J0, e0 = np.ascontiguousarray(A), A @ v
                        parts = parts[:i] + parts[i + 1 :]
                        changed = True
                        break
            for A, cols, sel in parts:
                if sel is not None:
                    if not owned:  # the shared all-free template
                        fixed, theta_fixed, owned = fixed.copy(), theta_fixed.copy(), True
                    fixed[sel] = True
                    theta_fixed[sel] = v[6 + sel]
                    changed = True
                else:
                    held.append((A, cols, A @ v))
                    changed = True
            if changed:
                held = [h for h in held if h[1] is None or not bool(fixed[h[1]].all())]
                if held:
                    E_k = np.concatenate((E, *(h[0] for h in held)))
                    e_k = np.concatenate((e, *(h[2] for h in held)))
                else:
                    E_k, e_k = E, e
        return v

    @property
    def _slack(self) -> float:
        """A compiled QP's largest accepted equality residual and bound violation."""
        return max(1e-6, 1e3 * self.tol)

    @property
    def programs(self) -> list[RowProgram]:
        """The row programs made so far (`tasks.program`), fused calls' included."""
        return [
            *self._programs.values(),
            *(call.prog for call in self._fused_calls.values() if call is not None),
        ]

    def _fused_call(self, state: KinematicState) -> _FusedCall | None:
        """What `_solve_fused` needs for this tick's entries (those of a positive weight), hard contacts and bounds,
        made once per set of them (the objects are kept: their ids are the key), with this tick's weights copied
        in; None when the tick cannot be fused (`fused`). The last tick's call is tried first: the same objects
        (compared by identity), the same entries' weights positive and a layout that did not change."""
        stack = self.stack
        entries = stack.entries
        weights = [en.weight for en in entries]
        last = self._last_fused
        contacts, bounds = stack.hard_contacts, stack.bounds
        if (
            last is not None
            and last.entries == entries  # (StackEntry compares by identity)
            and len(last.contacts) == len(contacts)
            and all(map(operator.is_, last.contacts, contacts))  # (a task's own __eq__ is not asked)
            and len(last.bounds) == len(bounds)
            and all(map(operator.is_, last.bounds, bounds))
            and (state.frame_poses is None) is last.no_poses
            and last.epoch == layout_epoch()
        ):
            if weights == last.weights:
                return last
            if [w > 0 for w in weights] == last.positive:
                last.take(weights)
                return last
        active = [en for en, w in zip(entries, weights, strict=True) if w > 0]
        key = (
            state.frame_poses is None,
            *map(id, active),
            0,
            *map(id, contacts),
            0,
            *map(id, bounds),
        )
        calls = self._fused_calls
        call = calls.get(key)
        if key not in calls or (call is not None and call.prog.stale()):
            call = calls[key] = self._make_fused_call(state, active)  # (None: not fusable)
        if call is not None:
            call.attach(entries, weights, state.frame_poses is None)
            self._last_fused = call
        return call

    def _make_fused_call(self, state: KinematicState, active: list[StackEntry]) -> _FusedCall | None:
        stack = self.stack
        rates = rate_bounds_args(stack.bounds)
        if not self.row_programs or state.frame_poses is None or rates is None:
            return None
        dense, sel, sel_idx, sel_len, _, _ = self._unheld_plan(active)
        contacts = list(stack.hard_contacts)
        prog = RowProgram(contacts, [en.task for en in dense], [en.task for en in sel], state.robot.nv)
        if not prog.build(state).fusable:
            return None
        lay, fp, ws, w2s = fastqp.pack_program(
            prog.ints, prog.idx, prog.split, prog.dense_counts, sel_idx, sel_len, rates
        )
        return _FusedCall(prog, dense, sel, ws, w2s, lay, fp, contacts, list(stack.bounds), prog.epoch)

    def _solve_fused(self, state: KinematicState, call: _FusedCall) -> np.ndarray | None:
        """The weighted QP's tick as one compiled call (`fastqp.solve_program`): the row program's rows, the
        joint-rate bounds and the QP, the numbers of the calls one by one; None when it needs the backend."""
        v = np.empty(state.robot.nv)
        status, _, eq_res, viol = fastqp.solve_program(  # type: ignore[call-arg]
            call.lay, call.fp, *call.prog.tick_args(state), self.damping, self.tol, self.max_active_set_iterations, v
        )  # fmt: skip
        if status < 0:  # (not settled: its residuals are not the answer's)
            return None
        info = self.info
        if eq_res > info.max_eq_residual:  # (as `_accept`: a NaN is not recorded, and refused below)
            info.max_eq_residual = eq_res
        if viol > info.max_bound_violation:
            info.max_bound_violation = viol
        slack = self._slack
        if not (eq_res <= slack and viol <= slack):
            return None
        info.shortcut_hits += status == 0
        info.active_set_hits += status == 1
        return v

    def _accept(self, eq_res: float, viol: float) -> bool:
        """Record a compiled QP's measured residuals (the tick's largest); False if out of tolerance."""
        info = self.info
        info.max_eq_residual = max(info.max_eq_residual, eq_res)
        info.max_bound_violation = max(info.max_bound_violation, viol)
        slack = self._slack
        return eq_res <= slack and viol <= slack  # also False for NaN

    def _level_rows(
        self, state: KinematicState, prog: RowProgram | None = None, plan: tuple | None = None
    ) -> tuple:
        """The strict hierarchy's objective as `fastqp.solve_levels` takes it: `_task_rows_unheld`'s arrays
        over every level, tasks sorted by level (numbered from 0), with each task's level and each dense
        task's joint columns; the sorting is kept per set of (entry, level). `prog`: this tick's row program
        over the plan's tasks (`_tick_program`), else their residuals."""
        if plan is None:
            plan = self._levels_plan(state, self.stack.active())
        dense, sel, level_t, cols_t, has_cols, sel_idx, sel_len, sel_level, n_levels, ws, w2s = plan
        A_all, b_all, ns, sel_b = self._stacked(state, dense, sel, ws, w2s, prog)
        return (
            *(A_all, b_all, ws, ns, level_t, cols_t, has_cols, self.damping),
            *(sel_idx, sel_b, w2s, sel_len, sel_level, n_levels),
        )

    def _levels_plan(self, state: KinematicState, active: list[StackEntry]) -> tuple:
        key = (*map(id, active), *(en.level for en in active))
        plan = self._level_plans.get(key)
        if plan is None:
            plan = self._level_plans[key] = self._level_plan(state.robot.nj, active)
        return plan

    def _stacked(
        self,
        state: KinematicState,
        dense: list,
        sel: list,
        ws: np.ndarray,
        w2s: np.ndarray,
        prog: RowProgram | None = None,
    ) -> tuple:
        """(A, b, rows per task) of the dense tasks and the selection tasks' values, stacked for a compiled
        kernel (from `prog`, this tick's row program over these tasks, else their residuals); their weights
        (and squared weights) written into the plan's `ws` and `w2s`, which the kernel reads only during the
        call."""
        ns: np.ndarray | None
        if prog is not None:
            (A_all, b_all), ns, sel_b = prog.dense_rows, prog.dense_counts, prog.selection_b
        else:
            rows = [en.task.residual(state) for en in dense]
            if rows:
                A_all = _fresh_rows([r[0] for r in rows])
                b_all = _fresh_rows([r[1] for r in rows])
            else:
                A_all, b_all = self._empty_rows(state.robot.nv)
            counts = tuple([r[0].shape[0] for r in rows])
            ns = self._row_counts.get(counts)
            if ns is None:
                ns = self._row_counts[counts] = np.array(counts, dtype=np.int64)
            sel_b = _fresh_rows([en.task.residual(state)[1] for en in sel]) if sel else self._empty_rows(0)[1]
        ws[:] = [en.weight for en in dense]  # (one assignment: cheaper than one per entry)
        w2s[:] = [en.weight * en.weight for en in sel]
        return A_all, b_all, ns, sel_b

    def _level_plan(self, nj: int, active: list[StackEntry]) -> tuple:
        levels = sorted({en.level for en in active})
        number = {lev: i for i, lev in enumerate(levels)}
        ordered = sorted(active, key=lambda en: number[en.level])  # stable: the stack's order within a level
        dense = [en for en in ordered if en.task.selection is None]
        sel = [en for en in ordered if en.task.selection is not None]
        cols_t = np.zeros((len(dense), nj), dtype=np.bool_)
        has_cols = np.zeros(len(dense), dtype=np.bool_)
        for t, en in enumerate(dense):
            cols = getattr(en.task, "columns", None)
            if cols is not None:
                has_cols[t] = True
                cols_t[t, np.asarray(cols, dtype=int) - 6] = True
        idx = [self._selection_slot(en.task)[0].astype(np.int64) for en in sel]
        return (
            dense,
            sel,
            np.array([number[en.level] for en in dense], dtype=np.int64),
            cols_t,
            has_cols,
            np.concatenate(idx) if idx else np.zeros(0, dtype=np.int64),
            np.array([len(i) for i in idx], dtype=np.int64),
            np.array([number[en.level] for en in sel], dtype=np.int64),
            len(levels),
            np.empty(len(dense)),  # weights, written each tick
            np.empty(len(sel)),  # squared weights, written each tick
        )

    def _no_fixed(self, nj: int) -> tuple[np.ndarray, np.ndarray]:
        t = self._fixed_template.get(nj)
        if t is None:
            t = (np.zeros(nj, dtype=bool), np.zeros(nj))  # shared, never written (copied first)
            self._fixed_template[nj] = t
        return t

    def _tick_program(self, state: KinematicState, plan: tuple | None) -> RowProgram | None:
        """This tick's rows of the hard contacts and of the tasks of `plan` (the weighted QP's entries, or
        every level's of a strict hierarchy; None: the contacts alone), run once (`tasks.program`); None with
        `row_programs` off or no `frame_poses` in the state. The program is made once per plan and set of
        contacts (the plans are kept), and again after a row layout change."""
        if not self.row_programs or state.frame_poses is None:
            return None
        contacts = self.stack.hard_contacts
        key = (id(plan), *map(id, contacts))
        prog = self._programs.get(key)
        if prog is None or prog.stale():
            dense, sel = (plan[0], plan[1]) if plan is not None else ([], [])
            prog = RowProgram(contacts, [en.task for en in dense], [en.task for en in sel], state.robot.nv)
            self._programs[key] = prog
        prog.run(state)
        return prog

    def _contact_rows(self, state: KinematicState, nv: int, prog: RowProgram | None = None):
        """(J0, e0, E, e): the main contact's rows (eliminated when it has 6) and the other hard contacts'
        (from `prog`, this tick's row program, when given)."""
        if prog is not None and prog.groups[0]:
            split = prog.cache.get("contacts")
            if split is None:
                A, b = prog.contact_rows
                if prog.contact_counts[0] == 6:
                    split = (A[:6], b[:6], A[6:], b[6:])
                else:
                    split = (*self._empty_rows(nv), A, b)
                prog.cache["contacts"] = split
            return split
        rows = [c.residual(state) for c in self.stack.hard_contacts]
        if rows and rows[0][0].shape[0] == 6:
            J0, e0 = np.ascontiguousarray(rows[0][0]), rows[0][1]
            rows = rows[1:]
        else:
            J0, e0 = self._empty_rows(nv)
        if not rows:
            E, e = self._empty_rows(nv)
        elif len(rows) == 1:
            E, e = np.ascontiguousarray(rows[0][0]), rows[0][1]
        else:
            E, e = np.concatenate([r_[0] for r_ in rows]), np.concatenate([r_[1] for r_ in rows])
        return J0, e0, E, e

    def _empty_rows(self, nv: int) -> tuple[np.ndarray, np.ndarray]:
        t = self._no_rows.get(nv)
        if t is None:
            t = self._no_rows[nv] = (np.zeros((0, nv)), np.zeros(0))
        return t

    def _joint_bounds(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        bounds = self.stack.bounds
        if not bounds:
            nj = state.robot.nj
            return np.full(nj, -_INF), np.full(nj, _INF)
        both = combined_rate_bounds(bounds, state)
        if both is not None:
            return both
        lb, ub = bounds[0].joint_rate_bounds(state)
        for bnd in bounds[1:]:
            lo, hi = bnd.joint_rate_bounds(state)
            lb, ub = np.maximum(lb, lo), np.minimum(ub, hi)
        return lb, ub

    def _task_rows(
        self,
        state,
        entries,
        damping: bool,
        held: bool,
        prog: RowProgram | None = None,
        plan: tuple | None = None,
    ):
        """(rows, parts): the objective as `fastqp.solve_tasks` takes it (dense tasks' rows stacked with
        their weights and row counts, the damping, selection tasks' values at their v indices with their
        squared weights and lengths), and, with `held`, the level's parts to hold below it: (unweighted
        rows A, their joint columns or None for all, None) per dense task and (None, None, joint indices)
        per selection task."""
        if not held:
            return self._task_rows_unheld(state, entries, damping, prog, plan), []
        nv = state.robot.nv
        As, bs, ws, ns = [], [], [], []
        sel_tasks, sbs, w2s = [], [], []
        parts: list = []
        for en in entries:
            task, w = en.task, en.weight
            A, b = task.residual(state)
            if task.selection is not None:
                sel_tasks.append(task)
                sbs.append(b)
                w2s.append(w * w)
                if held:
                    parts.append((None, None, self._selection_slot(task)[0] - 6))
                continue
            As.append(A)
            bs.append(b)
            ws.append(w)
            ns.append(A.shape[0])
            if held:
                cols = getattr(task, "columns", None)
                parts.append((A, None if cols is None else np.asarray(cols) - 6, None))
        if As:  # a fresh C-ordered array even for one task (one compiled signature)
            A_all, b_all = np.concatenate(As), np.concatenate(bs)
        else:
            A_all, b_all = self._empty_rows(nv)
        key = tuple(map(id, sel_tasks))
        sel = self._sel_struct.get(key)
        if sel is None:
            idx = [self._selection_slot(t)[0].astype(np.int64) for t in sel_tasks]
            sel = self._sel_struct[key] = (
                np.concatenate(idx) if idx else np.zeros(0, dtype=np.int64),
                np.array([len(i) for i in idx], dtype=np.int64),
            )
        sel_b = np.concatenate(sbs) if sbs else np.zeros(0)
        mu = self.damping if damping else 0.0
        rows = (A_all, b_all, np.array(ws, dtype=float), np.array(ns, dtype=np.int64), mu, sel[0], sel_b)
        return (*rows, np.array(w2s, dtype=float), sel[1]), parts

    def _task_rows_unheld(
        self, state, entries, damping: bool, prog: RowProgram | None = None, plan: tuple | None = None
    ) -> tuple:
        """`_task_rows` without parts to hold (the weighted QP, a strict hierarchy's last level): the entries'
        split into dense and selection tasks and the selection indices are kept per set of entries (`plan`:
        theirs, when the caller has it). `prog`: this tick's row program over them (`_tick_program`), else
        their residuals."""
        dense, sel, sel_idx, sel_len, ws, w2s = self._unheld_plan(entries) if plan is None else plan
        A_all, b_all, ns, sel_b = self._stacked(state, dense, sel, ws, w2s, prog)
        return A_all, b_all, ws, ns, self.damping if damping else 0.0, sel_idx, sel_b, w2s, sel_len

    def _unheld_plan(self, entries) -> tuple:
        plan = self._row_plans.get(tuple(map(id, entries)))
        if plan is None:
            dense = [en for en in entries if en.task.selection is None]
            sel = [en for en in entries if en.task.selection is not None]
            idx = [self._selection_slot(en.task)[0].astype(np.int64) for en in sel]
            plan = self._row_plans[tuple(map(id, entries))] = (
                dense,
                sel,
                np.concatenate(idx) if idx else np.zeros(0, dtype=np.int64),
                np.array([len(i) for i in idx], dtype=np.int64),
                np.empty(len(dense)),
                np.empty(len(sel)),
            )
        return plan

    # -- Python path ---------------------------------------------------------------------------

    def _objective(self, state, basis, n, entries, damping: bool, dense: bool = False):
        """(H, f, rows) of Σ w² ‖A x − b‖² (+ damping·‖v‖²). Dense rows are stacked into one M so that
        H = MᵀM in one product; selection tasks (posture) are added as diagonals. With `dense`, `rows` is
        (A, b) of the entries (unweighted, selection tasks as unit rows), for holding them as equalities."""
        Ms, rs, rows_A, rows_b = [], [], [], []
        diag = np.zeros(n)
        f = np.zeros(n)
        off = 0 if basis is not None else 6
        for en in entries:
            task, w = en.task, en.weight
            A, b = task.residual(state)
            if task.selection is not None:
                idx = self._selection_index(task, off)
                w2 = w * w
                diag[idx] += w2
                f[idx] -= w2 * b
                if dense:
                    Ad = np.zeros((len(idx), n))
                    Ad[np.arange(len(idx)), idx] = 1.0
                    rows_A.append(Ad)
                    rows_b.append(b)
                continue
            if basis is not None:
                A, b = basis.reduce(A, b) if task.acts_on_base else (A[:, 6:], b)
            Ms.append(w * A)
            rs.append(w * b)
            if dense:
                rows_A.append(A)
                rows_b.append(np.broadcast_to(b, (A.shape[0],)))
        mu = self.damping if damping else 0.0
        if mu > 0.0:
            diag += mu
            if basis is not None:  # ‖v‖² = ‖S_b x + s0_b‖² + ‖x‖²
                sq = math.sqrt(mu)
                Ms.append(sq * basis.S_b)
                rs.append(-sq * basis.s0_b)
        if Ms:
            M = np.vstack(Ms) if len(Ms) > 1 else Ms[0]
            r = np.concatenate(rs) if len(rs) > 1 else rs[0]
            H = M.T @ M
            f -= M.T @ r
        else:
            H = np.zeros((n, n))
        np.einsum("ii->i", H)[:] += diag  # a view of the diagonal
        rows = (np.vstack(rows_A), np.concatenate(rows_b)) if dense and rows_A else None
        return H, f, rows

    _diag_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _base_free_bounds(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Fresh (lb, ub) of size n with the 6 base entries unbounded (copied from a template)."""
        t = self._bound_template.get(n)
        if t is None:
            lo, hi = np.full(n, -_INF), np.full(n, _INF)
            t = self._bound_template[n] = (lo, hi)
        return t[0].copy(), t[1].copy()

    def _selection_slot(self, task: Task) -> tuple[np.ndarray, np.ndarray | slice]:
        """(indices into v, the same as a slice when contiguous: cheaper to index with)."""
        key = (id(task), -1)
        slot = self._slot_cache.get(key)
        if slot is None:
            idx = np.asarray(task.selection) + 6
            pick: np.ndarray | slice = idx
            if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
                pick = slice(int(idx[0]), int(idx[0]) + len(idx))
            slot = self._slot_cache[key] = (idx, pick)
        return slot

    def _selection_index(self, task: Task, off: int) -> np.ndarray:
        key = (id(task), off)
        idx = self._sel_cache.get(key)
        if idx is None:
            idx = self._sel_cache[key] = np.asarray(task.selection) + off
        return idx

    @classmethod
    def _diag(cls, n: int) -> tuple[np.ndarray, np.ndarray]:
        if n not in cls._diag_cache:
            cls._diag_cache[n] = (np.arange(n), np.arange(n))
        return cls._diag_cache[n]

    def _strict(self, state, basis, E, e, lb, ub, G, h, n):
        """Lexicographic QPs; each solved level's rows are held at their achieved values as equalities.

        Above the last level a tiny regularization (1e-12 relative) makes each level's KKT system regular;
        the damping applies to the last level only, so the levels above are solved exactly. If the held
        rows become dependent (a rank-deficient or redundant level), the null-space method takes over.
        """
        levels = self.stack.levels()
        E_k, e_k = E, e
        held: list[tuple[np.ndarray, np.ndarray]] = []  # each solved level's rows and the x they were held at
        x = np.zeros(n)
        for k, entries in enumerate(levels):
            last = k == len(levels) - 1
            H, f, rows = self._objective(state, basis, n, entries, damping=last, dense=not last)
            backend_reg = 0.0
            if not last:
                scale = max(float(H.diagonal().max()), 1.0)
                H[self._diag(n)] += 1e-12 * scale  # regular KKT system; exact to ~1e-12
                backend_reg = _LEVEL_REG[self.backend] * scale
            try:
                x = self._qp(H, f, E_k, e_k, lb, ub, G, h, backend_reg)
            except SolverError as exc:
                if not held:
                    raise
                # the held rows are dependent (a level repeating directions of the ones above): keep only
                # their independent directions (an orthonormal basis of the held row space) and retry
                log.debug("strict level %d: %s; holding an independent basis of the rows above", k + 1, exc)
                E_k, e_k = _independent_rows(E, e, held, n)
                self._dependent_stack = True  # the stack's structure: remember it for the next ticks
                try:
                    x = self._qp(H, f, E_k, e_k, lb, ub, G, h, backend_reg)
                except SolverError as exc2:
                    log.debug("strict level %d: %s; switching to the null-space method", k + 1, exc2)
                    return self._strict_nullspace(state, basis, E, e, lb, ub, G, h, n)
            if not last and rows is not None:
                A_k = rows[0]
                held.append((A_k, x))
                if self._dependent_stack:  # known to repeat directions: hold the independent ones directly
                    E_k, e_k = _independent_rows(E, e, held, n)
                else:
                    E_k = A_k if E_k is None else np.vstack([E_k, A_k])
                    e_k = A_k @ x if e_k is None else np.concatenate([e_k, A_k @ x])
        return x

    def _strict_nullspace(self, state, basis, E, e, lb, ub, G, h, n):
        """The same hierarchy over x = x_k + Z_k y (Z_k: null space of all higher rows); robust to rank loss."""
        self.info.status = "nullspace"
        if E is not None:
            x0 = np.linalg.lstsq(E, e, rcond=None)[0]
            Z = _null_space(E)
        else:
            x0, Z = np.zeros(n), np.eye(n)
        D, d = self._damping(basis, n)
        levels = self.stack.levels()
        for k, entries in enumerate(levels):
            if Z.shape[1] == 0:
                break
            _, _, (A, b) = self._objective(state, basis, n, entries, damping=False, dense=True)
            AZ = A @ Z
            r = b - A @ x0
            last = k == len(levels) - 1
            Gy, hy = _lift_constraints(Z, x0, lb, ub, G, h)
            if last:
                H = AZ.T @ AZ + Z.T @ D @ Z
                f = -(AZ.T @ r) + Z.T @ (D @ x0 + d)
            else:
                H = AZ.T @ AZ + 1e-10 * np.eye(Z.shape[1])
                f = -(AZ.T @ r)
            y = np.linalg.lstsq(AZ, r, rcond=1e-12)[0] if not last or not D.any() else _kkt(H, f, None, None)
            if not _feasible(y, None, None, Gy, hy, self.tol):
                self.info.backend_calls += 1
                try:
                    y = self._backend(H, f, None, None, None, None, Gy, hy)
                    if Gy is not None and not (float((Gy @ y - hy).max()) <= self._slack):
                        raise SolverError(
                            f"{self.backend} returned a point that violates the constraints of level {k + 1}"
                        )
                except SolverError as exc:
                    if k == 0:
                        raise
                    # x0 meets every level above and every bound: keep it, the lower levels unoptimized
                    self.info.status = f"truncated at level {k + 1}"
                    log.debug("strict level %d: %s; keeping the optimum of the levels above", k + 1, exc)
                    return x0
            x0 = x0 + Z @ y
            if not last:
                Z = Z @ _null_space(AZ)
        return x0

    def _damping(self, basis: SupportBasis | None, n: int) -> tuple[np.ndarray, np.ndarray]:
        """damping·‖v‖² with v = [S_b x + s0_b; x] as (H, f) terms."""
        mu = self.damping
        if basis is None:
            return mu * np.eye(n), np.zeros(n)
        D = basis.S_b.T @ basis.S_b
        D[self._diag(n)] += 1.0
        return mu * D, mu * (basis.S_b.T @ basis.s0_b)

    def _qp(self, H, f, E, e, lb, ub, G, h, backend_reg: float = 0.0) -> np.ndarray:
        if self.shortcut:
            x = _kkt(H, f, E, e)
            if _feasible(x, lb, ub, G, h, self.tol):  # also false for NaN
                self.info.shortcut_hits += 1
                return x
            if G is None and lb is not None and np.all(np.isfinite(x)):
                xa = _box_active_set(H, f, E, e, lb, ub, x, self.tol)
                if xa is not None:
                    self.info.active_set_hits += 1
                    return xa
        self.info.backend_calls += 1
        if backend_reg != 0.0:
            H = H + backend_reg * np.eye(H.shape[0])
        x = self._backend(H, f, E, e, lb, ub, G, h)
        self._verify(x, E, e, lb, ub, G, h)
        return x

    def _backend(self, H, f, E, e, lb, ub, G, h) -> np.ndarray:
        n = H.shape[0]
        if self.backend == "daqp":
            import daqp

            rows, up, lo, sense = [], [], [], []
            if lb is None:
                lb_, ub_ = np.full(n, -_INF), np.full(n, _INF)
            else:
                lb_, ub_ = lb, ub
            if G is not None:
                rows.append(G)
                up.append(h)
                lo.append(np.full(len(h), -_INF))
                sense.append(np.zeros(len(h), dtype=np.int32))
            if E is not None:
                rows.append(E)
                up.append(e)
                lo.append(e)
                sense.append(np.full(len(e), 5, dtype=np.int32))
            A = np.vstack(rows) if rows else np.zeros((0, n))
            bu = np.concatenate([ub_, *up])
            bl = np.concatenate([lb_, *lo])
            sn = np.concatenate([np.zeros(n, dtype=np.int32), *sense])
            x, _, flag, _ = daqp.solve(
                np.ascontiguousarray(H),
                f,
                np.ascontiguousarray(A),
                bu,
                bl,
                sn,
                primal_tol=self.tol,
                dual_tol=self.tol,
            )
            if flag < 1:
                raise SolverError(f"daqp failed with exit flag {flag} (infeasible or not converged)")
            return np.asarray(x)
        from qpsolvers import Problem, solve_problem

        problem = Problem(
            H,
            f,
            G,
            h,
            E,
            e,
            None if lb is None else np.where(lb <= -_INF, -np.inf, lb),
            None if ub is None else np.where(ub >= _INF, np.inf, ub),
        )
        if self.backend == "proxqp":
            sol = solve_problem(
                problem, solver="proxqp", eps_abs=self.tol, eps_rel=0.0, backend="dense", max_iter=100000
            )
        else:  # scaling off: OSQP's equilibration fails on the rank-deficient levels of the hierarchy
            from scipy import sparse

            problem = Problem(
                sparse.csc_matrix(H),
                f,
                None if G is None else sparse.csc_matrix(G),
                h,
                None if E is None else sparse.csc_matrix(E),
                e,
                problem.lb,
                problem.ub,
            )
            sol = solve_problem(
                problem,
                solver="osqp",
                eps_abs=self.tol,
                eps_rel=0.0,
                max_iter=400000,
                polishing=True,
                scaling=0,
                rho=1e-3,
                adaptive_rho=True,
                verbose=False,
            )
        if not sol.found or sol.x is None:
            raise SolverError(f"{self.backend} did not find a solution (infeasible or not converged)")
        kkt = [v for v in (sol.primal_residual(), sol.dual_residual()) if v is not None]
        if kkt:
            self.info.kkt_residual = max(float(np.max(kkt)), self.info.kkt_residual or 0.0)
        return np.asarray(sol.x)

    def _verify(self, x, E, e, lb, ub, G, h) -> None:
        """Reject a non-finite or infeasible solution (every backend's answer is checked every tick)."""
        info = self.info
        info.max_eq_residual = float(np.abs(E @ x - e).max()) if E is not None else 0.0
        viol = max((lb - x).max(), (x - ub).max(), 0.0) if lb is not None else 0.0
        if not np.all(np.isfinite(x)):
            viol = np.inf
        if G is not None:
            viol = max(viol, (G @ x - h).max())
        info.max_bound_violation = float(viol)
        slack = self._slack
        if not (viol <= slack and info.max_eq_residual <= slack):  # also catches NaN
            raise SolverError(
                f"the QP solution violates its constraints or is not finite (bounds/inequalities by {viol:.2e}, "
                f"equalities by {info.max_eq_residual:.2e}; tolerance {slack:.0e})"
            )


def _independent_rows(E, e, held, n):
    """The hard equalities plus, level by level, only the new independent directions of each held level's
    rows (each row at its held value): a full-rank equality set equivalent to holding every row."""
    B = np.zeros((0, n)) if E is None else _row_basis(E)
    E_k, e_k = E, e
    for A_k, x in held:
        new = _row_basis(A_k - (A_k @ B.T) @ B) if B.shape[0] else _row_basis(A_k)
        if new.shape[0]:
            B = np.vstack([B, new])
            E_k = new if E_k is None else np.vstack([E_k, new])
            e_k = new @ x if e_k is None else np.concatenate([e_k, new @ x])
    return E_k, e_k


def _row_basis(A: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis (r, n) of the row space of A (m, n)."""
    if A.shape[0] == 0:
        return np.zeros((0, A.shape[1]))
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    rank = int(np.sum(s > rtol * max(s[0], 1.0))) if s.size else 0
    return Vt[:rank]


def _null_space(A: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """Orthonormal basis (n, n − rank) of the null space of A (m, n)."""
    if A.shape[0] == 0:
        return np.eye(A.shape[1])
    _, s, Vt = np.linalg.svd(A, full_matrices=True)
    rank = int(np.sum(s > rtol * max(s[0], 1.0))) if s.size else 0
    return Vt[rank:].T


def _lift_constraints(Z, x0, lb, ub, G, h):
    """Bounds and inequalities on x = x0 + Z y as G_y y ≤ h_y (finite rows only)."""
    rows, rhs = [], []
    if lb is not None:
        fin_u, fin_l = ub < _INF, lb > -_INF
        if fin_u.any():
            rows.append(Z[fin_u])
            rhs.append(ub[fin_u] - x0[fin_u])
        if fin_l.any():
            rows.append(-Z[fin_l])
            rhs.append(x0[fin_l] - lb[fin_l])
    if G is not None:
        rows.append(G @ Z)
        rhs.append(h - G @ x0)
    if not rows:
        return None, None
    return np.vstack(rows), np.concatenate(rhs)


_KKT_BUFFERS: dict[tuple[int, int], np.ndarray] = {}


def _kkt(H, f, E, e) -> np.ndarray:
    """Minimizer of ½xᵀHx + fᵀx s.t. E x = e (equalities only): one LU of the KKT matrix (measured faster
    here than a Cholesky of H with the Schur complement, which needs more calls for n = 29, m = 6)."""
    if E is None:
        c, x, info = dposv(H, -f)
        if info != 0:
            raise SolverError("the QP Hessian is not positive definite; add damping")
        return x
    n, m = H.shape[0], E.shape[0]
    K = _KKT_BUFFERS.get((n, m))
    if K is None:  # the lower-right block stays zero; the rest is overwritten on every call
        K = _KKT_BUFFERS[(n, m)] = np.zeros((n + m, n + m))
    K[:n, :n] = H
    K[:n, n:] = E.T
    K[n:, :n] = E
    rhs = np.empty(n + m)
    rhs[:n] = -f
    rhs[n:] = e
    _, _, x, info = dgesv(K, rhs)
    if info != 0:
        raise SolverError(
            "the equality-constrained QP is singular (dependent equalities or a rank-deficient Hessian)"
        )
    return x[:n]


def _box_active_set(H, f, E, e, lb, ub, x0, tol, max_iter: int = 12) -> np.ndarray | None:
    """Exact QP with equalities and box bounds by a primal active set on the bounds, or None.

    Starts with the bounds that the equality-only optimum x0 violates held at their limits, solves the
    equality QP in the free variables, holds any further violated bound, and releases a held bound whose
    multiplier has the wrong sign, until the KKT conditions hold (then x is the exact optimum) or
    `max_iter` is reached (None: the caller uses the backend). Few bounds are active in a control tick,
    so this takes two or three small solves.
    """
    held = (x0 < lb - tol) | (x0 > ub + tol)
    upper = x0 > ub
    scale = max(1.0, float(np.abs(f).max()))
    for _ in range(max_iter):
        free = ~held
        x = np.where(upper, ub, lb)
        xh = x[held]
        Ff = np.flatnonzero(free)
        Hh = H[np.ix_(Ff, np.flatnonzero(held))]
        f_free = f[Ff] + Hh @ xh
        H_free = H[np.ix_(Ff, Ff)]
        try:
            if E is None:
                x_free = _kkt(H_free, f_free, None, None)
                nu = None
            else:
                e_free = e - E[:, held] @ xh
                x_free, nu = _kkt_with_multipliers(H_free, f_free, E[:, Ff], e_free)
        except SolverError:
            return None
        x[Ff] = x_free
        low, high = free & (x < lb - tol), free & (x > ub + tol)
        if low.any() or high.any():
            held |= low | high
            upper = np.where(high, True, np.where(low, False, upper))
            continue
        g = H @ x + f + (E.T @ nu if nu is not None else 0.0)  # = multipliers of the held bounds
        wrong = held & ((upper & (g > 1e-9 * scale)) | (~upper & (g < -1e-9 * scale)))
        if not wrong.any():
            return x
        i = int(np.argmax(np.where(wrong, np.abs(g), -1.0)))
        held[i] = False
    return None


def _kkt_with_multipliers(H, f, E, e) -> tuple[np.ndarray, np.ndarray]:
    n, m = H.shape[0], E.shape[0]
    K = np.zeros((n + m, n + m))
    K[:n, :n] = H
    K[:n, n:] = E.T
    K[n:, :n] = E
    rhs = np.concatenate([-f, e])
    _, _, sol, info = dgesv(K, rhs)
    if info != 0:
        raise SolverError("singular KKT system in the active-set solve")
    return sol[:n], sol[n:]


def _feasible(x, lb, ub, G, h, tol) -> bool:
    """x within bounds and inequalities (to tol); False for a non-finite x."""
    if lb is not None and not ((lb - x).max() <= tol and (x - ub).max() <= tol):
        return False
    return G is None or bool((G @ x - h).max() <= tol)
