"""VecEnv wrappers that make the sub-envs of a VecEnv into learners (numpy only, no SuperSuit)."""

from sb3_lapg.wrappers.agent_vec_env import AgentVecEnv
from sb3_lapg.wrappers.initial_state import InitialStateWrapper
from sb3_lapg.wrappers.learner_vec_env import make_learner_vec_env
from sb3_lapg.wrappers.reward_scale import LearnerRewardScale

__all__ = ["AgentVecEnv", "InitialStateWrapper", "LearnerRewardScale", "make_learner_vec_env"]
