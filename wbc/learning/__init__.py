"""Motion refinement by learning (paper Section IV): DMPs (Eqs. 20-23), PoWER and the reward of Eqs. 24-26."""

from wbc.learning.dmp import DMP, basis_centers, basis_widths, fit_dmp
from wbc.learning.power import PoWER, auto_scales, delta_kin, delta_zmp, per_dof_sigma, reward

__all__ = [
    "DMP",
    "PoWER",
    "auto_scales",
    "basis_centers",
    "basis_widths",
    "delta_kin",
    "delta_zmp",
    "fit_dmp",
    "per_dof_sigma",
    "reward",
]
