"""Compiled core of a tick's QP: the objective from rows, the main contact eliminated, equalities and
joint-rate bounds solved exactly by a primal active set (numba).

The problem, in the solver's variables v (nv) = [base twist (6); joint rates θ̇ (nj)]::

    min ½ vᵀ (MᵀM + diag d) v + (fd − Mᵀr)ᵀ v    s.t.  J₀ v = e₀,  E v = e,  lb ≤ θ̇ ≤ ub

M, r are the stacked weighted dense task rows, d, fd the diagonal terms (selection tasks, damping).
J₀ (6 rows, may be empty) is the main support foot: its base block is an adjoint (always invertible), so
v_base = S_b θ̇ + s_b (Eq. 9) eliminates it exactly and the QP is solved over θ̇ (nj) with the remaining
equalities. The equality-only optimum is one KKT solve (Cholesky of the Hessian and of the Schur complement
when both are well conditioned and the KKT residual confirms it, else an LU); if it breaks a bound, the
violated bounds are held at their limits (variables eliminated; one at a time if holding them all leaves a
singular system) and released when their multiplier has the wrong sign, until the KKT conditions hold (the
exact optimum of the convex QP). A strict hierarchy's upper level (rank-deficient rows, 1e-12
regularization, no diagonal term) is solved in the range of its rows and equalities instead, a
(k+m)-square system (`_min_norm`). Joint rates fixed by the levels above (`fixed`) are eliminated too. This is
the Python path of `wbc.qp.QPSolver` (`_kkt`, `_box_active_set`) fused into one compiled call, which removes
the per-call cost of some 40 small numpy operations per tick. `solve_tasks` takes the objective as the
tasks' own rows and weights (fewer Python calls to stack them) and calls `solve`; `solve_levels` does the
same for every level of a strict hierarchy in one call, holding each level's optimum below it.

`solve` returns (status, iterations, equality residual, bound violation), the last two measured on the
answer: status 0 equality-only optimum feasible, 1 active set converged, −1 not converged within
`max_iter`, −2 a singular KKT system on the way; on a negative status the caller solves the QP another way.
A singular main-contact block or a non-finite input raises `numpy.linalg.LinAlgError`. The first call in a
process loads the compiled code from numba's cache beside this file (compiling it on a machine's first run,
~10 s): `warm_up()` does it at `QPSolver` construction, so no control tick pays for it.
"""

from __future__ import annotations

import logging

import numpy as np

from tasks.limits import _rate_bounds
from tasks.program import _run, scratch_args
from wbc.jit import AVAILABLE
from wbc.jit import njit as _njit

log = logging.getLogger(__name__)

_BIG = 1e20  # |bound| at or above this is no bound


@_njit
def _largest_residual(A, b, v, worst):
    """max(worst, largest |A v − b|) over A's rows (NaN if one is NaN), each row's sum in column order, four
    rows' sums at a time."""
    k, nv = A.shape
    p0 = 0
    while p0 + 4 <= k:
        p = p0
        s0, s1, s2, s3 = -b[p], -b[p + 1], -b[p + 2], -b[p + 3]
        for j in range(nv):
            x = v[j]
            s0 += A[p, j] * x
            s1 += A[p + 1, j] * x
            s2 += A[p + 2, j] * x
            s3 += A[p + 3, j] * x
        for a in (abs(s0), abs(s1), abs(s2), abs(s3)):
            if not a <= worst and worst == worst:  # (a NaN stays)
                worst = a
        p0 += 4
    for p in range(p0, k):
        s = -b[p]
        for j in range(nv):
            s += A[p, j] * v[j]
        if not abs(s) <= worst and worst == worst:
            worst = abs(s)
    return worst


