"""Discrete Dynamic Movement Primitives exactly as Eqs. (20)-(23) of the paper (Ijspeert et al. formulation).

One shared phase ``x`` (Eq. 23, ``x(0) = 1``)::

    tau * xdot = -alpha_x * x                                        (23)

and, per degree of freedom (DoF) ``d``, the transformation system::

    tau * zdot = alpha_z * (beta_z * (g - y) - z) + f(x)             (20)
    tau * ydot = z                                                   (21)
    f(x) = (sum_i w_i Psi_i(x) / sum_i Psi_i(x)) * x,
    Psi_i(x) = exp(-h_i * (x - c_i)**2)                              (22)

Following the paper exactly, the forcing term of Eq. (22) has **no** ``(g - y0)`` amplitude scaling (unlike
Ijspeert et al. 2002/2013): the weights are in units of the transformation system's "acceleration"
``tau**2 * ydd`` (rad), and moving ``g`` does not rescale the learned shape. ``tau`` is the movement duration
(s) and ``g`` is the per-DoF goal (rad); in the paper ``g`` is the final *human* configuration, which may
differ from the last sample of the robot trajectory that is encoded. The weights are fitted with that ``g``,
so the forcing term compensates the difference over ``[0, tau]`` and the system then converges to ``g`` once
the phase has decayed.

How the weights are fitted (``DMP.fit(regression=...)``); Eqs. (20)-(23) themselves are the same for all:

* ``"lwr"`` (the paper's "locally weighted regression"; the default of :meth:`DMP.fit` called directly, not
  of the learning pipeline): Eqs. (20)-(21) solved for ``f`` with finite-difference velocities and
  accelerations, each ``w_i`` a local weighted average of ``f_target / x``.
* ``"ls"``: one global least-squares fit of the same ``f_target``.
* ``"trajectory"``: least squares on the *integrated* output instead of on ``f``. Eqs. (20)-(23) and their
  RK4 integration are linear in the weights, ``y(t_k) = y_free(t_k) + Y(t_k) w`` (``Y`` the response to each
  unit weight, :meth:`DMP.weight_response`), so the weights minimising ``sum_k (y(t_k) - y_demo(t_k))**2``
  are an ordinary least-squares problem; no accelerations are needed. Fitting ``f`` minimises the error of
  ``tau**2 ydd``; the position error is that residual filtered twice by the transformation system, which
  amplifies its slow parts (drift). This departs from the paper's LWR (not from its equations) and is what
  :func:`wbc.learning.learn.fit_initial_dmp` uses by default: on 2 s of the waving clip's stabilized run
  (``cmu-13_26``, 17 upper-body DoFs, M = 30) the worst per-DoF RMS is 0.0095 rad against 0.026 (LWR) and
  0.013 (``"ls"``). M Gaussians cannot hold content above about ``M / (2 tau)`` Hz whatever the fit, so
  one primitive over the whole 25-s clip reproduces it only to 0.44 rad.

Long demonstrations are encoded as a chain of short primitives (:class:`wbc.learning.sequence.DMPSequence`):
each primitive is exactly Eqs. (20)-(23) with its own M basis functions, ``tau``, ``g``, ``y0`` and ``z0``,
and starts from the end state of the one before; a sequence of K primitives has K·M weights per DoF.

Shapes: ``D`` DoFs, ``M`` basis functions, ``T`` samples. Angles in rad, times in s.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wbc.choices import REGRESSION_CHOICES
from wbc.errors import LearningError

__all__ = [
    "DEFAULT_ALPHA_X",
    "DEFAULT_ALPHA_Z",
    "DEFAULT_WIDTH_FACTOR",
    "DMP",
    "REGRESSION_CHOICES",
    "basis_centers",
    "basis_widths",
    "fit_dmp",
]

#: Phase decay constant: ``x(tau) = 0.01`` at the end of the movement (Eq. 23), as in ``movement_primitives``.
DEFAULT_ALPHA_X = math.log(100.0)
#: Transformation-system gain (Eq. 20); ``beta_z = alpha_z / 4`` makes it critically damped.
DEFAULT_ALPHA_Z = 25.0
#: Width factor ``k`` in ``h_i = k / (c_{i+1} - c_i)**2``: neighbouring Gaussians cross at ``exp(-k/4)``.
#: LWR fits each weight as a local average, so its smoothing bias grows with the kernel width; ``k = 4``
#: (crossing at ``exp(-1)``) halves the reproduction error of ``k = 1`` without visible ripple.
DEFAULT_WIDTH_FACTOR = 4.0

_FORMAT = "wbc.learning.DMP"
_FORMAT_VERSION = 1
_ARRAY_FIELDS = ("centers", "widths", "weights", "goal", "y0", "z0")
_SCALAR_FIELDS = ("alpha_x", "alpha_z", "beta_z", "tau")


def _positive_float(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise LearningError(f"{name} must be a positive finite number, got {value!r}") from exc
    if not math.isfinite(v) or v <= 0.0:
        raise LearningError(f"{name} must be a positive finite number (> 0), got {v}")
    return v


def _finite_array(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise LearningError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if shape is not None and arr.shape != shape:
        raise LearningError(f"{name} has shape {arr.shape}, expected shape {shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))
        raise LearningError(
            f"{name} contains non-finite values (NaN/inf) at index {tuple(int(i) for i in bad[0])}; all values must be finite"
        )
    return arr


def _derivative_arg(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    arr = _finite_array(name, value)
    if arr.ndim == 1 and shape[1] == 1:
        arr = arr[:, None]
    if arr.shape != shape:
        raise LearningError(f"{name} has shape {arr.shape}, expected the shape of y {shape}")
    return arr


def _trajectory_args(t: Any, y: Any, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(t (T,), y (T, D)) of a demonstration to fit `what` to: finite, matching, >= 3 samples, t increasing."""
    t_arr = _finite_array("t", t)
    if t_arr.ndim != 1:
        raise LearningError(f"t must be a 1-D array of sample times (T,), got shape {t_arr.shape}")
    y_arr = _finite_array("y (trajectory)", y)
    if y_arr.ndim == 1:
        y_arr = y_arr[:, None]
    if y_arr.ndim != 2:
        raise LearningError(f"y must have shape (T, D) (or (T,) for one DoF), got shape {y_arr.shape}")
    n_t = y_arr.shape[0]
    if t_arr.shape[0] != n_t:
        raise LearningError(
            f"shape mismatch: t has {t_arr.shape[0]} samples but y has {n_t} rows; expected y of shape "
            f"({t_arr.shape[0]}, D)"
        )
    if n_t < 3:
        raise LearningError(f"need at least 3 trajectory samples to fit {what}, got {n_t}")
    if np.any(np.diff(t_arr) <= 0.0):
        raise LearningError("t must be strictly increasing (duplicate or decreasing sample times found)")
    return t_arr, y_arr


