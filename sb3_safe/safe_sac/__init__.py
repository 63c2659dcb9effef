from sb3_safe.safe_sac.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, SafeSACPolicy
from sb3_safe.safe_sac.safe_sac import SafeSAC

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "SafeSAC", "SafeSACPolicy"]
