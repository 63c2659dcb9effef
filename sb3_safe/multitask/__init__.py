from sb3_safe.multitask.multitask import MultiTaskSafeSAC

__all__ = ["MultiTaskSafeSAC"]