def _uniform_period(t: np.ndarray, message: str) -> float:
    """The sample period [s] of increasing times t (T,); LearningError(message) if they are not uniform."""
    gaps = np.diff(t)
    dt = float(gaps.mean())
    if np.max(np.abs(gaps - dt)) > 1e-6 * dt:
        raise LearningError(message)
    return dt


def basis_centers(n_basis: int, alpha_x: float = DEFAULT_ALPHA_X) -> np.ndarray:
    """Centres ``c_i = exp(-alpha_x * i / (M - 1))``, ``i = 0..M-1`` (Eq. 22), shape (M,).

    Equally spaced in time over ``[0, tau]`` because ``x(t) = exp(-alpha_x t / tau)`` (Eq. 23).
    """
    if isinstance(n_basis, bool) or not isinstance(n_basis, int | np.integer) or n_basis < 2:
        raise LearningError(f"n_basis (M) must be an integer >= 2, got {n_basis!r}")
    alpha_x = _positive_float("alpha_x", alpha_x)
    return np.exp(-alpha_x * np.arange(n_basis) / (n_basis - 1))


def basis_widths(centers: np.ndarray, width_factor: float = DEFAULT_WIDTH_FACTOR) -> np.ndarray:
    """Widths ``h_i = k / (c_{i+1} - c_i)**2`` and ``h_M = h_{M-1}`` (Eq. 22), shape (M,), unit 1/phase²."""
    centers = _finite_array("centers", centers)
    if centers.ndim != 1 or centers.size < 2:
        raise LearningError(f"centers must be a 1-D array with at least 2 entries, got shape {centers.shape}")
    k = _positive_float("width_factor", width_factor)
    gaps = np.diff(centers)
    if np.any(gaps == 0.0):
        raise LearningError("centers must be distinct (a zero gap gives an infinite width)")
    h = np.empty_like(centers)
    h[:-1] = k / gaps**2
    h[-1] = h[-2]
    return h


