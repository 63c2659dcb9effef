from sb3_safe.multitask.multitask import MultiTaskSafeSAC
from sb3_safe.multitask.policies import TaskPolicies

__all__ = ["MultiTaskSafeSAC", "TaskPolicies"]
