"""The one exceptions module. Every message says what was wrong, what was expected and the valid choices."""

from __future__ import annotations


class WbcError(Exception):
    """Base class of every error this library raises on purpose."""


class ConfigError(WbcError):
    """A robot config or controller config is invalid (bad value, missing key, unknown frame/joint)."""


class UnknownRobotError(ConfigError):
    """A robot name that no config in `robots/` defines."""


class ModelError(WbcError):
    """The robot model could not be built (missing URDF, unreadable mesh, inconsistent model)."""


class MocapFormatError(WbcError):
    """A motion-capture file or packet could not be parsed; the message names the file and line/frame."""


class RetargetError(WbcError):
    """Retargeting cannot proceed (unknown joint in a map, missing body part, non-finite data)."""


class StreamError(WbcError):
    """A live source or robot link failed (bind error, dead peer, sequence gap)."""


class SafetyError(WbcError):
    """A robot is not in a state to be commanded (a joint outside its limits, the base tilted)."""


class SolverError(WbcError):
    """A QP could not be built or solved (unknown backend, infeasible problem, non-finite output)."""


class LearningError(WbcError):
    """DMP fitting or PoWER learning got invalid input or a corrupt checkpoint."""
