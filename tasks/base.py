"""Task and constraint protocols.

A task holds parameters and a target, never robot state. Given a `KinematicState` it returns rows over the
generalized velocity v (nv): an error e (m,) and its Jacobian J (m, nv) with ė = J v, and from them the
residual (A, b) = (J, −gain·e + feed-forward): the velocity-level task is A v ≈ b. Priority and weight
belong to the stack that holds the task, so the same task object serves the weighted QP, the strict
hierarchy and the analytic (pseudoinverse) path.
"""

from __future__ import annotations

import weakref
from abc import ABC, abstractmethod

import numpy as np

from wbc.state import KinematicState

_LAYOUT_EPOCH = [0]


def layout_epoch() -> int:
    """A counter that grows whenever some task's number or order of rows changes (`bump_layout_epoch`), so that
    a cached row layout (`tasks.program.RowProgram`) knows when to be made again."""
    return _LAYOUT_EPOCH[0]


def bump_layout_epoch() -> None:
    _LAYOUT_EPOCH[0] += 1


_ARENA_FLOATS = 1 << 15  # one arena's size (256 KiB): some hundreds of tasks
_arena_now: list[np.ndarray] = []  # the arena being filled (held), and how much of it is taken
_arena_used = [0]
_arenas: weakref.WeakValueDictionary[int, np.ndarray] = weakref.WeakValueDictionary()  # (an arena lives while
# a task's parameters view it)


def param_array(n: int) -> np.ndarray:
    """A task's parameter array: n zeros (float64), a view into a shared arena that is never moved, so that a
    compiled row program whose tasks' parameters all lie in one arena reads them there, in place, instead of
    copying them every tick (`tasks.program.RowProgram`). `arena_offset` finds it."""
    if not _arena_now or _arena_used[0] + n > _arena_now[0].shape[0]:
        arena = np.zeros(max(_ARENA_FLOATS, n))
        _arenas[id(arena)] = arena
        _arena_now[:] = [arena]
        _arena_used[0] = 0
    start = _arena_used[0]
    _arena_used[0] = start + n
    return _arena_now[0][start : start + n]


def arena_offset(params: np.ndarray) -> tuple[np.ndarray, int] | None:
    """(arena, offset) of an array `param_array` made (its first element is arena[offset]), or None for any
    other array (a copy, a task's own array)."""
    base = params.base
    if base is None or _arenas.get(id(base)) is not base or params.ndim != 1 or not params.flags.c_contiguous:
        return None
    return base, (params.__array_interface__["data"][0] - base.__array_interface__["data"][0]) // 8


class Task(ABC):
    """A velocity-level task A v ≈ b."""

    name: str = "task"
    gain: float = 0.0  # [1/s], error feedback
    selection: np.ndarray | None = None  # joint indices when J is a plain selection of joint rates
    acts_on_base: bool = True  # False when J's base columns are zero (the base elimination leaves b as is)

    @abstractmethod
    def error(self, state: KinematicState) -> np.ndarray:
        """e (m,): current value minus target, in the task's units."""

    @abstractmethod
    def jacobian(self, state: KinematicState) -> np.ndarray:
        """J (m, nv) with ė = J v."""

    def feedforward(self, state: KinematicState) -> np.ndarray | float:
        """Desired ė of the target's own motion (m,), or 0."""
        return 0.0

    def residual(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        """(A, b): rows of the task A v ≈ b, with b = −gain·e + feed-forward."""
        return self.jacobian(state), self.feedforward(state) - self.gain * self.error(state)

    def program(self) -> dict | None:
        """The task as an entry of a compiled row program (`tasks.program`: its kind, rows, indices and
        ``params``, its parameter array, the gain first, then the targets, which the task keeps up to date in
        place), or None (the default): the program takes its rows from `residual`."""
        return None


class ParamGain:
    """A task's `gain` [1/s], also kept as `_params[0]` (its parameters for a compiled row program)."""

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        return obj._gain

    def __set__(self, obj, value) -> None:
        obj._gain = value
        obj._params[0] = value


class Bounds(ABC):
    """A constraint lb ≤ v_j ≤ ub on the joint rates (the last nj entries of v)."""

    name: str = "bounds"

    @abstractmethod
    def joint_rate_bounds(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        """(lb, ub), each (nj,) [rad/s]."""


class Inequality(ABC):
    """A constraint G v ≤ h."""

    name: str = "inequality"

    @abstractmethod
    def rows(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        """(G (m, nv), h (m,))."""


class ParamView:
    """An array attribute kept in a larger array (`_<name>`, a view made once; a task's parameter array, the
    balance reference's state): reading it gives that view (the next update changes it), setting it copies
    into it."""

    def __set_name__(self, owner, name: str) -> None:
        self.attr = "_" + name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        return getattr(obj, self.attr)

    def __set__(self, obj, value) -> None:
        getattr(obj, self.attr)[:] = value
