"""Stable-Baselines3 extension for safety-constrained learning on a robot (Ha et al., CoRL 2020).

- :class:`SafeSAC`: SAC with a safety critic and a Lagrange multiplier learned by dual gradient descent;
  ``learning="async"`` trains it in a learner process while the robot acts (:class:`AsyncLearningMixin`).
- :class:`SafetyReplayBuffer`: SB3's replay buffer with the safety signal of every transition.
- :class:`SafetyPenaltyWrapper`: the fixed-penalty reward ``r + w f_s`` for the stock SB3 baselines.
- :class:`MultiTaskSafeSAC`: one SafeSAC per task on one robot, following the env's scheduler.
- :class:`TaskPolicies`: a multi-task learner's task policies alone, small enough to ship, safe to load.
- :class:`HumanEffortCallback`: falls, stand-ups, manual resets and reset time, per task, to SB3's logger and CSV.
"""

from sb3_safe.common.async_learning import AsyncLearningMixin, AsyncOptions, LearnerBehindWarning, LearnerError
from sb3_safe.common.buffers import SafetyReplayBuffer
from sb3_safe.common.callbacks import HumanEffortCallback
from sb3_safe.common.wrappers import SafetyPenaltyWrapper
from sb3_safe.multitask import MultiTaskSafeSAC, TaskPolicies
from sb3_safe.safe_sac import SafeSAC

__version__ = "0.1.0"
__all__ = [
    "AsyncLearningMixin",
    "AsyncOptions",
    "HumanEffortCallback",
    "LearnerBehindWarning",
    "LearnerError",
    "MultiTaskSafeSAC",
    "SafeSAC",
    "SafetyPenaltyWrapper",
    "SafetyReplayBuffer",
    "TaskPolicies",
]