@_njit
def _eq_solve_chol(K, rhs, nf, m, sol):
    """Range-space solve of the KKT system [[H, Eᵀ], [E, 0]] sol = rhs (H = K[:nf, :nf] SPD) by a Cholesky
    of H and of the Schur complement E H⁻¹ Eᵀ: ~n³/6 + n²m flops against 2(n+m)³/3 for the LU. Returns
    False (sol unusable) when H or the Schur complement is not well-conditioned enough for it."""
    L = np.empty((nf, nf))
    dmax = 0.0
    for i in range(nf):
        if K[i, i] > dmax:
            dmax = K[i, i]
    # (the sums below run two or four rows or columns at a time, each in its own order: the textbook loops'
    # numbers, without waiting on one sum's additions: test_the_kkt_cholesky_is_the_textbook_loops_bit_for_bit)
    for j in range(nf):
        # the pivot's sum beside the first four rows' below it
        s = K[j, j]
        i0 = j + 1
        if i0 + 4 <= nf:
            i = i0
            s0, s1, s2, s3 = K[i, j], K[i + 1, j], K[i + 2, j], K[i + 3, j]
            for p in range(j):
                ljp = L[j, p]
                s -= ljp * ljp
                s0 -= L[i, p] * ljp
                s1 -= L[i + 1, p] * ljp
                s2 -= L[i + 2, p] * ljp
                s3 -= L[i + 3, p] * ljp
            if not (s > 1e-7 * dmax):  # ill-conditioned (or indefinite, NaN): the LU decides
                return False
            ljj = np.sqrt(s)
            L[j, j] = ljj
            inv = 1.0 / ljj
            L[i, j], L[i + 1, j], L[i + 2, j], L[i + 3, j] = s0 * inv, s1 * inv, s2 * inv, s3 * inv
            i0 += 4
        else:
            for p in range(j):
                s -= L[j, p] * L[j, p]
            if not (s > 1e-7 * dmax):
                return False
            ljj = np.sqrt(s)
            L[j, j] = ljj
            inv = 1.0 / ljj
        while i0 + 4 <= nf:
            i = i0
            s0, s1, s2, s3 = K[i, j], K[i + 1, j], K[i + 2, j], K[i + 3, j]
            for p in range(j):
                ljp = L[j, p]
                s0 -= L[i, p] * ljp
                s1 -= L[i + 1, p] * ljp
                s2 -= L[i + 2, p] * ljp
                s3 -= L[i + 3, p] * ljp
            L[i, j], L[i + 1, j], L[i + 2, j], L[i + 3, j] = s0 * inv, s1 * inv, s2 * inv, s3 * inv
            i0 += 4
        if i0 + 2 <= nf:
            i = i0
            s0, s1 = K[i, j], K[i + 1, j]
            for p in range(j):
                ljp = L[j, p]
                s0 -= L[i, p] * ljp
                s1 -= L[i + 1, p] * ljp
            L[i, j], L[i + 1, j] = s0 * inv, s1 * inv
            i0 += 2
        if i0 < nf:
            i = i0
            s0 = K[i, j]
            for p in range(j):
                s0 -= L[i, p] * L[j, p]
            L[i, j] = s0 * inv
    # Y = L⁻¹ [Eᵀ, rhs_x] (forward substitution), columns 0..m-1: Eᵀ, column m: rhs of the H rows; four, two
    # then one column at a time
    Y = np.empty((nf, m + 1))
    c0 = 0
    while c0 + 4 <= m + 1:
        c = c0
        for i in range(nf):
            s0 = rhs[i] if c == m else K[nf + c, i]
            s1 = rhs[i] if c + 1 == m else K[nf + c + 1, i]
            s2 = rhs[i] if c + 2 == m else K[nf + c + 2, i]
            s3 = rhs[i] if c + 3 == m else K[nf + c + 3, i]
            for p in range(i):
                lip = L[i, p]
                s0 -= lip * Y[p, c]
                s1 -= lip * Y[p, c + 1]
                s2 -= lip * Y[p, c + 2]
                s3 -= lip * Y[p, c + 3]
            lii = L[i, i]
            Y[i, c], Y[i, c + 1], Y[i, c + 2], Y[i, c + 3] = s0 / lii, s1 / lii, s2 / lii, s3 / lii
        c0 += 4
    if c0 + 2 <= m + 1:
        c = c0
        for i in range(nf):
            s0 = rhs[i] if c == m else K[nf + c, i]
            s1 = rhs[i] if c + 1 == m else K[nf + c + 1, i]
            for p in range(i):
                lip = L[i, p]
                s0 -= lip * Y[p, c]
                s1 -= lip * Y[p, c + 1]
            lii = L[i, i]
            Y[i, c], Y[i, c + 1] = s0 / lii, s1 / lii
        c0 += 2
    if c0 < m + 1:
        c = c0
        for i in range(nf):
            s = rhs[i] if c == m else K[nf + c, i]
            for p in range(i):
                s -= L[i, p] * Y[p, c]
            Y[i, c] = s / L[i, i]
    if m > 0:
        S = np.empty((m, m))
        t = np.empty(m)
        # Schur complement S = E H⁻¹ Eᵀ = YᵀY (m×m), and t = E H⁻¹ rhs_x − rhs_e: row a's sums with columns
        # b = a..m (b = m: t) four at a time
        for a in range(m):
            b0 = a
            while b0 + 4 <= m + 1:
                s0 = s1 = s2 = s3 = 0.0
                for i in range(nf):
                    ya = Y[i, a]
                    s0 += ya * Y[i, b0]
                    s1 += ya * Y[i, b0 + 1]
                    s2 += ya * Y[i, b0 + 2]
                    s3 += ya * Y[i, b0 + 3]
                for q, sq in ((0, s0), (1, s1), (2, s2), (3, s3)):
                    b = b0 + q
                    if b == m:
                        t[a] = sq - rhs[nf + a]
                    else:
                        S[a, b] = sq
                        S[b, a] = sq
                b0 += 4
            for b in range(b0, m + 1):
                s = 0.0
                for i in range(nf):
                    s += Y[i, a] * Y[i, b]
                if b == m:
                    t[a] = s - rhs[nf + a]
                else:
                    S[a, b] = s
                    S[b, a] = s
        # ν = S⁻¹ t by a Cholesky of S
        smax = 0.0
        for a in range(m):
            if S[a, a] > smax:
                smax = S[a, a]
        Ls = np.zeros((m, m))
        for j in range(m):
            s = S[j, j]
            for p in range(j):
                s -= Ls[j, p] * Ls[j, p]
            if not (s > 1e-10 * smax):  # dependent equalities: the LU decides
                return False
            Ls[j, j] = np.sqrt(s)
            for i in range(j + 1, m):
                s = S[i, j]
                for p in range(j):
                    s -= Ls[i, p] * Ls[j, p]
                Ls[i, j] = s / Ls[j, j]
        nu = np.empty(m)
        for i in range(m):
            s = t[i]
            for p in range(i):
                s -= Ls[i, p] * nu[p]
            nu[i] = s / Ls[i, i]
        for i in range(m - 1, -1, -1):
            s = nu[i]
            for p in range(i + 1, m):
                s -= Ls[p, i] * nu[p]
            nu[i] = s / Ls[i, i]
        for a in range(m):
            sol[nf + a] = nu[a]
        # L⁻ᵀ-side: z = Y_rhs − Y_E ν, then x = L⁻ᵀ z
        for i in range(nf):
            s = Y[i, m]
            for a in range(m):
                s -= Y[i, a] * nu[a]
            Y[i, m] = s
    for i in range(nf - 1, -1, -1):
        s = Y[i, m]
        for p in range(i + 1, nf):
            s -= L[p, i] * sol[p]
        sol[i] = s / L[i, i]
    # accept only an accurate solution: KKT residual against the right-hand side's scale
    scale = 1.0
    for i in range(nf + m):
        a = abs(rhs[i])
        if a > scale:
            scale = a
    # (K is (nf+m)-square: every row against all of sol; a NaN residual refuses, the LU decides)
    worst = _largest_residual(K, rhs, sol, 0.0)
    return worst <= 1e-11 * scale


