"""Cross-check against the DMP of the optional PyPI package ``movement_primitives`` (skipped if absent).

Formulation differences (movement_primitives 0.9.1, ``movement_primitives.dmp.DMP``, smooth_scaling off):

* Transformation system: identical to Eqs. (20)-(21), ``tau**2 ydd = alpha_y (beta_y (g - y) - tau yd) + f``
  with ``alpha_y = 25``, ``beta_y = 6.25`` (their ``alpha_y``/``beta_y`` are our ``alpha_z``/``beta_z``).
* Forcing term: identical to Eq. (22), ``f = z sum(w Psi) / sum(Psi)`` with no ``(g - y0)`` scaling.
* Phase: ``z = exp(-alpha t / tau)`` with ``alpha = ln(100)`` (our default ``alpha_x``); their ``alpha_z``
  is the *phase* constant. Basis: centres at equally spaced times like ours, widths
  ``ln(1/0.8) / (c_{i+1} - c_i)**2`` (overlap 0.8, much wider than our LWR default ``4 / gap**2``).
* Fit: one global (ridge) least-squares regression, not LWR; derivatives by first-order ``np.gradient``
  with the final velocity and acceleration forced to 0. Our ``regression="ls"`` with their basis is the
  closest analogue, so weights agree only to a few per cent, reproductions to ~1e-4 rad.
* Integration: ``open_loop`` starts at rest (hence a demo that starts at rest and ``start_at_rest=True``).
  Their RK4 step evaluates the forcing term one control step ahead (at ``t_{k+1}``, ``t_{k+1} + dt/2``,
  ``t_{k+1} + dt``), which shifts the output by ~2e-2 rad here; we therefore compare against their
  Euler integrator with a fine internal step, which converges (O(int_dt)) to our RK4 solution.
"""

from __future__ import annotations

import numpy as np
import pytest

from wbc.learning import DMP

mp_dmp = pytest.importorskip("movement_primitives.dmp")

TAU, DT, D, M = 2.0, 0.01, 3, 20


@pytest.fixture(scope="module")
def demo() -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, TAU + DT / 2, DT)
    s = t / TAU
    min_jerk = 10 * s**3 - 15 * s**4 + 6 * s**5
    y = np.stack(
        [0.5 * min_jerk + 0.2 * np.sin(np.pi * s) ** 2 * np.sin(2 * np.pi * (d + 1) * s) for d in range(D)], 1
    )
    return t, y


def _their_dmp(t: np.ndarray, y: np.ndarray, int_dt: float = 1e-3):
    ref = mp_dmp.DMP(n_dims=D, execution_time=TAU, dt=DT, n_weights_per_dim=M, int_dt=int_dt)
    ref.imitate(t, y)
    return ref


def _ours_with_their_parameters(ref, y: np.ndarray) -> DMP:
    ft = ref.forcing_term
    return DMP(
        alpha_x=ft.alpha_z,
        alpha_z=float(ref.alpha_y[0]),
        beta_z=float(ref.beta_y[0]),
        centers=ft.centers,
        widths=ft.widths,
        weights=ft.weights_,
        goal=y[-1],
        y0=y[0],
        tau=TAU,
    )


def _euler_name() -> str:
    from movement_primitives.dmp._dmp import DMP_STEP_FUNCTIONS

    return "euler-cython" if "euler-cython" in DMP_STEP_FUNCTIONS else "euler"


def test_forcing_term_identical(demo) -> None:
    t, y = demo
    ref = _their_dmp(t, y)
    ours = _ours_with_their_parameters(ref, y)
    x = np.linspace(0.005, 1.0, 200)
    np.testing.assert_allclose(ours.forcing(x), ref.forcing_term.forcing_term(x).T, rtol=1e-12, atol=1e-10)


def test_transformation_system_matches_their_fine_euler(demo) -> None:
    t, y = demo
    ours = _ours_with_their_parameters(_their_dmp(t, y), y)
    _, y_ours, _, _ = ours.rollout(DT)
    gaps = []
    for int_dt in (1e-3, 1e-4):
        _, y_ref = _their_dmp(t, y, int_dt).open_loop(step_function=_euler_name())
        gaps.append(np.abs(y_ref[: len(y_ours)] - y_ours).max())
    print(f"max |ours RK4 - theirs Euler| for int_dt 1e-3, 1e-4: {gaps[0]:.2e}, {gaps[1]:.2e} rad")
    assert gaps[1] < 5e-4 and gaps[1] < gaps[0] / 5  # first-order convergence towards our solution


def test_fits_agree(demo) -> None:
    t, y = demo
    ref = _their_dmp(t, y)
    _, y_ref = ref.open_loop(step_function=_euler_name())
    ft = ref.forcing_term
    ours = DMP.fit(
        t, y, alpha_x=ft.alpha_z, centers=ft.centers, widths=ft.widths, regression="ls", start_at_rest=True
    )
    rel = np.abs(ours.weights - ft.weights_).max() / np.abs(ft.weights_).max()
    _, y_ls, _, _ = ours.rollout(DT)
    _, y_lwr, _, _ = DMP.fit(t, y, n_basis=M).rollout(DT)
    rms = lambda a: float(np.sqrt(np.mean((a[: len(t)] - y) ** 2)))  # noqa: E731
    print(
        f"weights rel. diff {rel:.3f}; RMS vs demo: theirs {rms(y_ref):.1e}, ours ls {rms(y_ls):.1e}, "
        f"ours lwr {rms(y_lwr):.1e} rad"
    )
    assert rel < 0.05
    assert rms(y_ls) < 1e-3 and rms(y_ref) < 5e-3 and rms(y_lwr) < 1e-2
    assert np.abs(y_ls - ours.rollout(DT, weights=ft.weights_)[1]).max() < 5e-4
