"""The names and defaults the command line offers, in a module that imports nothing heavy.

`wbc` builds every sub-command's parser from these, so that a command starts without importing the
controllers, pinocchio or MuJoCo it does not use (`wbc stream-replay` on a mocap computer, `wbc --help`).
The modules they belong to re-export them.
"""

from __future__ import annotations

#: `wbc.closed_loop`: the controllers of a closed loop.
CONTROLLERS = ("qp", "qp-strict", "analytic", "analytic-eq19", "direct")
#: `wbc.mocap.retarget`: the retargeter's joint-angle filters.
FILTERS: tuple[str, ...] = ("one_euro", "lowpass", "none")
#: `wbc.learning.learn`: where rollouts run, and the exploration scales.
BACKENDS = ("process", "serial", "ray")
SCALES = ("initial", "paper")
#: Default exploration: joint-space std as a fraction of each joint's range (before the CoG shrinking).
DEFAULT_SIGMA = 0.005
#: How the initial DMP's weights are fitted (:meth:`wbc.learning.dmp.DMP.fit`): least squares on the
#: integrated output.
DEFAULT_REGRESSION = "trajectory"
#: `wbc.learning.dmp`: the DMP weight regressions.
REGRESSION_CHOICES = ("lwr", "ls", "trajectory")
