"""ZMP preview control on the cart-table model (Kajita et al., "Biped walking pattern generation by using
preview control of zero-moment point", ICRA 2003; the paper's ref. [4]).

The CoG at constant height z_c moves as the linear inverted pendulum (Eqs. 3-5): its ZMP is
p = c − (z_c / g) c̈ per horizontal axis. With the jerk u as input and the state x = (c, ċ, c̈), sampled at dt:

    x(k+1) = A x(k) + B u(k),   p(k) = C x(k),
    A = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]],  B = [dt³/6, dt²/2, dt]ᵀ,  C = [1, 0, −z_c/g].

Preview control minimizes Σ Qe e² + R Δu² over an infinite horizon (e = p − p_ref, Δ the increments, the
integral form of Katayama et al.), knowing p_ref for the next N samples:

    u(k) = −G_I Σ_{i≤k} e(i) − G_x x(k) − Σ_{j=1..N} G_p(j) p_ref(k+j),

with G_I, G_x and the preview gains G_p from the discrete Riccati equation (computed once, `scipy`). The CoG
starts moving before a change of the reference ZMP (a weight shift begins before the lift), by as much as
the preview window lets it; the gains G_p decay within ~2/ω of look-ahead.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from wbc.errors import ConfigError


class ZMPPreview:
    """Preview controller of both horizontal axes (see the module doc).

    `dt` [s] the period, `z_c` [m] the CoG height, `preview_seconds` [s] the look-ahead, `q_e` and `r` the
    weights of the ZMP error and of the jerk increments. `step(p_ref_future)` advances one period given the
    reference ZMP at this sample and the next N = round(preview_seconds / dt), (N + 1, 2) [m] (shorter: the
    last value is held), and returns the CoG position, velocity, acceleration (2,) each and the model's ZMP (2,).
    """

    def __init__(
        self,
        dt: float,
        z_c: float,
        preview_seconds: float = 1.6,
        q_e: float = 1.0,
        r: float = 1e-6,
        g: float = 9.81,
    ) -> None:
        if not (dt > 0 and z_c > 0 and preview_seconds > 0 and q_e > 0 and r > 0):
            raise ConfigError(
                f"ZMPPreview: need dt, z_c, preview_seconds, q_e, r > 0, got {dt}, {z_c}, {preview_seconds}, {q_e}, {r}"
            )
        self.dt, self.z_c, self.g = dt, z_c, g
        self.n = max(1, int(round(preview_seconds / dt)))
        A = np.array([[1.0, dt, dt * dt / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        B = np.array([[dt**3 / 6.0], [dt * dt / 2.0], [dt]])
        C = np.array([[1.0, 0.0, -z_c / g]])
        # the incremental system: (Σe, Δx) with x̃(k+1) = Ã x̃(k) + B̃ Δu(k)
        At = np.block([[np.eye(1), C @ A], [np.zeros((3, 1)), A]])
        Bt = np.vstack([C @ B, B])
        It = np.array([[1.0], [0.0], [0.0], [0.0]])
        Qt = np.zeros((4, 4))
        Qt[0, 0] = q_e
        P = solve_discrete_are(At, Bt, Qt, np.array([[r]]))
        S = float(r + (Bt.T @ P @ Bt)[0, 0])
        K = (Bt.T @ P @ At) / S  # (1, 4)
        self.G_I = float(K[0, 0])
        self.G_x = K[0, 1:].copy()  # (3,)
        Ac = At - Bt @ K
        X = -Ac.T @ P @ It
        gp = np.empty(self.n)
        gp[0] = -self.G_I
        for j in range(1, self.n):
            gp[j] = float((Bt.T @ X)[0, 0]) / S
            X = Ac.T @ X
        self.G_p = gp  # preview gains G_p(1..N)
        self.A, self.B, self.C = A, B[:, 0], C[0]
        self.x = np.zeros((3, 2))  # (c, ċ, c̈) per axis
        self.e_sum = np.zeros(2)

    def reset(self, c: np.ndarray, v: np.ndarray | None = None) -> None:
        """Start at rest (or at velocity `v`) at CoG position `c` (2,) [m], the integral of the error cleared."""
        self.x = np.zeros((3, 2))
        self.x[0] = np.asarray(c, dtype=float)[:2]
        if v is not None:
            self.x[1] = np.asarray(v, dtype=float)[:2]
        self.e_sum = np.zeros(2)

    def zmp(self) -> np.ndarray:
        """The model's ZMP p = c − (z_c/g) c̈ (2,) [m] (Eqs. 3-5)."""
        return self.C @ self.x

    def step(self, p_ref_future: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Advance one period (see the class doc); returns (c, ċ, c̈, p), each (2,)."""
        ref = np.asarray(p_ref_future, dtype=float).reshape(-1, 2)
        if len(ref) == 0:
            raise ConfigError("ZMPPreview.step: the reference ZMP needs at least the next sample")
        if len(ref) < self.n + 1:
            ref = np.vstack([ref, np.repeat(ref[-1:], self.n + 1 - len(ref), axis=0)])
        self.e_sum += self.zmp() - ref[0]
        u = -self.G_I * self.e_sum - self.G_x @ self.x - self.G_p @ ref[1 : self.n + 1]
        self.x = self.A @ self.x + np.outer(self.B, u)
        return self.x[0].copy(), self.x[1].copy(), self.x[2].copy(), self.zmp()