@_njit
def _eq_box(H, f, E, e, lb, ub, fixed, x_fixed, tol, max_iter, try_cholesky, x):
    """Exact min ½xᵀHx + fᵀx s.t. E x = e, lb ≤ x ≤ ub, x_i = x_fixed_i where `fixed`, by a primal active
    set on the bounds; x is written.

    Returns (status, iterations): status 0 when the equality-only optimum is feasible, 1 when the active
    set converged, −1 when it did not within `max_iter`, −2 when a KKT system was singular.
    """
    n = H.shape[0]
    m = E.shape[0]
    held = np.zeros(n, np.bool_)
    upper = np.zeros(n, np.bool_)
    free = np.empty(n, np.int64)
    scale = 1.0
    any_held = False
    for i in range(n):
        a = abs(f[i])
        if a > scale:
            scale = a
        if fixed[i]:
            held[i] = True
            any_held = True
    bounds_held = False
    one_at_a_time = False
    for it in range(max_iter + 1):
        nf = 0
        for i in range(n):
            if fixed[i]:
                x[i] = x_fixed[i]
            elif held[i]:
                x[i] = ub[i] if upper[i] else lb[i]
            else:
                free[nf] = i
                nf += 1
        N = nf + m
        K = np.empty((N, N))
        for p in range(nf, N):
            for q in range(nf, N):
                K[p, q] = 0.0
        rhs = np.empty(N)
        for a in range(nf):
            i = free[a]
            if nf == n:  # nothing held: H as it is (contiguous rows)
                for b in range(n):
                    K[a, b] = H[i, b]
            else:
                for b in range(nf):
                    K[a, b] = H[i, free[b]]
            s = -f[i]
            if any_held:
                for j in range(n):
                    if held[j]:
                        s -= H[i, j] * x[j]
            rhs[a] = s
        for p in range(m):
            for b in range(nf):
                w = E[p, free[b]] if nf < n else E[p, b]
                K[nf + p, b] = w
                K[b, nf + p] = w
            s = e[p]
            if any_held:
                for j in range(n):
                    if held[j]:
                        s -= E[p, j] * x[j]
            rhs[nf + p] = s
        sol = np.empty(N)
        if not (try_cholesky and _eq_solve_chol(K, rhs, nf, m, sol)):
            try:
                sol = np.linalg.solve(K, rhs)
            except Exception:  # singular: the held bounds leave the equalities dependent
                if one_at_a_time or not bounds_held:
                    return -2, it
                # restart holding one bound at a time (the most violated): slower, holds fewer
                one_at_a_time = True
                bounds_held = False
                for i in range(n):
                    held[i] = fixed[i]
                continue
        for a in range(nf):
            x[free[a]] = sol[a]
        grew = False
        worst = -1
        worst_v = tol
        for a in range(nf):
            i = free[a]
            viol = max(lb[i] - x[i], x[i] - ub[i])
            if viol > tol:
                grew = True
                if viol > worst_v:
                    worst_v = viol
                    worst = i
                if not one_at_a_time:
                    held[i] = True
                    upper[i] = x[i] > ub[i]
        if grew and one_at_a_time:
            held[worst] = True
            upper[worst] = x[worst] > ub[worst]
        if grew:
            any_held = bounds_held = True
            continue
        if not bounds_held:
            return 0, it
        # multipliers of the held bounds: g = H x + f + Eᵀν must push against the bound
        worst = -1
        worst_g = 0.0
        for i in range(n):
            if held[i] and not fixed[i]:
                g = f[i]
                for j in range(n):
                    g += H[i, j] * x[j]
                for p in range(m):
                    g += E[p, i] * sol[nf + p]
                wrong = (upper[i] and g > 1e-9 * scale) or ((not upper[i]) and g < -1e-9 * scale)
                if wrong and abs(g) > worst_g:
                    worst_g = abs(g)
                    worst = i
        if worst < 0:
            return 1, it
        held[worst] = False
    return -1, max_iter


