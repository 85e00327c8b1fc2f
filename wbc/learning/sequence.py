"""A long demonstration as a chain of discrete DMPs (movement primitives are short by design).

Each primitive ``k`` of a :class:`DMPSequence` is exactly Eqs. (20)-(23) of the paper (a
:class:`~wbc.learning.dmp.DMP`) with M basis functions and its own ``tau_k`` (the segment's duration), goal
``g_k``, start position ``y0_k`` and start value ``z0_k = tau_k * ydot``; it runs from ``s_k`` to
``s_{k+1} = s_k + tau_k`` (``s_0 = 0``). A sequence of K primitives has K·M weights per DoF: this is the
standard way to encode a long demonstration, whose content above about ``M / (2 tau)`` Hz a single
primitive with M Gaussians cannot hold.

Fitting (:meth:`DMPSequence.fit`): ``[t_0, t_N]`` is split into K equal segments (to one sample) of at most
``segment_seconds``. Primitive ``k`` is fitted to the demonstration over its segment *starting from the end
state* ``(y, z / tau)`` *of primitive k-1's own rollout*, not from the demonstration's, so the chain is
continuous in position and velocity and the fitting errors do not accumulate: each primitive corrects the
error it inherits. The goal of an inner primitive is the demonstration at the end of its segment; the last
primitive's goal is the given ``goal`` (in the paper the human's final configuration), so the chain
converges to it once the last phase has decayed.

Playback (:meth:`DMPSequence.rollout`): the first primitive starts from its stored ``y0``, ``z0``; every
later one starts from the end state of the one before *in this rollout*, whatever its stored ``y0``/``z0``
(those are the start states of the fitted chain, informative only; :meth:`DMPSequence.chained` refreshes
them). So changing an earlier primitive's weights (PoWER) moves the start of the later ones and the
playback stays continuous. The chain is still affine in all weights, ``y = y_free + Y @ w.T`` with ``w``
(D, K·M) and ``Y`` (N, K·M) the same for every DoF (:meth:`DMPSequence.weight_response`), which
:class:`~wbc.learning.rollout.Rollout` uses unchanged.

Parameters for PoWER: ``weights`` (D, K·M) is the primitives' weights side by side (columns
``k*M:(k+1)*M`` are primitive k's), ``theta() = weights.ravel()`` (DoF-major, like a single DMP's), and
``centers`` (K·M,) the matching basis centres, so the exploration of :mod:`wbc.learning.learn` applies as is.

Segment boundaries lie on the sample grid of the fit; :meth:`DMPSequence.rollout` needs a ``dt`` that
divides them (the fitting period or an integer fraction of it).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from wbc.errors import LearningError
from wbc.learning.dmp import (
    _ARRAY_FIELDS,
    _FORMAT,
    _FORMAT_VERSION,
    _SCALAR_FIELDS,
    _SUFFIXES,
    DMP,
    REGRESSION_CHOICES,
    _finite_array,
    _positive_float,
    _trajectory_args,
    _uniform_period,
    dmp_from_arrays,
    read_dmp_file,
)

__all__ = ["DMPSequence", "dmp_from_dict", "load_dmp"]

_SEQ_FORMAT = "wbc.learning.DMPSequence"
_SEQ_VERSION = 1


class DMPSequence:
    """K discrete DMPs (Eqs. 20-23) played one after the other with a continuous state (module docstring).

    ``primitives`` a non-empty sequence of :class:`~wbc.learning.dmp.DMP` with the same number of DoFs D and
    of basis functions M; primitive k starts at ``starts[k] = tau_0 + ... + tau_{k-1}`` [s].
    """

    def __init__(self, primitives: Sequence[DMP]):
        prims = tuple(primitives) if isinstance(primitives, list | tuple) else None
        if not prims:
            raise LearningError(
                f"a DMPSequence needs a non-empty list of DMP primitives, got {type(primitives).__name__}"
                + ("" if prims is None else " of length 0")
            )
        bad = [i for i, p in enumerate(prims) if not isinstance(p, DMP)]
        if bad:
            raise LearningError(
                f"primitive {bad[0]} of the sequence is a {type(prims[bad[0]]).__name__}, expected a DMP"
            )
        d, m = prims[0].n_dofs, prims[0].n_basis
        for i, p in enumerate(prims):
            if (p.n_dofs, p.n_basis) != (d, m):
                raise LearningError(
                    f"primitive {i} has {p.n_dofs} DoFs and M = {p.n_basis} basis functions, expected the "
                    f"{d} DoFs and M = {m} of primitive 0 (all primitives of a sequence must match)"
                )
        self.primitives: tuple[DMP, ...] = prims

    # ------------------------------------------------------------------ properties
    @property
    def n_segments(self) -> int:
        """Number of primitives K."""
        return len(self.primitives)

    @property
    def n_dofs(self) -> int:
        """Number of DoFs D."""
        return self.primitives[0].n_dofs

    @property
    def n_basis(self) -> int:
        """Basis functions M of each primitive."""
        return self.primitives[0].n_basis

    @property
    def n_weights(self) -> int:
        """Weights per DoF, K·M."""
        return self.n_segments * self.n_basis

    @property
    def durations(self) -> np.ndarray:
        """``tau_k`` (K,) [s]."""
        return np.array([p.tau for p in self.primitives])

    @property
    def starts(self) -> np.ndarray:
        """Start times ``s_k`` (K,) [s] of the primitives, ``s_0 = 0``."""
        return np.concatenate([[0.0], np.cumsum(self.durations)[:-1]])

    @property
    def tau(self) -> float:
        """Total duration [s]."""
        return float(np.sum(self.durations))

    @property
    def goal(self) -> np.ndarray:
        """The last primitive's goal (D,) [rad]: where the sequence converges."""
        return self.primitives[-1].goal

    @property
    def y0(self) -> np.ndarray:
        """Start position (D,) [rad] (the first primitive's)."""
        return self.primitives[0].y0

    @property
    def z0(self) -> np.ndarray:
        """Start value of ``z = tau_0 * ydot`` (D,) [rad] (the first primitive's)."""
        return self.primitives[0].z0

    @property
    def weights(self) -> np.ndarray:
        """All weights (D, K·M) [rad]: columns ``k*M:(k+1)*M`` are primitive k's."""
        return np.concatenate([p.weights for p in self.primitives], axis=1)

    @property
    def centers(self) -> np.ndarray:
        """Basis centres (K·M,) matching the columns of :attr:`weights` (phase of each primitive)."""
        return np.concatenate([p.centers for p in self.primitives])

    @property
    def widths(self) -> np.ndarray:
        """Basis widths (K·M,) matching the columns of :attr:`weights`."""
        return np.concatenate([p.widths for p in self.primitives])

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(
        cls,
        t: Any,
        y: Any,
        goal: Any = None,
        n_basis: int = 30,
        segment_seconds: float = 1.0,
        regression: str = "trajectory",
        *,
        start_at_rest: bool = False,
        **dmp_kwargs: Any,
    ) -> DMPSequence:
        """Fit a chain of primitives with ``n_basis`` (M) basis functions each (module docstring).

        ``t`` (T,) uniformly spaced sample times [s]; ``y`` (T, D) (or (T,)) trajectory [rad]; ``goal`` (D,)
        the last primitive's goal [rad] (default ``y[-1]``); ``segment_seconds`` [s] > 0 the longest segment:
        ``K = ceil(duration / segment_seconds)`` segments of equal length (to one sample), each with at least
        M + 1 samples; ``regression`` of every primitive (:meth:`DMP.fit`; default ``"trajectory"``, the
        least-squares fit of the integrated output). ``start_at_rest`` applies to the first primitive;
        ``dmp_kwargs`` (``alpha_x``, ``alpha_z``, ``beta_z``, ``width_factor``) are passed to every
        :meth:`DMP.fit`.
        """
        if regression not in REGRESSION_CHOICES:
            raise LearningError(
                f"unknown regression {regression!r}; valid choices: {', '.join(REGRESSION_CHOICES)}"
            )
        allowed = {"alpha_x", "alpha_z", "beta_z", "width_factor"}
        unknown = sorted(set(dmp_kwargs) - allowed)
        if unknown:
            raise LearningError(
                f"unknown DMPSequence.fit argument(s) {unknown}; valid keyword arguments: "
                f"start_at_rest, {', '.join(sorted(allowed))}"
            )
        seg_s = _positive_float("segment_seconds", segment_seconds)
        if isinstance(n_basis, bool) or not isinstance(n_basis, int | np.integer) or n_basis < 2:
            raise LearningError(f"n_basis (M) must be an integer >= 2, got {n_basis!r}")
        m = int(n_basis)
        t_arr, y_arr = _trajectory_args(t, y, "a DMP sequence")
        n_t, n_d = y_arr.shape
        dt = _uniform_period(
            t_arr,
            "DMPSequence.fit needs uniformly sampled t (each primitive starts from the previous one's "
            "rollout at the sample period); resample the trajectory",
        )
        g_last = y_arr[-1].copy() if goal is None else _finite_array("goal", goal).reshape(-1)
        if g_last.shape != (n_d,):
            raise LearningError(f"goal has {g_last.size} entries, expected one per DoF: shape ({n_d},)")

        n_int = n_t - 1
        per_seg = int(math.floor(seg_s / dt + 1e-9))  # most sample intervals a segment may span
        if per_seg < 1:
            raise LearningError(
                f"segment_seconds = {seg_s} s is shorter than the sample period {dt:g} s; expected "
                f"segment_seconds >= {m * dt:g} s (M + 1 = {m + 1} samples per segment)"
            )
        k_seg = -(-n_int // per_seg)  # ceil
        bounds = np.round(np.linspace(0.0, n_int, k_seg + 1)).astype(int)  # sample index of each boundary
        shortest = int(np.min(np.diff(bounds))) + 1
        if shortest < m + 1:
            raise LearningError(
                f"too few samples per segment: segment_seconds = {seg_s} s splits the {n_int * dt:g}-s "
                f"trajectory ({n_t} samples at {dt:g} s) into {k_seg} segment(s) of {shortest} samples or more, "
                f"but fitting M = {m} weights needs at least M + 1 = {m + 1}; use segment_seconds >= "
                f"{m * dt:g} s (and a trajectory at least that long), or fewer basis functions"
            )

        prims: list[DMP] = []
        y_start: np.ndarray | None = None
        yd_start: np.ndarray | None = None
        for k in range(k_seg):
            i0, i1 = int(bounds[k]), int(bounds[k + 1])
            ts = t_arr[i0 : i1 + 1] - t_arr[i0]
            g_k = g_last if k == k_seg - 1 else y_arr[i1]
            p = DMP.fit(
                ts,
                y_arr[i0 : i1 + 1],
                g_k,
                m,
                regression=regression,
                y0=y_start,
                yd0=yd_start,
                start_at_rest=start_at_rest and k == 0,
                **dmp_kwargs,
            )
            prims.append(p)
            if k < k_seg - 1:
                _, ys, yds, _ = p.rollout(dt, t_end=float(ts[-1]))
                if ys.shape[0] != i1 - i0 + 1:
                    raise LearningError(
                        f"primitive {k}'s rollout gave {ys.shape[0]} samples for its {i1 - i0 + 1}"
                    )
                y_start, yd_start = ys[-1].copy(), yds[-1].copy()
        return cls(prims)

    # ------------------------------------------------------------------ evaluation
    def _grid_index(self, s: float, dt: float, what: str) -> int:
        j = int(round(s / dt))
        if abs(j * dt - s) > 1e-6 * dt:
            raise LearningError(
                f"{what} at {s:.9g} s is not on the rollout grid of dt = {dt:g} s; expected a dt that divides "
                "the segment boundaries (the sample period the sequence was fitted at, or an integer "
                "fraction of it)"
            )
        return j

    def _chain(
        self,
        prims: Sequence[DMP],
        dt: float,
        scale: float,
        t_end: float,
        y0: np.ndarray | None,
        yd0: np.ndarray | None,
        weights: Sequence[np.ndarray | None],
        goal_last: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Integrate ``prims`` one after the other on the grid ``0, dt, ... <= t_end``; primitive k >= 1 starts
        from the end state of k-1. ``scale`` multiplies every tau (and so every start time)."""
        n = int(math.floor(t_end / dt + 1e-9)) + 1
        d = prims[0].n_dofs
        ys, yds, ydds = np.empty((n, d)), np.empty((n, d)), np.empty((n, d))
        starts = self.starts * scale
        taus = self.durations * scale
        k_last = len(prims) - 1
        y_cur, yd_cur = y0, yd0
        for k, p in enumerate(prims):
            j0 = 0 if k == 0 else self._grid_index(float(starts[k]), dt, f"the start of primitive {k}")
            if j0 >= n - 1 and k > 0:
                break
            j1 = (
                n - 1
                if k == k_last
                else min(n - 1, self._grid_index(float(starts[k + 1]), dt, f"the start of primitive {k + 1}"))
            )
            steps = j1 - j0
            _, yk, ydk, yddk = p.rollout(
                dt,
                tau=float(taus[k]),
                y0=y_cur,
                goal=goal_last if k == k_last else None,
                weights=weights[k],
                t_end=max(steps, 1) * dt,
                yd0=yd_cur,
            )
            if yk.shape[0] < steps + 1:
                raise LearningError(f"primitive {k}'s rollout gave {yk.shape[0]} samples for {steps + 1}")
            ys[j0 : j1 + 1], yds[j0 : j1 + 1], ydds[j0 : j1 + 1] = (
                yk[: steps + 1],
                ydk[: steps + 1],
                yddk[: steps + 1],
            )
            y_cur, yd_cur = yk[steps].copy(), ydk[steps].copy()
        return np.arange(n) * dt, ys, yds, ydds

    def rollout(
        self,
        dt: float,
        tau: float | None = None,
        y0: Any = None,
        goal: Any = None,
        weights: Any = None,
        *,
        t_end: float | None = None,
        yd0: Any = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Play the chain at period ``dt`` [s] (RK4, as :meth:`DMP.rollout`); same arguments and returns.

        ``tau`` [s] the total duration (default :attr:`tau`; every primitive's tau scales with it);
        ``y0`` (D,) [rad] and ``yd0`` (D,) [rad/s] the first primitive's start state; ``goal`` (D,) [rad] the
        last primitive's goal; ``weights`` (D, K·M) or flat (D·K·M,); ``t_end`` [s] the horizon (default
        ``tau``; beyond it the last primitive converges to its goal). Primitive k >= 1 starts from the end
        state of primitive k-1. Returns ``t`` (N,) = ``0, dt, ...`` up to ``t_end`` and ``y``, ``yd``,
        ``ydd`` each (N, D) [rad, rad/s, rad/s²]; at a boundary sample they are the next primitive's start
        (``y`` and ``yd`` are continuous there, ``ydd`` generally jumps).
        """
        dt = _positive_float("dt", dt)
        scale = 1.0 if tau is None else _positive_float("tau", tau) / self.tau
        total = self.tau * scale
        t_end_v = total if t_end is None else _positive_float("t_end", t_end)
        d = self.n_dofs
        y_start = None if y0 is None else _finite_array("y0", y0, (d,))
        yd_start = None if yd0 is None else _finite_array("yd0", yd0, (d,))
        g = None if goal is None else _finite_array("goal", goal, (d,))
        w = self._weights_arg(weights)
        m = self.n_basis
        ws = [w[:, k * m : (k + 1) * m] for k in range(self.n_segments)]
        return self._chain(self.primitives, dt, scale, t_end_v, y_start, yd_start, ws, g)

    def weight_response(self, dt: float, tau: float | None = None, t_end: float | None = None) -> np.ndarray:
        """Output response ``Y`` (N, K·M) [rad per unit weight] on the grid of :meth:`rollout`:
        ``y = y_free + Y @ w.T`` for weights ``w`` (D, K·M), ``y_free`` the rollout with zero weights
        (the chain included: a weight of primitive k also moves the later primitives' start states). The
        same for every DoF; exact for the RK4 integration, which is linear in the forcing terms."""
        dt = _positive_float("dt", dt)
        scale = 1.0 if tau is None else _positive_float("tau", tau) / self.tau
        t_end_v = self.tau * scale if t_end is None else _positive_float("t_end", t_end)
        m, kw = self.n_basis, self.n_weights
        units = []
        for k, p in enumerate(self.primitives):
            w = np.zeros((kw, m))
            w[k * m : (k + 1) * m] = np.eye(m)
            units.append(p.replace(weights=w, goal=np.zeros(kw), y0=np.zeros(kw), z0=np.zeros(kw)))
        return self._chain(units, dt, scale, t_end_v, None, None, [None] * len(units), None)[1]

    def chained(self, dt: float) -> DMPSequence:
        """Copy whose primitives' stored ``y0``/``z0`` are the start states the chain plays at period ``dt``
        (what :meth:`rollout` uses; e.g. after :meth:`with_theta`)."""
        _, y, yd, _ = self.rollout(dt)
        prims = [self.primitives[0]]
        for k, p in enumerate(self.primitives[1:], start=1):
            j = self._grid_index(
                float(self.starts[k]), _positive_float("dt", dt), f"the start of primitive {k}"
            )
            prims.append(p.replace(y0=y[j], z0=p.tau * yd[j]))
        return DMPSequence(prims)

    # ------------------------------------------------------------------ parameters for learning
    def theta(self) -> np.ndarray:
        """Flat learnable parameter vector ``weights.ravel()`` (D·K·M,), DoF-major (module docstring)."""
        return self.weights.ravel()

    def with_theta(self, theta: Any) -> DMPSequence:
        """Copy with weights from a flat ``theta`` (D·K·M,) (inverse of :meth:`theta`). The later primitives'
        stored start states are kept (:meth:`rollout` does not read them; see :meth:`chained`)."""
        w = self._weights_arg(theta)
        m = self.n_basis
        return DMPSequence(
            [p.replace(weights=w[:, k * m : (k + 1) * m]) for k, p in enumerate(self.primitives)]
        )

    def _weights_arg(self, weights: Any) -> np.ndarray:
        if weights is None:
            return self.weights
        w = _finite_array("weights", weights)
        shape = (self.n_dofs, self.n_weights)
        if w.shape == (shape[0] * shape[1],):
            return w.reshape(shape)
        if w.shape != shape:
            raise LearningError(
                f"weights has shape {w.shape}, expected (D, K*M) = {shape} ({self.n_segments} primitives of "
                f"M = {self.n_basis}) or flat ({shape[0] * shape[1]},)"
            )
        return w

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """Plain-python dict (JSON-serialisable, floats round-trip exactly): format tag, start times
        (informative) and the primitives' :meth:`DMP.to_dict`."""
        return {
            "format": _SEQ_FORMAT,
            "version": _SEQ_VERSION,
            "n_segments": self.n_segments,
            "starts": self.starts.tolist(),
            "primitives": [p.to_dict() for p in self.primitives],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DMPSequence:
        """Inverse of :meth:`to_dict`; raises :class:`LearningError` on a wrong format tag or missing keys."""
        if not isinstance(data, dict):
            raise LearningError(f"DMPSequence data must be a dict, got {type(data).__name__}")
        fmt = data.get("format")
        if fmt != _SEQ_FORMAT:
            raise LearningError(f"not a DMP sequence: format tag is {fmt!r}, expected {_SEQ_FORMAT!r}")
        version = int(data.get("version", _SEQ_VERSION))
        if version != _SEQ_VERSION:
            raise LearningError(
                f"unsupported DMPSequence format version {version}; supported: {_SEQ_VERSION}"
            )
        prims = data.get("primitives")
        if not isinstance(prims, list) or not prims:
            raise LearningError("DMPSequence data needs a non-empty list 'primitives' (one DMP dict each)")
        seq = cls([DMP.from_dict(p) for p in prims])
        if "starts" in data:
            starts = _finite_array("starts", data["starts"]).reshape(-1)
            if starts.shape != (seq.n_segments,) or np.max(np.abs(starts - seq.starts)) > 1e-9:
                raise LearningError(
                    f"DMPSequence data: 'starts' {starts.tolist()} do not match the primitives' durations "
                    f"(expected {seq.starts.tolist()})"
                )
        return seq

    def save(self, path: str | Path) -> Path:
        """Write to ``.json`` (exact float round trip) or ``.npz`` (per-primitive fields stacked along a first
        axis of length K, ``allow_pickle=False``); returns the path."""
        p = Path(path)
        suffix = p.suffix.lower()
        if suffix == ".json":
            p.write_text(json.dumps(self.to_dict(), indent=1))
        elif suffix == ".npz":
            arrays: dict[str, Any] = {
                k: np.stack([np.asarray(getattr(q, k), dtype=float) for q in self.primitives])
                for k in _ARRAY_FIELDS + _SCALAR_FIELDS
            }
            np.savez(p, format=np.str_(_SEQ_FORMAT), version=np.int64(_SEQ_VERSION), **arrays)
        else:
            raise LearningError(
                f"unsupported DMP file suffix {p.suffix!r} for {p}; valid choices: {', '.join(_SUFFIXES)}"
            )
        return p

    @classmethod
    def load(cls, path: str | Path) -> DMPSequence:
        """Read a file written by :meth:`save` (``.json`` or ``.npz``)."""
        obj = load_dmp(path)
        if not isinstance(obj, DMPSequence):
            raise LearningError(f"{path} holds a single DMP, not a DMPSequence; read it with load_dmp")
        return obj


def dmp_from_dict(data: dict[str, Any]) -> DMP | DMPSequence:
    """A :class:`DMP` or a :class:`DMPSequence` from its ``to_dict``, chosen by the format tag."""
    if not isinstance(data, dict):
        raise LearningError(f"DMP data must be a dict, got {type(data).__name__}")
    fmt = data.get("format", _FORMAT)
    if fmt == _SEQ_FORMAT:
        return DMPSequence.from_dict(data)
    if fmt == _FORMAT:
        return DMP.from_dict(data)
    raise LearningError(f"unknown DMP format tag {fmt!r}; valid choices: {_FORMAT!r}, {_SEQ_FORMAT!r}")


def load_dmp(path: str | Path) -> DMP | DMPSequence:
    """Read a :class:`DMP` or a :class:`DMPSequence` file (``.json`` or ``.npz``), chosen by its format tag."""
    p, arrays = read_dmp_file(path)
    if p.suffix.lower() == ".json":
        if not isinstance(arrays, dict):
            raise LearningError(f"{p} does not hold a DMP (a JSON object), got {type(arrays).__name__}")
        return dmp_from_dict(arrays)
    fmt = str(arrays.get("format", _FORMAT))
    if fmt == _FORMAT:
        return dmp_from_arrays(p, arrays)
    if fmt != _SEQ_FORMAT:
        raise LearningError(
            f"{p}: unknown DMP format tag {fmt!r}; valid choices: {_FORMAT!r}, {_SEQ_FORMAT!r}"
        )
    version = int(arrays.get("version", _SEQ_VERSION))
    missing = [k for k in _ARRAY_FIELDS + _SCALAR_FIELDS if k not in arrays]
    if missing:
        raise LearningError(f"{p}: DMPSequence file is missing key(s) {missing}")
    k_seg = int(np.asarray(arrays["tau"]).reshape(-1).size)
    prims = [
        {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            **{f: np.asarray(arrays[f])[k] for f in _ARRAY_FIELDS},
            **{f: float(np.asarray(arrays[f]).reshape(-1)[k]) for f in _SCALAR_FIELDS},
        }
        for k in range(k_seg)
    ]
    return DMPSequence.from_dict({"format": _SEQ_FORMAT, "version": version, "primitives": prims})
