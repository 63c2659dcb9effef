from sb3_safe.safe_sac.policies import SAFETY_CRITICS, CnnPolicy, MlpPolicy, MultiInputPolicy, SafeSACPolicy, SafetyCritic
from sb3_safe.safe_sac.safe_sac import SafeSAC

__all__ = ["SAFETY_CRITICS", "CnnPolicy", "MlpPolicy", "MultiInputPolicy", "SafeSAC", "SafeSACPolicy", "SafetyCritic"]
