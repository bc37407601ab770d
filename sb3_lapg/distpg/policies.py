"""Policy aliases of DistPG: the same as LAPG's."""

from sb3_lapg.lapg.policies import CnnPolicy, MlpPolicy, MultiAgentPolicy, MultiInputPolicy

__all__ = ["CnnPolicy", "MlpPolicy", "MultiAgentPolicy", "MultiInputPolicy"]