@_njit
def _gauss_solve(B, R):
    """B X = R in place (R ← X) by Gaussian elimination with partial pivoting; B (k, k) is overwritten.
    For the 6×6 base block of the main contact, where a LAPACK call costs more than the arithmetic.
    False if B is singular."""
    k = B.shape[0]
    c = R.shape[1]
    for p in range(k):
        piv = p
        big = abs(B[p, p])
        for i in range(p + 1, k):
            if abs(B[i, p]) > big:
                big = abs(B[i, p])
                piv = i
        if not big > 0.0:
            return False
        if piv != p:
            for j in range(k):
                B[p, j], B[piv, j] = B[piv, j], B[p, j]
            for j in range(c):
                R[p, j], R[piv, j] = R[piv, j], R[p, j]
        inv = 1.0 / B[p, p]
        for i in range(k):
            if i != p:
                l = B[i, p] * inv
                if l != 0.0:
                    for j in range(p, k):
                        B[i, j] -= l * B[p, j]
                    for j in range(c):
                        R[i, j] -= l * R[p, j]
    for i in range(k):
        inv = 1.0 / B[i, i]
        for j in range(c):
            R[i, j] *= inv
    return True


@_njit
def _min_norm(Mx, rx, Ex, ex, reg_rel, lbx, ubx, tol, x):
    """x = argmin ‖Mx x − rx‖² + ε‖x‖² s.t. Ex x = ex (ε = reg_rel·max(1, max diag MxᵀMx): a strict upper
    level's regularization, no diagonal term) in the range of [Mxᵀ Exᵀ]: x = Mxᵀa + Exᵀb with
    [[Mx Mxᵀ + εI, Mx Exᵀ], [Ex Mxᵀ, Ex Exᵀ]] [a; b] = [rx; ex] (the stationarity εx = Mxᵀ(rx − Mx x) − Exᵀν
    puts x there), a (k+m)-square solve instead of the (n+m)-square KKT LU. False (x unusable) if that
    system is singular or x breaks a bound."""
    k, n = Mx.shape
    m = Ex.shape[0]
    dmax = 1.0
    for i in range(n):
        s = 0.0
        for a in range(k):
            s += Mx[a, i] * Mx[a, i]
        if s > dmax:
            dmax = s
    eps = reg_rel * dmax
    q = k + m
    G = np.empty((q, n))  # [Mx; Ex]
    for i in range(q):
        for c in range(n):
            G[i, c] = Mx[i, c] if i < k else Ex[i - k, c]
    Gm = np.empty((q, q))
    rhs = np.empty((q, 1))
    for i in range(q):
        for j in range(i + 1):
            s = 0.0
            for c in range(n):
                s += G[i, c] * G[j, c]
            if i == j and i < k:
                s += eps
            Gm[i, j] = s
            Gm[j, i] = s
        rhs[i, 0] = rx[i] if i < k else ex[i - k]
    if not _gauss_solve(Gm, rhs):
        return False
    for c in range(n):
        s = 0.0
        for a in range(q):
            s += G[a, c] * rhs[a, 0]
        if not (lbx[c] - tol <= s <= ubx[c] + tol):
            return False
        x[c] = s
    return True


@_njit
def _reduce(A, b, Sb, sb, nb):
    """Rows A v = b over v = [S_b θ̇ + s_b; θ̇] as (A_j + A_b S_b) θ̇ = b − A_b s_b (nb = 6), or as they are."""
    k, n = A.shape[0], A.shape[1] - nb
    Ax = np.empty((k, n))
    bx = np.empty(k)
    for a in range(k):
        for j in range(n):
            Ax[a, j] = A[a, nb + j]
        bx[a] = b[a]
        if nb:
            for c in range(6):
                w = A[a, c]
                if w != 0.0:
                    for j in range(n):
                        Ax[a, j] += w * Sb[c, j]
                    bx[a] -= w * sb[c]
    return Ax, bx


