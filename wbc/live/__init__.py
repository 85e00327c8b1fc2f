"""Live operation: a live mocap stream → causal retargeting → the balance controller at a fixed rate → a robot.

    wbc sim-robot --robot g1 --port 9871                      # a MuJoCo robot process (real time, UDP)
    wbc live --robot g1 --source udp://127.0.0.1:9870 --robot-link udp://127.0.0.1:9871 --out runs/live
    wbc stream-replay recording.bvh --port 9870               # or a real skeleton tracker

Modules: `interface` (`RobotInterface`, `RobotState`, `Ticker`; how to write a backend for a real robot),
`protocol` (the binary UDP robot protocol), `inproc` (`InProcessRobot`), `udp_robot` (`UdpRobot`),
`sim_robot` (`SimRobotServer`), `loop` (`run_live`, `LiveConfig`, the mocap worker), `cli`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from wbc.live.interface import RobotInterface, RobotState, Ticker

__all__ = ["RobotInterface", "RobotState", "Ticker"]


def __getattr__(name: str) -> Any:
    # on first use: `wbc stream-replay` and the command line's parsers import this package without pinocchio
    if name in __all__:
        from wbc.live import interface

        return getattr(interface, name)
    raise AttributeError(f"module 'wbc.live' has no attribute {name!r}")
