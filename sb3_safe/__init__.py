"""Stable-Baselines3 extension for safety-constrained, multi-task learning on a robot (Ha et al., CoRL 2020).

``SafeSAC`` and the multi-task learner arrive with the next issues; the package already installs so
that scripts and tests can depend on it.
"""

__version__ = "0.1.0"