@dataclass(eq=False)
class DMP:
    """A fitted (or hand-built) multi-DoF DMP of Eqs. (20)-(23) with one shared phase.

    Attributes: ``alpha_x`` (Eq. 23), ``alpha_z``, ``beta_z`` (Eq. 20), ``centers`` (M,) and ``widths`` (M,)
    of the basis functions (Eq. 22), ``weights`` (D, M) in rad, ``goal`` ``g`` (D,) in rad, ``y0`` (D,) start
    position in rad, ``z0`` (D,) start value of ``z = tau * ydot`` in rad (tau-invariant; zero for a start at
    rest), ``tau`` the movement duration in s. The learnable parameter vector for PoWER is
    ``weights.ravel()`` (DoF-major: the M weights of DoF 0 first); see :meth:`theta` / :meth:`with_theta`.
    """

    alpha_x: float
    alpha_z: float
    beta_z: float
    centers: np.ndarray
    widths: np.ndarray
    weights: np.ndarray
    goal: np.ndarray
    y0: np.ndarray
    tau: float
    z0: np.ndarray = None  # type: ignore[assignment]  # None -> zeros (start at rest)

    def __post_init__(self) -> None:
        self.alpha_x = _positive_float("alpha_x", self.alpha_x)
        self.alpha_z = _positive_float("alpha_z", self.alpha_z)
        self.beta_z = _positive_float("beta_z", self.beta_z)
        self.tau = _positive_float("tau", self.tau)
        self.centers = _finite_array("centers", self.centers)
        if self.centers.ndim != 1 or self.centers.size < 2:
            raise LearningError(
                f"centers must be 1-D with M >= 2 basis functions, got shape {self.centers.shape}"
            )
        m = self.centers.size
        self.widths = _finite_array("widths", self.widths, (m,))
        if np.any(self.widths <= 0.0):
            raise LearningError("widths h_i must all be > 0 (Eq. 22)")
        self.weights = _finite_array("weights", self.weights)
        if self.weights.ndim == 1:
            self.weights = self.weights[None, :]
        if self.weights.ndim != 2 or self.weights.shape[1] != m:
            raise LearningError(
                f"weights has shape {self.weights.shape}, expected (D, M) with M = {m} basis functions"
            )
        d = self.weights.shape[0]
        self.goal = _finite_array("goal", self.goal, (d,))
        self.y0 = _finite_array("y0", self.y0, (d,))
        self.z0 = np.zeros(d) if self.z0 is None else _finite_array("z0", self.z0, (d,))

    # ------------------------------------------------------------------ properties
    @property
    def n_dofs(self) -> int:
        """Number of DoFs D."""
        return int(self.weights.shape[0])

    @property
    def n_basis(self) -> int:
        """Number of basis functions M per DoF."""
        return int(self.centers.size)

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(
        cls,
        t: Any,
        y: Any,
        goal: Any = None,
        n_basis: int = 30,
        *,
        tau: float | None = None,
        yd: Any = None,
        ydd: Any = None,
        alpha_x: float = DEFAULT_ALPHA_X,
        alpha_z: float = DEFAULT_ALPHA_Z,
        beta_z: float | None = None,
        width_factor: float = DEFAULT_WIDTH_FACTOR,
        start_at_rest: bool = False,
        regression: str = "lwr",
        centers: Any = None,
        widths: Any = None,
        y0: Any = None,
        yd0: Any = None,
    ) -> DMP:
        """Fit the weights; this method's default is locally weighted regression (LWR, Schaal et al.; Ijspeert
        et al. 2013), the learning pipeline's (:func:`wbc.learning.learn.fit_initial_dmp`, ``wbc learn``) is
        ``regression="trajectory"``.

        ``t`` (T,) strictly increasing sample times in s; ``y`` (T, D) joint trajectory in rad (a 1-D ``y``
        is one DoF); ``goal`` ``g`` (D,) in rad, default ``y[-1]`` (in the paper: the human's final
        configuration). ``tau`` defaults to the duration ``t[-1] - t[0]``. ``yd`` (T, D) in rad/s and ``ydd``
        (T, D) in rad/s² may be passed; otherwise they are computed with second-order finite differences
        (``np.gradient(..., edge_order=2)``, non-uniform ``t`` allowed). With ``s = t - t[0]``, ``x = exp(-alpha_x
        s / tau)`` and the target (Eqs. 20-21 solved for f)::

            f_target = tau**2 * ydd - alpha_z * (beta_z * (g - y) - tau * yd)

        each weight is the weighted least-squares fit of ``f_target ≈ w_i * x`` with sample weights
        ``Psi_i(x)``: ``w_i = sum(Psi_i x f_target) / sum(Psi_i x**2)``. ``beta_z`` defaults to ``alpha_z / 4``
        (critically damped). The start velocity ``ydot(0)`` is kept in ``z0 = tau * yd[0]`` so the
        reproduction starts on the demonstration; ``start_at_rest=True`` sets ``z0 = 0`` instead.
        ``regression="ls"`` replaces LWR by one global least-squares fit of ``f_target`` on the normalised
        features ``Psi_i x / sum_j Psi_j`` (more accurate, not what the paper uses). ``regression="trajectory"``
        chooses the weights that minimise the squared error of the DMP's own output ``y`` (RK4 at the sample
        period, which must then be uniform) against ``y`` at the samples (module docstring); ``ydd`` is not
        used, ``yd`` only for ``z0``. ``centers`` (M,) and
        ``widths`` (M,) replace the default basis (:func:`basis_centers`, :func:`basis_widths`); then
        ``n_basis`` and ``width_factor`` are ignored. ``y0`` (D,) [rad] and ``yd0`` (D,) [rad/s] replace the
        start state taken from the data (``y[0]``, ``yd[0]``), e.g. the end state of the previous primitive of
        a :class:`~wbc.learning.sequence.DMPSequence`; with ``"trajectory"`` the weights are then fitted
        for the rollout that starts there. ``yd0`` and ``start_at_rest=True`` exclude each other.
        """
        if regression not in REGRESSION_CHOICES:
            raise LearningError(f"unknown regression {regression!r}; valid choices: {REGRESSION_CHOICES}")
        t_arr, y_arr = _trajectory_args(t, y, "a DMP")
        n_t, n_d = y_arr.shape
        if centers is None:
            centers = basis_centers(n_basis, alpha_x)
        else:
            centers = _finite_array("centers", centers)
            if centers.ndim != 1 or centers.size < 2:
                raise LearningError(f"centers must be 1-D with M >= 2 entries, got shape {centers.shape}")
        if widths is None:
            widths = basis_widths(centers, width_factor)
        else:
            widths = _finite_array("widths", widths, centers.shape)
            if np.any(widths <= 0.0):
                raise LearningError("widths h_i must all be > 0 (Eq. 22)")
        alpha_z = _positive_float("alpha_z", alpha_z)
        beta_z = alpha_z / 4.0 if beta_z is None else _positive_float("beta_z", beta_z)
        tau_v = float(t_arr[-1] - t_arr[0]) if tau is None else _positive_float("tau", tau)
        if tau is None:
            tau_v = _positive_float("tau (duration t[-1] - t[0])", tau_v)
        g = y_arr[-1].copy() if goal is None else _finite_array("goal", goal).reshape(-1)
        if g.shape != (n_d,):
            raise LearningError(f"goal has {g.size} entries, expected one per DoF: shape ({n_d},)")

        yd_arr = (
            np.gradient(y_arr, t_arr, axis=0, edge_order=2)
            if yd is None
            else _derivative_arg("yd", yd, (n_t, n_d))
        )
        if yd0 is not None and start_at_rest:
            raise LearningError("pass either yd0 (the start velocity) or start_at_rest=True, not both")
        y_start = y_arr[0].copy() if y0 is None else _finite_array("y0", y0, (n_d,))
        if start_at_rest:
            z0 = np.zeros(n_d)
        else:
            z0 = tau_v * (yd_arr[0] if yd0 is None else _finite_array("yd0", yd0, (n_d,)))
        if regression == "trajectory":
            free = cls(
                alpha_x=float(alpha_x),
                alpha_z=alpha_z,
                beta_z=beta_z,
                centers=centers,
                widths=widths,
                weights=np.zeros((n_d, centers.size)),
                goal=g,
                y0=y_start,
                tau=tau_v,
                z0=z0,
            )
            free.weights = _fit_trajectory(free, t_arr, y_arr)
            return free
        ydd_arr = (
            np.gradient(yd_arr, t_arr, axis=0, edge_order=2)
            if ydd is None
            else _derivative_arg("ydd", ydd, (n_t, n_d))
        )

        f_target = tau_v**2 * ydd_arr - alpha_z * (beta_z * (g[None, :] - y_arr) - tau_v * yd_arr)  # (T, D)
        x = np.exp(-alpha_x * (t_arr - t_arr[0]) / tau_v)  # (T,)
        psi = np.exp(-widths[None, :] * (x[:, None] - centers[None, :]) ** 2)  # (T, M)
        if regression == "lwr":
            num = (psi * x[:, None]).T @ f_target  # (M, D)
            den = psi.T @ (x**2)  # (M,)
            if np.any(den <= 1e-300):
                raise LearningError(
                    "a basis function has no support in the data; use fewer basis functions or more samples"
                )
            weights = (num / den[:, None]).T  # (D, M)
        else:
            features = psi * (x / psi.sum(axis=1))[:, None]  # (T, M)
            weights = np.linalg.lstsq(features, f_target, rcond=None)[0].T  # (D, M)
        return cls(
            alpha_x=float(alpha_x),
            alpha_z=alpha_z,
            beta_z=beta_z,
            centers=centers,
            widths=widths,
            weights=weights,
            goal=g,
            y0=y_start,
            tau=tau_v,
            z0=z0,
        )

    # ------------------------------------------------------------------ evaluation
    def phase(self, t: Any, tau: float | None = None) -> np.ndarray:
        """Phase ``x(t) = exp(-alpha_x t / tau)`` (closed-form solution of Eq. 23), same shape as ``t``."""
        tau_v = self.tau if tau is None else _positive_float("tau", tau)
        return np.exp(-self.alpha_x * np.asarray(t, dtype=float) / tau_v)

    def basis(self, x: Any) -> np.ndarray:
        """Basis activations ``Psi_i(x)`` (Eq. 22), shape (..., M) for phase ``x`` of shape (...)."""
        x = np.asarray(x, dtype=float)[..., None]
        return np.exp(-self.widths * (x - self.centers) ** 2)

    def forcing(self, x: Any, weights: Any = None) -> np.ndarray:
        """Forcing term ``f(x)`` of Eq. (22) (no ``(g - y0)`` scaling), shape (..., D) for ``x`` (...), rad."""
        w = self._weights_arg(weights)
        x_arr = np.asarray(x, dtype=float)
        psi = self.basis(x_arr)
        return (psi @ w.T) / psi.sum(axis=-1, keepdims=True) * x_arr[..., None]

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
        """Integrate Eqs. (20)-(23) at control period ``dt`` (s) with classical RK4 (phase in closed form).

        ``tau`` (s), ``y0`` (D,), ``goal`` (D,), ``weights`` (D, M) or flat (D*M,) override the stored values;
        ``t_end`` (s, default ``tau``) is the integration horizon; ``yd0`` (D,) rad/s overrides the start
        velocity (default: the stored ``z0 / tau``, i.e. ``z(0) = z0``, which keeps the path tau-invariant).
        Returns ``t`` (N,) = ``0, dt, 2 dt, ...`` up to ``t_end`` and ``y``, ``yd``, ``ydd`` each (N, D) in rad, rad/s, rad/s².
        """
        dt = _positive_float("dt", dt)
        tau_v = self.tau if tau is None else _positive_float("tau", tau)
        t_end_v = tau_v if t_end is None else _positive_float("t_end", t_end)
        d = self.n_dofs
        y_start = self.y0 if y0 is None else _finite_array("y0", y0, (d,))
        g = self.goal if goal is None else _finite_array("goal", goal, (d,))
        w = self._weights_arg(weights)
        z_start = self.z0 if yd0 is None else tau_v * _finite_array("yd0", yd0, (d,))
        # RK4 is stable for |lambda| dt < 2.78 on the real axis; lambda = roots of s^2 + a_z s + a_z b_z over tau.
        lam = float(np.max(np.abs(np.roots([1.0, self.alpha_z, self.alpha_z * self.beta_z])))) / tau_v
        if lam * dt > 2.5:
            raise LearningError(
                f"dt = {dt} s is too large for tau = {tau_v} s (RK4 unstable); expected dt < {2.5 / lam:.4g} s"
            )
        n = int(math.floor(t_end_v / dt + 1e-9)) + 1
        if n > 50_000_000 // max(d, 1):
            raise LearningError(f"rollout would need {n} steps (t_end / dt too large); use a larger dt")
        t = np.arange(n) * dt
        az, bz = self.alpha_z, self.beta_z
        # Phase at the samples and the RK4 mid-points, and the forcing term there (independent of the state).
        x_all = self.phase(np.arange(2 * n - 1) * (0.5 * dt), tau_v)
        f_all = self.forcing(x_all, w)  # (2N-1, D)

        def deriv(yv: np.ndarray, zv: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return zv / tau_v, (az * (bz * (g - yv) - zv) + f) / tau_v

        ys = np.empty((n, d))
        zs = np.empty((n, d))
        yv = y_start.astype(float).copy()
        zv = z_start.astype(float).copy()
        ys[0], zs[0] = yv, zv
        h = dt
        for k in range(n - 1):
            f0, fm, f1 = f_all[2 * k], f_all[2 * k + 1], f_all[2 * k + 2]
            k1y, k1z = deriv(yv, zv, f0)
            k2y, k2z = deriv(yv + 0.5 * h * k1y, zv + 0.5 * h * k1z, fm)
            k3y, k3z = deriv(yv + 0.5 * h * k2y, zv + 0.5 * h * k2z, fm)
            k4y, k4z = deriv(yv + h * k3y, zv + h * k3z, f1)
            yv = yv + (h / 6.0) * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
            zv = zv + (h / 6.0) * (k1z + 2.0 * k2z + 2.0 * k3z + k4z)
            ys[k + 1], zs[k + 1] = yv, zv
        f_s = f_all[::2]
        yd = zs / tau_v
        ydd = (az * (bz * (g - ys) - zs) + f_s) / tau_v**2
        return t, ys, yd, ydd

    def weight_response(self, dt: float, tau: float | None = None, t_end: float | None = None) -> np.ndarray:
        """Output response ``Y`` (N, M) [rad per unit weight] of Eqs. (20)-(23) to each weight, on the grid of
        :meth:`rollout` (same ``dt``, ``tau``, ``t_end``): ``y = y_free + Y @ w.T`` for weights ``w`` (D, M),
        ``y_free`` the rollout with zero weights. The same for every DoF (one shared phase); exact for the
        RK4 integration because it is linear in the forcing term."""
        m = self.n_basis
        unit = self.replace(weights=np.eye(m), goal=np.zeros(m), y0=np.zeros(m), z0=np.zeros(m))
        return unit.rollout(dt, tau=tau, t_end=t_end)[1]

    # ------------------------------------------------------------------ parameters for learning
    def theta(self) -> np.ndarray:
        """Flat learnable parameter vector ``weights.ravel()``, shape (D*M,), DoF-major."""
        return self.weights.ravel().copy()

    def with_theta(self, theta: Any) -> DMP:
        """Copy of this DMP with weights from a flat vector ``theta`` (D*M,) (inverse of :meth:`theta`)."""
        return self.replace(weights=self._weights_arg(theta))

    def replace(self, **changes: Any) -> DMP:
        """Copy with some fields replaced (validated again)."""
        unknown = set(changes) - set(_ARRAY_FIELDS) - set(_SCALAR_FIELDS)
        if unknown:
            raise LearningError(
                f"unknown DMP field(s) {sorted(unknown)}; valid fields: {sorted(_ARRAY_FIELDS + _SCALAR_FIELDS)}"
            )
        fields = {k: getattr(self, k) for k in _ARRAY_FIELDS + _SCALAR_FIELDS}
        fields.update(changes)
        return DMP(**fields)

    def _weights_arg(self, weights: Any) -> np.ndarray:
        if weights is None:
            return self.weights
        w = _finite_array("weights", weights)
        shape = (self.n_dofs, self.n_basis)
        if w.shape == (self.n_dofs * self.n_basis,):
            return w.reshape(shape)
        if w.shape != shape:
            raise LearningError(
                f"weights has shape {w.shape}, expected (D, M) = {shape} or flat ({shape[0] * shape[1]},)"
            )
        return w

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """Plain-python dict (JSON-serialisable, floats round-trip exactly)."""
        out: dict[str, Any] = {"format": _FORMAT, "version": _FORMAT_VERSION}
        for k in _SCALAR_FIELDS:
            out[k] = float(getattr(self, k))
        for k in _ARRAY_FIELDS:
            out[k] = np.asarray(getattr(self, k), dtype=float).tolist()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DMP:
        """Inverse of :meth:`to_dict`; raises :class:`LearningError` on missing keys or a wrong format tag."""
        if not isinstance(data, dict):
            raise LearningError(f"DMP data must be a dict, got {type(data).__name__}")
        fmt = data.get("format", _FORMAT)
        if fmt != _FORMAT:
            hint = (
                " (a DMP sequence: read it with wbc.learning.load_dmp)"
                if fmt == "wbc.learning.DMPSequence"
                else ""
            )
            raise LearningError(f"not a DMP file: format tag is {fmt!r}, expected {_FORMAT!r}{hint}")
        version = int(data.get("version", _FORMAT_VERSION))
        if version != _FORMAT_VERSION:
            raise LearningError(f"unsupported DMP format version {version}; supported: {_FORMAT_VERSION}")
        missing = [k for k in _SCALAR_FIELDS + _ARRAY_FIELDS if k not in data and k != "z0"]
        if missing:
            raise LearningError(
                f"DMP data is missing key(s) {missing}; required: {list(_SCALAR_FIELDS + _ARRAY_FIELDS[:-1])}"
            )
        return cls(**{k: data[k] for k in _SCALAR_FIELDS + _ARRAY_FIELDS if k in data})

    def save(self, path: str | Path) -> Path:
        """Write to ``.json`` (exact float round trip) or ``.npz`` (``allow_pickle=False``); returns the path."""
        p = Path(path)
        suffix = p.suffix.lower()
        if suffix == ".json":
            p.write_text(json.dumps(self.to_dict(), indent=1))
        elif suffix == ".npz":
            arrays: dict[str, Any] = {k: np.asarray(getattr(self, k), dtype=float) for k in _ARRAY_FIELDS}
            arrays.update({k: np.float64(getattr(self, k)) for k in _SCALAR_FIELDS})
            np.savez(p, format=np.str_(_FORMAT), version=np.int64(_FORMAT_VERSION), **arrays)
        else:
            raise LearningError(
                f"unsupported DMP file suffix {p.suffix!r} for {p}; valid choices: {', '.join(_SUFFIXES)}"
            )
        return p

    @classmethod
    def load(cls, path: str | Path) -> DMP:
        """Read a file written by :meth:`save` (``.json`` or ``.npz``)."""
        p, data = read_dmp_file(path)
        return cls.from_dict(data) if p.suffix.lower() == ".json" else dmp_from_arrays(p, data)


_SUFFIXES = (".json", ".npz")


def read_dmp_file(path: str | Path) -> tuple[Path, Any]:
    """(path, contents) of a DMP or DMP-sequence file: the parsed JSON, or the ``.npz``'s arrays by name
    (``allow_pickle=False``); a bad suffix, a missing or unreadable file is a :class:`LearningError`."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in _SUFFIXES:
        raise LearningError(
            f"unsupported DMP file suffix {p.suffix!r} for {p}; valid choices: {', '.join(_SUFFIXES)}"
        )
    if not p.is_file():
        raise LearningError(f"DMP file {p} does not exist")
    try:
        if suffix == ".json":
            return p, json.loads(p.read_text())
        with np.load(p, allow_pickle=False) as z:
            return p, {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError) as exc:
        raise LearningError(f"could not read DMP file {p}: {exc}") from exc


def dmp_from_arrays(p: Path, arrays: dict[str, Any]) -> DMP:
    """A :class:`DMP` from the arrays of its ``.npz`` file ``p`` (see :meth:`DMP.save`)."""
    data = dict(arrays)
    try:
        data["format"] = str(data.get("format", _FORMAT))
        data["version"] = int(data.get("version", _FORMAT_VERSION))
        for k in _SCALAR_FIELDS:
            if k in data:
                data[k] = float(data[k])
    except (ValueError, KeyError) as exc:
        raise LearningError(f"could not read DMP file {p}: {exc}") from exc
    return DMP.from_dict(data)


def _fit_trajectory(free: DMP, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Weights (D, M) minimising ``||y_free + Y w - y||`` at the samples ``t`` (T,), ``y`` (T, D) [rad] for
    the DMP ``free`` (zero weights; its ``tau``, ``g``, ``y0``, ``z0`` kept): ``regression="trajectory"``."""
    dt = _uniform_period(
        t,
        "regression='trajectory' needs uniformly sampled t (the DMP is integrated at that period); "
        "resample the trajectory, or use regression='lwr' or 'ls'",
    )
    duration = float(t[-1] - t[0])
    y_free = free.rollout(dt, t_end=duration)[1]
    resp = free.weight_response(dt, t_end=duration)
    if y_free.shape[0] != t.size:
        raise LearningError(f"DMP rollout gave {y_free.shape[0]} samples for the {t.size} of the trajectory")
    return np.linalg.lstsq(resp, y - y_free, rcond=None)[0].T


def fit_dmp(t: Any, y: Any, goal: Any = None, n_basis: int = 30, **kwargs: Any) -> DMP:
    """Functional alias of :meth:`DMP.fit`."""
    return DMP.fit(t, y, goal, n_basis, **kwargs)
