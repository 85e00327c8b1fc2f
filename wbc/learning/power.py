"""PoWER (Kober & Peters 2009) over a flat parameter vector, and the reward of Eqs. (24)-(26).

Episodic PoWER with per-parameter Gaussian exploration ``eps ~ N(0, diag(sigma**2))`` and importance
sampling over the ``n_best`` best rollouts seen so far (across all iterations)::

    theta <- theta + sum_k R_k (theta_k - theta) / sum_k R_k

i.e. ``theta`` becomes the return-weighted mean of the best ``(theta_k, R_k)`` pairs (Kober & Peters 2009,
episodic PoWER with importance sampling; ``theta_k - theta`` is the exploration relative to the current
mean, as in the authors' reference code). Returns must be
positive (Eq. 24's reward lies in ``(0, 1]``). Rollouts that were discarded (robot fell / ZMP left the
support polygon) are passed with ``valid_mask = False``: they never enter the importance sampler and are
counted in :attr:`PoWER.n_discarded`.

For a DMP the parameter vector is ``dmp.theta()`` (``weights.ravel()``, DoF-major); a per-DoF exploration
noise (paper, Section IV) becomes a per-parameter vector with :func:`per_dof_sigma`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from wbc.errors import LearningError

__all__ = ["PoWER", "auto_scales", "delta_kin", "delta_zmp", "per_dof_sigma", "reward"]

_STATE_FORMAT = "wbc.learning.PoWER"
_STATE_VERSION = 1


def _array(name: str, value: Any, ndim: int | None = None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise LearningError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if ndim is not None and arr.ndim != ndim:
        raise LearningError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise LearningError(f"{name} contains non-finite values (NaN/inf); all values must be finite")
    return arr


def _scalar(name: str, value: Any, lo: float, hi: float = math.inf, lo_open: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise LearningError(f"{name} must be a number, got {value!r}") from exc
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        if math.isinf(hi):
            rng = f"{'>' if lo_open else '>='} {lo:g}"
        else:
            rng = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise LearningError(f"{name} must be finite and {rng}, got {v}")
    return v


def per_dof_sigma(sigma_dof: Any, n_basis: int) -> np.ndarray:
    """Expand a per-DoF exploration std ``sigma_dof`` (D,) to the DMP parameter layout (D*M,), same units."""
    s = _array("sigma_dof", sigma_dof, 1)
    if isinstance(n_basis, bool) or not isinstance(n_basis, int | np.integer) or n_basis < 1:
        raise LearningError(f"n_basis must be a positive integer, got {n_basis!r}")
    return np.repeat(s, int(n_basis))


class PoWER:
    """Episodic PoWER with an ask/tell interface (Kober & Peters 2009).

    ``theta0`` (P,) initial parameters; ``sigma`` exploration std, scalar or (P,) (same units as theta);
    ``n_best`` number of best rollouts kept for importance sampling; ``rng`` a ``numpy.random.Generator``
    (the only source of randomness; an int seed is accepted and turned into ``default_rng(seed)``).
    ``sigma_decay`` in (0, 1] multiplies ``sigma`` after every :meth:`tell`, floored at ``sigma_min``.
    """

    def __init__(
        self,
        theta0: Any,
        sigma: Any,
        n_best: int = 10,
        rng: np.random.Generator | int | None = None,
        *,
        sigma_decay: float = 1.0,
        sigma_min: float = 0.0,
    ) -> None:
        self.theta = _array("theta0", theta0, 1).copy()
        if self.theta.size == 0:
            raise LearningError("theta0 must have at least one parameter, got an empty array")
        p = self.theta.size
        sig = _array("sigma", sigma)
        if sig.ndim == 0:
            sig = np.full(p, float(sig))
        if sig.shape != (p,):
            raise LearningError(f"sigma has shape {sig.shape}, expected a scalar or shape ({p},) like theta0")
        if np.any(sig < 0.0):
            raise LearningError("sigma (exploration std) must be >= 0 for every parameter")
        self.sigma = sig.copy()
        if isinstance(n_best, bool) or not isinstance(n_best, int | np.integer) or n_best < 1:
            raise LearningError(f"n_best must be an integer >= 1, got {n_best!r}")
        self.n_best = int(n_best)
        if isinstance(rng, np.random.Generator):
            self.rng = rng
        elif isinstance(rng, int | np.integer) and not isinstance(rng, bool):
            self.rng = np.random.default_rng(int(rng))
        else:
            raise LearningError(
                f"rng must be a numpy.random.Generator (or an int seed), got {type(rng).__name__}; "
                "pass e.g. numpy.random.default_rng(0) so runs are reproducible"
            )
        self.sigma_decay = _scalar("sigma_decay", sigma_decay, 0.0, 1.0, lo_open=True)
        self.sigma_min = _scalar("sigma_min", sigma_min, 0.0)
        self.iteration = 0
        self.n_evaluated = 0
        self.n_discarded = 0
        self._seq = 0  # insertion counter: stable tie-breaking of equal returns
        self.best_thetas = np.empty((0, p))
        self.best_returns = np.empty(0)
        self._best_seq = np.empty(0, dtype=np.int64)
        #: per :meth:`tell`: mean valid return (NaN if none), best valid return, #valid, #discarded
        self.history: dict[str, list[float]] = {
            "mean_return": [],
            "max_return": [],
            "n_valid": [],
            "n_discarded": [],
        }

    @property
    def n_params(self) -> int:
        """Number of parameters P."""
        return int(self.theta.size)

    def ask(self, n: int) -> np.ndarray:
        """Draw ``n`` candidates ``theta + eps``, ``eps ~ N(0, diag(sigma**2))``; shape (n, P)."""
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise LearningError(f"n (number of rollouts) must be an integer >= 1, got {n!r}")
        eps = self.rng.standard_normal((int(n), self.n_params)) * self.sigma
        return self.theta[None, :] + eps

    def tell(self, candidates: Any, returns: Any, valid_mask: Any = None) -> dict[str, float]:
        """Report rollout returns and update ``theta`` (importance-sampled PoWER step).

        ``candidates`` (n, P) as evaluated; ``returns`` (n,) positive returns (entries of invalid rollouts
        are ignored and may be NaN); ``valid_mask`` (n,) bool, False = discarded rollout (default all True).
        Returns a summary dict of this iteration.
        """
        cand = np.array(candidates, dtype=float)
        if cand.ndim == 1 and cand.size == self.n_params:
            cand = cand[None, :]
        if cand.ndim != 2 or cand.shape[1] != self.n_params:
            raise LearningError(f"candidates has shape {cand.shape}, expected (n, {self.n_params})")
        n = cand.shape[0]
        ret = np.array(returns, dtype=float).reshape(-1)
        if ret.shape != (n,):
            raise LearningError(f"returns has shape {np.shape(returns)}, expected ({n},), one per candidate")
        if valid_mask is None:
            valid = np.ones(n, dtype=bool)
        else:
            vm = np.asarray(valid_mask)
            if vm.shape != (n,) or vm.dtype != bool:
                raise LearningError(
                    f"valid_mask must be a bool array of shape ({n},), got dtype {vm.dtype} shape {vm.shape}"
                )
            valid = vm.copy()
        if not np.all(np.isfinite(cand[valid])):
            raise LearningError("candidates of valid rollouts contain non-finite values; all must be finite")
        rv = ret[valid]
        if not np.all(np.isfinite(rv)) or np.any(rv <= 0.0):
            raise LearningError(
                "returns of valid rollouts must be finite and > 0 (PoWER weights by the return, e.g. the "
                "reward of Eq. 24 in (0, 1]); mark failed rollouts with valid_mask=False instead"
            )
        n_valid = int(valid.sum())
        n_bad = n - n_valid
        self.n_evaluated += n
        self.n_discarded += n_bad

        if n_valid:
            seq = self._seq + np.arange(n_valid, dtype=np.int64)
            self._seq += n_valid
            thetas = np.concatenate([self.best_thetas, cand[valid]], axis=0)
            rets = np.concatenate([self.best_returns, rv])
            seqs = np.concatenate([self._best_seq, seq])
            order = np.lexsort((seqs, -rets))[: self.n_best]  # highest return first, older first on ties
            self.best_thetas, self.best_returns, self._best_seq = thetas[order], rets[order], seqs[order]
        if n_valid:  # no new valid rollout -> the best set, hence theta, is unchanged
            w = self.best_returns
            self.theta = self.theta + (w @ (self.best_thetas - self.theta[None, :])) / w.sum()
        self.sigma = np.maximum(self.sigma * self.sigma_decay, self.sigma_min)
        self.iteration += 1
        info = {
            "iteration": float(self.iteration),
            "mean_return": float(rv.mean()) if n_valid else math.nan,
            "max_return": float(rv.max()) if n_valid else math.nan,
            "n_valid": float(n_valid),
            "n_discarded": float(n_bad),
        }
        for k in self.history:
            self.history[k].append(info[k])
        return info

    @property
    def best_return(self) -> float:
        """Highest return seen so far (NaN before the first valid rollout)."""
        return float(self.best_returns[0]) if self.best_returns.size else math.nan

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-identically, including ``rng.bit_generator.state``."""
        return {
            "format": _STATE_FORMAT,
            "version": _STATE_VERSION,
            "theta": self.theta.copy(),
            "sigma": self.sigma.copy(),
            "n_best": self.n_best,
            "sigma_decay": self.sigma_decay,
            "sigma_min": self.sigma_min,
            "iteration": self.iteration,
            "n_evaluated": self.n_evaluated,
            "n_discarded": self.n_discarded,
            "seq": self._seq,
            "best_thetas": self.best_thetas.copy(),
            "best_returns": self.best_returns.copy(),
            "best_seq": self._best_seq.copy(),
            "history": {k: list(v) for k, v in self.history.items()},
            "rng_state": _copy_state(self.rng.bit_generator.state),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` (also one read back from JSON); the RNG must be the same type."""
        if not isinstance(state, dict) or state.get("format") != _STATE_FORMAT:
            raise LearningError(f"not a PoWER checkpoint: expected a dict with format {_STATE_FORMAT!r}")
        if state.get("version") != _STATE_VERSION:
            raise LearningError(
                f"unsupported PoWER checkpoint version {state.get('version')!r}; supported: {_STATE_VERSION}"
            )
        required = (
            "theta sigma n_best sigma_decay sigma_min iteration n_evaluated n_discarded seq best_thetas "
            "best_returns best_seq history rng_state"
        ).split()
        missing = [k for k in required if k not in state]
        if missing:
            raise LearningError(f"corrupt PoWER checkpoint: missing key(s) {missing}")
        theta = _array("checkpoint theta", state["theta"], 1)
        p = theta.size
        if p == 0:
            raise LearningError("corrupt PoWER checkpoint: theta is empty")
        sigma = _array("checkpoint sigma", state["sigma"], 1)
        best_thetas = _array("checkpoint best_thetas", state["best_thetas"]).reshape(-1, p)
        best_returns = _array("checkpoint best_returns", state["best_returns"]).reshape(-1)
        best_seq = np.asarray(state["best_seq"], dtype=np.int64).reshape(-1)
        if (
            sigma.shape != (p,)
            or best_thetas.shape[0] != best_returns.size
            or best_seq.size != best_returns.size
            or best_returns.size > int(state["n_best"])
        ):
            raise LearningError("corrupt PoWER checkpoint: inconsistent array shapes")
        rng_state = state["rng_state"]
        name = type(self.rng.bit_generator).__name__
        if not isinstance(rng_state, dict) or rng_state.get("bit_generator") != name:
            raise LearningError(
                f"checkpoint RNG is {rng_state.get('bit_generator') if isinstance(rng_state, dict) else None!r}"
                f" but this optimiser's rng uses {name}; construct it with the same bit generator"
            )
        try:
            self.rng.bit_generator.state = _copy_state(rng_state)
        except (TypeError, ValueError, KeyError) as exc:
            raise LearningError(f"corrupt PoWER checkpoint: invalid rng_state ({exc})") from exc
        self.theta = theta.copy()
        self.sigma = sigma.copy()
        self.n_best = int(state["n_best"])
        self.sigma_decay = float(state["sigma_decay"])
        self.sigma_min = float(state["sigma_min"])
        self.iteration = int(state["iteration"])
        self.n_evaluated = int(state["n_evaluated"])
        self.n_discarded = int(state["n_discarded"])
        self._seq = int(state["seq"])
        self.best_thetas, self.best_returns, self._best_seq = (
            best_thetas.copy(),
            best_returns.copy(),
            best_seq,
        )
        self.history = {k: [float(x) for x in v] for k, v in state["history"].items()}

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> PoWER:
        """New optimiser from a checkpoint, with a fresh Generator of the checkpoint's bit-generator type."""
        rng_state = state.get("rng_state") if isinstance(state, dict) else None
        name = rng_state.get("bit_generator") if isinstance(rng_state, dict) else None
        if name not in ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64"):
            raise LearningError(
                f"corrupt PoWER checkpoint: unknown bit generator {name!r}; valid choices: PCG64, PCG64DXSM, "
                "MT19937, Philox, SFC64"
            )
        try:
            theta = state["theta"]
            sigma = state["sigma"]
        except KeyError as exc:
            raise LearningError(f"corrupt PoWER checkpoint: missing key {exc}") from exc
        obj = cls(theta, sigma, int(state.get("n_best", 1)), np.random.Generator(getattr(np.random, name)()))
        obj.load_state_dict(state)
        return obj

    def save(self, path: str | Path) -> Path:
        """Write :meth:`state_dict` as JSON (floats and the RNG state round-trip exactly)."""
        p = Path(path)
        st = self.state_dict()
        p.write_text(json.dumps(_to_json(st)))
        return p

    @classmethod
    def load(cls, path: str | Path) -> PoWER:
        """Read a checkpoint written by :meth:`save`."""
        p = Path(path)
        try:
            state = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise LearningError(f"could not read PoWER checkpoint {p}: {exc}") from exc
        return cls.from_state_dict(state)


def _to_json(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _to_json(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _copy_state(state: Any) -> Any:
    if isinstance(state, dict):
        return {k: _copy_state(v) for k, v in state.items()}
    if isinstance(state, np.ndarray):
        return state.copy()
    return state


# ---------------------------------------------------------------------- reward, Eqs. (24)-(26)
def reward(delta_zmp: Any, delta_kin: Any, gamma: float, a: float, b: float) -> Any:
    """Eq. (24): ``r = gamma / (1 + a*Delta_ZMP) + (1 - gamma) / (1 + b*Delta_KIN)``, in (0, 1].

    ``delta_zmp`` in m² (Eq. 25), ``delta_kin`` in rad² (Eq. 26), both >= 0 (scalars or broadcastable
    arrays); ``gamma`` in [0, 1] weights stability against fidelity; ``a`` > 0 in 1/m², ``b`` > 0 in 1/rad²
    (see :func:`auto_scales`). Equals 1 when both errors are 0 and decreases in each error.
    """
    dz = _array("delta_zmp", delta_zmp)
    dk = _array("delta_kin", delta_kin)
    if np.any(dz < 0.0) or np.any(dk < 0.0):
        raise LearningError("delta_zmp and delta_kin are mean squared errors and must be >= 0")
    g = _scalar("gamma", gamma, 0.0, 1.0)
    a = _scalar("a", a, 0.0, lo_open=True)
    b = _scalar("b", b, 0.0, lo_open=True)
    r = g / (1.0 + a * dz) + (1.0 - g) / (1.0 + b * dk)
    return float(r) if np.ndim(r) == 0 else r


def delta_zmp(x_zmp: Any, x_p: Any) -> float:
    """Eq. (25): mean over the n1 samples of ``||x_ZMP(t_1i) - x_P||²`` in m².

    ``x_zmp`` (n1, k) ZMP positions in m (k = 2 or 3); ``x_p`` (k,) fixed support-polygon centre or (n1, k)
    when it is re-computed at every control step.
    """
    z = _array("x_zmp", x_zmp, 2)
    c = _array("x_p", x_p)
    if z.shape[0] == 0:
        raise LearningError("x_zmp has no samples; expected shape (n1, k) with n1 >= 1")
    if c.shape not in ((z.shape[1],), z.shape):
        raise LearningError(f"x_p has shape {c.shape}, expected ({z.shape[1]},) or {z.shape} to match x_zmp")
    return float(np.mean(np.sum((z - c) ** 2, axis=1)))


def delta_kin(q: Any, q_kin: Any) -> float:
    """Eq. (26): mean over the n2 mocap samples of ``||q(t_2i) - q_KIN(t_2i)||²`` in rad².

    ``q`` (n2, N) robot joint angles (DMP output sampled at the mocap times t_2i), ``q_kin`` (n2, N) human
    joint angles estimated by the mocap system, both in rad.
    """
    qa = _array("q", q, 2)
    qk = _array("q_kin", q_kin, 2)
    if qa.shape != qk.shape:
        raise LearningError(
            f"shape mismatch: q has shape {qa.shape} but q_kin has {qk.shape}; expected equal"
        )
    if qa.shape[0] == 0:
        raise LearningError("q has no samples; expected shape (n2, N) with n2 >= 1")
    return float(np.mean(np.sum((qa - qk) ** 2, axis=1)))


def auto_scales(q_min: Any, q_max: Any, d_center: float, s: float = 1.0) -> tuple[float, float]:
    """Scales (a, b) of Eq. (24) so that ``a*Delta_ZMP`` and ``b*Delta_KIN`` are in the same range.

    Returns ``a = s / d(x_P)**2`` (1/m², multiplies Delta_ZMP) and ``b = s / ||q_max - q_min||**2``
    (1/rad², multiplies Delta_KIN). NOTE: the text below Eq. (26) writes a and b the other way round, which
    contradicts Eq. (24) (a goes with Delta_ZMP, b with Delta_KIN); we follow Eq. (24). ``q_min``/``q_max``
    (N,) joint limits in rad (finite, not all equal), ``d_center`` = distance (m) from the support-polygon
    centre to its boundary, ``s`` > 0 the common desired scale.
    """
    lo = _array("q_min", q_min, 1)
    hi = _array("q_max", q_max, 1)
    if lo.shape != hi.shape:
        raise LearningError(f"shape mismatch: q_min has shape {lo.shape} but q_max has {hi.shape}")
    if np.any(hi < lo):
        raise LearningError("joint limits must satisfy q_max >= q_min for every joint")
    span2 = float(np.sum((hi - lo) ** 2))
    if span2 <= 0.0:
        raise LearningError("||q_max - q_min|| must be > 0 (all joint ranges are zero)")
    d = _scalar("d_center", d_center, 0.0, lo_open=True)
    s = _scalar("s", s, 0.0, lo_open=True)
    return s / d**2, s / span2
