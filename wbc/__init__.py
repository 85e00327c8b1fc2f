"""wbc: human motion capture to dynamically stable humanoid motion."""

__version__ = "0.1.0"
