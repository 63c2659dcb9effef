"""Stable-Baselines3 extension for safety-constrained learning on a robot (Ha et al., CoRL 2020).

- :class:`SafeSAC`: SAC with a safety critic and a Lagrange multiplier learned by dual gradient descent.
- :class:`SafetyReplayBuffer`: SB3's replay buffer with the safety signal of every transition.
- :class:`SafetyPenaltyWrapper`: the fixed-penalty reward ``r + w f_s`` for the stock SB3 baselines.

The multi-task learner (one SafeSAC per task) arrives with the next release.
"""

from sb3_safe.common.buffers import SafetyReplayBuffer
from sb3_safe.common.wrappers import SafetyPenaltyWrapper
from sb3_safe.safe_sac import SafeSAC

__version__ = "0.1.0"
__all__ = ["SafeSAC", "SafetyPenaltyWrapper", "SafetyReplayBuffer"]
