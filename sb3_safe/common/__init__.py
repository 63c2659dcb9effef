from sb3_safe.common.buffers import SafetyReplayBuffer, SafetyReplayBufferSamples
from sb3_safe.common.wrappers import SafetyPenaltyWrapper

__all__ = ["SafetyPenaltyWrapper", "SafetyReplayBuffer", "SafetyReplayBufferSamples"]