@_njit
def solve(M, r, d, fd, J0, e0, E, e, lb, ub, fixed, theta_fixed, reg_rel, tol, max_iter, v):
    """The tick's QP (module docstring); v (nv,) is written. Returns (status, active-set iterations,
    largest equality residual |J0 v − e0|, |E v − e|, largest bound violation (or |θ̇ − θ̇_fixed|)), the
    last two measured on the returned v.

    M (k, nv), r (k); d, fd (nv); J0 (6 or 0, nv), e0; E (m, nv), e (m); lb, ub (nj) [rad/s];
    `fixed` (nj, bool): joint rates held at `theta_fixed` (nj) [rad/s] (a strict hierarchy's levels above);
    `reg_rel` adds reg_rel·max(1, max diag H) to the Hessian's diagonal (the strict hierarchy's upper levels).
    """
    nv = M.shape[1]
    k = M.shape[0]
    elim = J0.shape[0] == 6
    nb = 6 if elim else 0
    n = nv - nb
    Sb = np.zeros((6, n))
    sb = np.zeros(6)
    if elim:
        B = np.empty((6, 6))
        R = np.empty((6, n + 1))
        for i in range(6):
            for j in range(6):
                B[i, j] = J0[i, j]
            for j in range(n):
                R[i, j] = -J0[i, 6 + j]
            R[i, n] = e0[i]
        if not _gauss_solve(B, R):
            raise np.linalg.LinAlgError("the main contact's base block is singular")
        for i in range(6):
            for j in range(n):
                Sb[i, j] = R[i, j]
            sb[i] = R[i, n]
    Mx, rx = _reduce(M, r, Sb, sb, nb)  # Mx = M_j + M_b S_b, rx = r − M_b s_b
    Ex, ex = _reduce(E, e, Sb, sb, nb)
    lbx = np.empty(n)
    ubx = np.empty(n)
    fx = np.zeros(n, np.bool_)
    xf = np.zeros(n)
    plain = True  # no fixed joint, no diagonal term
    for j in range(n):
        if j < 6 - nb:  # base rates when not eliminated: unbounded
            lbx[j] = -_BIG
            ubx[j] = _BIG
        else:
            lbx[j] = lb[j - 6 + nb]
            ubx[j] = ub[j - 6 + nb]
            fx[j] = fixed[j - 6 + nb]
            xf[j] = theta_fixed[j - 6 + nb]
            if fx[j]:
                plain = False
    for j in range(nv):
        if d[j] != 0.0 or fd[j] != 0.0:
            plain = False
    x = np.empty(n)
    if (
        reg_rel != 0.0
        and plain
        and k + Ex.shape[0] < n
        and _min_norm(Mx, rx, Ex, ex, reg_rel, lbx, ubx, tol, x)
    ):
        status, iters = 0, 0
    else:
        status, iters = _solve_reduced(
            Mx, rx, Ex, ex, d, fd, Sb, sb, nb, elim, lbx, ubx, fx, xf, reg_rel, tol, max_iter, x
        )
    return _finish(x, Sb, sb, nb, elim, J0, e0, E, e, lb, ub, fixed, theta_fixed, status, iters, v)


@_njit
def solve_tasks(
    A,
    b,
    w_task,
    rows_task,
    mu,
    sel_idx,
    sel_b,
    w2_task,
    len_task,
    J0,
    e0,
    E,
    e,
    lb,
    ub,
    fixed,
    theta_fixed,
    reg_rel,
    tol,
    max_iter,
    v,
):
    """`solve` with the objective given as the tasks' own rows, so that the caller stacks them in a few
    calls: dense tasks' rows A (k, nv), b (k), stacked, task t's `rows_task[t]` rows weighted by `w_task[t]`
    (M = w A, r = w b); selection tasks' values `sel_b` at the v indices `sel_idx`, task t's `len_task[t]`
    entries weighted by `w2_task[t]` (its weight squared: d += w², fd −= w² b); damping `mu` on all of v."""
    k, nv = A.shape
    M = np.empty((k, nv))
    r = np.empty(k)
    i = 0
    for t in range(w_task.shape[0]):
        w = w_task[t]
        for _ in range(rows_task[t]):
            for j in range(nv):
                M[i, j] = w * A[i, j]
            r[i] = w * b[i]
            i += 1
    d = np.full(nv, mu)
    fd = np.zeros(nv)
    i = 0
    for t in range(w2_task.shape[0]):
        w2 = w2_task[t]
        for _ in range(len_task[t]):
            j = sel_idx[i]
            d[j] += w2
            fd[j] -= w2 * sel_b[i]
            i += 1
    return solve(M, r, d, fd, J0, e0, E, e, lb, ub, fixed, theta_fixed, reg_rel, tol, max_iter, v)


