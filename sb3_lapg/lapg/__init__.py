from sb3_lapg.lapg.lapg import LAPG
from sb3_lapg.lapg.policies import CnnPolicy, MlpPolicy, MultiAgentPolicy, MultiInputPolicy

__all__ = ["LAPG", "CnnPolicy", "MlpPolicy", "MultiAgentPolicy", "MultiInputPolicy"]
