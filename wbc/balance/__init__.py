"""Balance: the support polygon and λ (Eq. 16), the balance reference (Eqs. 3-7), the stabilizers of the
measured robot, the held soles that follow the measured ones, the support plan and the stepper.

Each part is given the data it needs (a polygon, what the robot measures, the plan) and returns targets the
closed loop (`wbc.closed_loop`) passes on; none reads a controller's internals.
"""

from wbc.balance.holds import SoleFollower
from wbc.balance.polygon import MeasuredPolygon, SupportPolygon, ZMPLead, blend_lambda, convex_hull
from wbc.balance.preview import SupportPreview, ZMPPreview
from wbc.balance.reference import BalanceConfig, BalanceReference, zmp_from_model
from wbc.balance.stabilizers import (
    AnkleDamping,
    CoGStabilizer,
    ServoDeflection,
    StabilizerConfig,
    sole_cop,
)
from wbc.balance.stepper import Stepper, SteppingConfig
from wbc.balance.support import PHASES, plan_support, runs_bounds

__all__ = [
    "PHASES",
    "AnkleDamping",
    "BalanceConfig",
    "BalanceReference",
    "CoGStabilizer",
    "MeasuredPolygon",
    "ServoDeflection",
    "SoleFollower",
    "StabilizerConfig",
    "Stepper",
    "SteppingConfig",
    "SupportPolygon",
    "SupportPreview",
    "ZMPLead",
    "ZMPPreview",
    "blend_lambda",
    "convex_hull",
    "plan_support",
    "runs_bounds",
    "sole_cop",
    "zmp_from_model",
]
