"""Motion refinement by learning (paper Section IV): DMPs (Eqs. 20-23), PoWER and the reward of Eqs. 24-26.

``learn``, ``play``, ``Rollout`` and friends (which need MuJoCo) are imported lazily on first use, so
``import wbc.learning`` stays light (numpy only).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from wbc.learning.dmp import DMP, basis_centers, basis_widths, fit_dmp
from wbc.learning.power import PoWER, auto_scales, delta_kin, delta_zmp, per_dof_sigma, reward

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
    "fit_dmp",
    "learn",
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
