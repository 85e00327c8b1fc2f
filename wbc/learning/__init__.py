"""Motion refinement by learning (paper Section IV): DMPs (Eqs. 20-23), PoWER and the reward of Eqs. 24-26.

A long run is encoded as a chain of short primitives, :class:`DMPSequence` (each exactly Eqs. 20-23 with M
basis functions); :func:`load_dmp` reads either kind.

``learn``, ``play``, ``Rollout`` and friends (which need MuJoCo) are imported lazily on first use, so
``import wbc.learning`` stays light (numpy only).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from wbc.learning.dmp import DMP, basis_centers, basis_widths, fit_dmp
from wbc.learning.power import PoWER, auto_scales, delta_kin, delta_zmp, per_dof_sigma, reward
from wbc.learning.sequence import DMPSequence, dmp_from_dict, load_dmp

if TYPE_CHECKING:
    from wbc.learning.learn import LearningInterrupted, learn, play
    from wbc.learning.rollout import Rollout, RolloutResult, RolloutSpec, load_run

_LAZY = {
    "learn": "wbc.learning.learn",
    "play": "wbc.learning.learn",
    "LearningInterrupted": "wbc.learning.learn",
    "Rollout": "wbc.learning.rollout",
    "RolloutResult": "wbc.learning.rollout",
    "RolloutSpec": "wbc.learning.rollout",
    "load_run": "wbc.learning.rollout",
}

__all__ = [
    "DMP",
    "DMPSequence",
    "LearningInterrupted",
    "PoWER",
    "Rollout",
    "RolloutResult",
    "RolloutSpec",
    "auto_scales",
    "basis_centers",
    "basis_widths",
    "delta_kin",
    "delta_zmp",
    "dmp_from_dict",
    "fit_dmp",
    "learn",
    "load_dmp",
    "load_run",
    "per_dof_sigma",
    "play",
    "reward",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'wbc.learning' has no attribute {name!r}")