@_njit
def solve_levels(
    A,
    b,
    w_task,
    rows_task,
    level_task,
    cols_task,
    has_cols,
    mu,
    sel_idx,
    sel_b,
    w2_task,
    len_task,
    sel_level,
    n_levels,
    J0,
    e0,
    E,
    e,
    lb,
    ub,
    tol,
    slack,
    max_iter,
    v,
):
    """A strict hierarchy in one call: `solve` per level, in order, each level's optimum held below it.

    The arguments are `solve_tasks`'s over every level at once, tasks sorted by level (0 .. n_levels−1):
    `level_task` and `sel_level` give each dense and selection task's level; `cols_task[t]` (nj, bool) the
    joint columns of dense task t when `has_cols[t]` (else it acts on all of v). A level above the last is
    solved with the 1e-12 regularization and no damping, the last with damping `mu`. A solved level's
    selection tasks become fixed joint rates; its dense rows become equalities at their solved values,
    dropped once every one of their columns is a fixed joint (then implied by the fixed rates). Returns
    (ok, equality-only optima, active-set optima, largest equality residual, largest bound violation); ok
    False when a level's active set did not settle or its residuals exceed `slack` (v is then unusable); the
    residuals are those of the levels that settled."""
    nv = A.shape[1]
    nj = lb.shape[0]
    n_dense = w_task.shape[0]
    n_sel = w2_task.shape[0]
    fixed = np.zeros(nj, np.bool_)
    theta_fixed = np.zeros(nj)
    alive = np.zeros(n_dense, np.bool_)  # dense tasks held as equalities
    held_b = np.empty(A.shape[0])  # their rows' solved values
    row0 = np.empty(n_dense + 1, np.int64)
    row0[0] = 0
    for t in range(n_dense):
        row0[t + 1] = row0[t] + rows_task[t]
    sel0 = np.empty(n_sel + 1, np.int64)
    sel0[0] = 0
    for t in range(n_sel):
        sel0[t + 1] = sel0[t] + len_task[t]
    m0 = E.shape[0]
    n_eq, n_as = 0, 0
    eq_max, viol_max = 0.0, 0.0
    n_solved = max(n_levels, 1)  # no task: the damping alone, subject to the contacts and bounds
    for lev in range(n_solved):
        last = lev == n_solved - 1
        k = 0
        for t in range(n_dense):
            if level_task[t] == lev:
                k += rows_task[t]
        M = np.empty((k, nv))
        r = np.empty(k)
        i = 0
        for t in range(n_dense):
            if level_task[t] == lev:
                w = w_task[t]
                for a in range(row0[t], row0[t + 1]):
                    for j in range(nv):
                        M[i, j] = w * A[a, j]
                    r[i] = w * b[a]
                    i += 1
        d = np.full(nv, mu if last else 0.0)
        fd = np.zeros(nv)
        for t in range(n_sel):
            if sel_level[t] == lev:
                w2 = w2_task[t]
                for a in range(sel0[t], sel0[t + 1]):
                    j = sel_idx[a]
                    d[j] += w2
                    fd[j] -= w2 * sel_b[a]
        m = m0
        for t in range(n_dense):
            if alive[t]:
                m += rows_task[t]
        Ek = np.empty((m, nv))
        ek = np.empty(m)
        for p in range(m0):
            for j in range(nv):
                Ek[p, j] = E[p, j]
            ek[p] = e[p]
        p = m0
        for t in range(n_dense):
            if alive[t]:
                for a in range(row0[t], row0[t + 1]):
                    for j in range(nv):
                        Ek[p, j] = A[a, j]
                    ek[p] = held_b[a]
                    p += 1
        reg = 0.0 if last else 1e-12
        status, _, eq_res, viol = solve(
            M, r, d, fd, J0, e0, Ek, ek, lb, ub, fixed, theta_fixed, reg, tol, max_iter, v
        )
        if status < 0:
            return False, n_eq, n_as, eq_max, viol_max
        if not eq_res <= eq_max:
            eq_max = eq_res
        if not viol <= viol_max:
            viol_max = viol
        if not (eq_res <= slack and viol <= slack):
            return False, n_eq, n_as, eq_max, viol_max
        n_eq += status == 0
        n_as += status == 1
        if last:
            break
        for t in range(n_sel):
            if sel_level[t] == lev:
                for a in range(sel0[t], sel0[t + 1]):
                    j = sel_idx[a] - 6
                    fixed[j] = True
                    theta_fixed[j] = v[6 + j]
        for t in range(n_dense):
            if level_task[t] == lev:
                alive[t] = True
                # (BLAS, as numpy's A @ v: the held values to the bit of the level-by-level path)
                held_b[row0[t] : row0[t + 1]] = np.dot(A[row0[t] : row0[t + 1]], v)
        for t in range(n_dense):
            if alive[t] and has_cols[t]:
                implied = True
                for j in range(nj):
                    if cols_task[t, j] and not fixed[j]:
                        implied = False
                        break
                if implied:
                    alive[t] = False
    return True, n_eq, n_as, eq_max, viol_max


