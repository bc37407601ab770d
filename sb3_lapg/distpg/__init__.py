from sb3_lapg.distpg.distpg import DistPG
from sb3_lapg.distpg.policies import CnnPolicy, MlpPolicy, MultiAgentPolicy, MultiInputPolicy

__all__ = ["DistPG", "CnnPolicy", "MlpPolicy", "MultiAgentPolicy", "MultiInputPolicy"]