@_njit
def _solve_reduced(Mx, rx, Ex, ex, d, fd, Sb, sb, nb, elim, lbx, ubx, fx, xf, reg_rel, tol, max_iter, x):
    """The reduced QP over x: its Hessian and gradient, then the equality + bound active set."""
    k, n = Mx.shape
    H = np.zeros((n, n))
    f = np.empty(n)
    for j in range(n):
        f[j] = fd[nb + j]
    for a in range(k):
        for i in range(n):
            w = Mx[a, i]
            if w != 0.0:
                f[i] -= w * rx[a]
                for j in range(i, n):
                    H[i, j] += w * Mx[a, j]
    if elim:  # the base's diagonal terms through v_base = S_b θ̇ + s_b
        for c in range(6):
            dc = d[c]
            gc = fd[c] + dc * sb[c]
            for i in range(n):
                w = Sb[c, i]
                if w != 0.0:
                    f[i] += w * gc
                    if dc != 0.0:
                        wd = dc * w
                        for j in range(i, n):
                            H[i, j] += wd * Sb[c, j]
    dmax = 1.0
    for i in range(n):
        H[i, i] += d[nb + i]
        if H[i, i] > dmax:
            dmax = H[i, i]
        for j in range(i + 1, n):
            H[j, i] = H[i, j]
    if reg_rel != 0.0:
        for i in range(n):
            H[i, i] += reg_rel * dmax
    # a regularized (rank-deficient) level is no case for the Cholesky of H: straight to the LU
    return _eq_box(H, f, Ex, ex, lbx, ubx, fx, xf, tol, max_iter, reg_rel == 0.0, x)


@_njit
def _finish(x, Sb, sb, nb, elim, J0, e0, E, e, lb, ub, fixed, theta_fixed, status, iters, v):
    """v from x, and the answer's measured residuals (see `solve`)."""
    nv = v.shape[0]
    n = nv - nb
    for j in range(n):
        v[nb + j] = x[j]
    if elim:  # v_base = S_b x + s_b, its six sums side by side
        s0, s1, s2, s3, s4, s5 = sb[0], sb[1], sb[2], sb[3], sb[4], sb[5]
        for j in range(n):
            xj = x[j]
            s0 += Sb[0, j] * xj
            s1 += Sb[1, j] * xj
            s2 += Sb[2, j] * xj
            s3 += Sb[3, j] * xj
            s4 += Sb[4, j] * xj
            s5 += Sb[5, j] * xj
        v[0], v[1], v[2], v[3], v[4], v[5] = s0, s1, s2, s3, s4, s5
    # the solution checked in v against the problem as given: equalities (J0, E) and the joint bounds
    eq_res = _largest_residual(E, e, v, _largest_residual(J0, e0, v, 0.0))
    viol = 0.0
    for j in range(nv - 6):
        w = max(lb[j] - v[6 + j], v[6 + j] - ub[j])
        if fixed[j]:
            w = abs(v[6 + j] - theta_fixed[j])
        if not w <= viol:
            viol = w
    return status, iters, eq_res, viol


@_njit
def solve_program(
    lay, fp, floats, colmask, poses, J_world, com, J_com, q, A_G, com_after, A, b, mu, tol, max_iter, v
):
    """A weighted QP's whole tick in one call: the row program (`tasks.program._run`), the joint-rate bounds
    (`tasks.limits._rate_bounds`) and `solve_tasks` on them. The program's and the QP's constant arguments come
    packed in two arrays (`pack_program`: `lay` its ints, `fp` its floats, the weights among them), then
    `_run`'s own arrays and the state's (as `RowProgram.kernel_args` gives them, without the two packed). A and
    b hold the hard contacts' rows (the main contact's first, eliminated when it has 6), the dense tasks' rows,
    then the selection tasks' values (b only). The same operations as the three calls (`RowProgram.run`,
    `combined_rate_bounds`, `solve_tasks`), without the Python between them, and some 20 arguments fewer to
    convert per call than them unpacked. (An edit of `_run` or `_rate_bounds`, in files of their own,
    recompiles it: `wbc.jit.KernelCache`.)"""
    rows_c, rows_d, n_main, n_t, n_i, n_d, n_si, n_s = (
        lay[0],
        lay[1],
        lay[2],
        lay[3],
        lay[4],
        lay[5],
        lay[6],
        lay[7],
    )
    o = _PACK_HEADER
    ints = lay[o : o + 8 * n_t].reshape((n_t, 8))
    o += 8 * n_t
    idx = lay[o : o + n_i]
    rows_task = lay[o + n_i : o + n_i + n_d]
    o += n_i + n_d
    sel_idx = lay[o : o + n_si]
    len_task = lay[o + n_si : o + n_si + n_s]
    nj = v.shape[0] - 6
    w_task = fp[1 : 1 + n_d]
    w2_task = fp[1 + n_d : 1 + n_d + n_s]
    f = 1 + n_d + n_s
    lb = np.empty(nj)
    ub = np.empty(nj)
    _run(ints, idx, floats, colmask, poses, J_world, com, J_com, q, A_G, com_after, A, b)
    _rate_bounds(q, fp[f : f + nj], fp[f + nj : f + 2 * nj], fp[0], fp[f + 2 * nj : f + 3 * nj], lb, ub)
    k0 = 6 if n_main == 6 else 0
    dense = rows_c + rows_d
    fixed = np.zeros(nj, np.bool_)
    theta_fixed = np.zeros(nj)
    return solve_tasks(
        A[rows_c:dense], b[rows_c:dense], w_task, rows_task, mu, sel_idx, b[dense:], w2_task, len_task,
        A[:k0], b[:k0], A[k0:rows_c], b[k0:rows_c], lb, ub, fixed, theta_fixed, 0.0, tol, max_iter, v,
    )  # fmt: skip


_PACK_HEADER = (
    8  # lay[:8]: rows_c, rows_d, n_main, tasks, idx entries, dense tasks, selected indices, selection tasks
)


def pack_program(
    ints: np.ndarray,
    idx: np.ndarray,
    split: tuple[int, int, int],
    rows_task: np.ndarray,
    sel_idx: np.ndarray,
    len_task: np.ndarray,
    rates: tuple[np.ndarray, np.ndarray, float, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`solve_program`'s two packed arguments (lay int64, fp float64) and the weights' views into fp (w_task,
    w2_task: written by the caller before a call). `ints`, `idx`, `split`: a built row program's
    (`RowProgram.ints`, `idx`, `split`); `rows_task`: its dense tasks' row counts; `sel_idx`, `len_task`: the
    selection tasks' indices into v and their lengths; `rates`: `tasks.limits.rate_bounds_args`' (copied: the
    bounds as they are now)."""
    lower_rate, upper_rate, dt, v_max = rates
    n_d, n_s = len(rows_task), len(len_task)
    head = [*split, ints.shape[0], len(idx), n_d, len(sel_idx), n_s]
    lay = np.concatenate([head, ints.ravel(), idx, rows_task, sel_idx, len_task]).astype(np.int64)
    fp = np.concatenate([[dt], np.zeros(n_d + n_s), lower_rate, upper_rate, v_max]).astype(float)
    return lay, fp, fp[1 : 1 + n_d], fp[1 + n_d : 1 + n_d + n_s]


_warm = False


def warm_up() -> None:
    """Compile (or load from numba's cache) `solve_tasks` for the argument types the solver passes, once per
    process, so that no control tick pays for it (~0.2 s from the cache, seconds on a first run)."""
    global _warm
    if _warm or not AVAILABLE:
        return
    nv, nj = 8, 2
    J0 = np.zeros((6, nv))
    J0[:, :6] = np.eye(6)
    # solve_tasks (the solver's entry) runs solve inside: the Cholesky path, then the LU (LAPACK is bound
    # on its first call)
    for reg in (0.0, 1e-12):
        solve_tasks(
            np.zeros((1, nv)),
            np.zeros(1),
            np.ones(1),
            np.ones(1, dtype=np.int64),
            1e-6,
            np.arange(6, nv, dtype=np.int64),
            np.zeros(nj),
            np.ones(1),
            np.full(1, nj, dtype=np.int64),
            J0,
            np.zeros(6),
            np.zeros((0, nv)),
            np.zeros(0),
            -np.ones(nj),
            np.ones(nj),
            np.zeros(nj, dtype=np.bool_),
            np.zeros(nj),
            reg,
            1e-9,
            30,
            np.empty(nv),
        )
    one = np.ones(1, dtype=np.int64)
    solve_levels(
        *(np.zeros((2, nv)), np.zeros(2), np.ones(2), np.ones(2, dtype=np.int64), np.arange(2)),
        *(np.ones((2, nj), dtype=np.bool_), np.array([True, False]), 1e-6),
        *(np.arange(6, nv, dtype=np.int64), np.zeros(nj), np.ones(1), np.full(1, nj, dtype=np.int64)),
        *(2 * one, 3, J0, np.zeros(6), np.zeros((0, nv)), np.zeros(0), -np.ones(nj), np.ones(nj)),
        *(1e-9, 1e-6, 30, np.empty(nv)),
    )
    ones = np.ones(nj)
    _rate_bounds(np.zeros(nv + 1), -ones, ones, 0.002, ones, np.empty(nj), np.empty(nj))
    _warm = True


_warm_program = False


def warm_up_program() -> None:
    """Load `solve_program` (and `tasks.program._run` inside it) for the argument types `QPSolver` passes, once
    per process (`QPSolver` calls it at construction with the row programs on)."""
    global _warm_program
    if _warm_program or not AVAILABLE:
        return
    nv, nj = 8, 2
    ones = np.ones(nj)
    rows = scratch_args(nv)  # (no rows in A; b holds the selection task's values)
    lay, fp, _, w2 = pack_program(
        rows[0], rows[1], (0, 0, 0), np.zeros(0, dtype=np.int64), np.arange(6, nv, dtype=np.int64),
        np.full(1, nj, dtype=np.int64), (-ones, ones, 0.002, ones),
    )  # fmt: skip
    w2[:] = 1.0
    solve_program(lay, fp, *rows[2:11], np.zeros((0, nv)), np.zeros(nj), 1e-6, 1e-9, 30, np.empty(nv))
    _warm_program = True
