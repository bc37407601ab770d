"""VecEnv wrappers named in the YAML files (``vec_env_wrapper:``) to build the paper's two settings.

RL Zoo (and :mod:`sb3_lapg.config`) makes ``n_envs`` sub-envs from one Gymnasium id with one set of ``env_kwargs``,
then applies the ``vec_env_wrapper`` chain. These two functions turn that VecEnv into the learners:

* :func:`learner_reward_scales` (parallel RL): learner m = sub-env m, its reward times c_m;
* :func:`agent_learners` (multi-agent RL): the Cooperative Navigation worlds become an agent-grouped VecEnv whose
  sub-envs are the agents (the learners), for ``policy: MultiAgentPolicy``.
"""

from __future__ import annotations

from collections.abc import Sequence

from stable_baselines3.common.vec_env import VecEnv

from sb3_lapg.envs import cooperative_navigation_v0
from sb3_lapg.wrappers.reward_scale import LearnerRewardScale

#: the world parameters copied from the Gymnasium sub-envs by :func:`agent_learners`
WORLD_ATTRIBUTES = ("N", "local_ratio", "max_cycles", "continuous_actions", "reward_coefs", "collision_penalty",
                    "spawn_low", "spawn_high")


def learner_reward_scales(venv: VecEnv, reward_scales: Sequence[float]) -> LearnerRewardScale:
    """:class:`~sb3_lapg.wrappers.LearnerRewardScale` with c_m = ``reward_scales[m]`` for sub-env (learner) m.

    A VecEnv with fewer sub-envs than scales (RL Zoo's evaluation env, one sub-env) gets the first ``num_envs``
    scales; more sub-envs than scales is an error.

    :param venv: the learners' VecEnv.
    :param reward_scales: c_m > 0, one per learner.
    """
    scales = list(reward_scales)
    if venv.num_envs > len(scales):
        raise ValueError(f"reward_scales has {len(scales)} entries but the VecEnv has {venv.num_envs} learners "
                         "(n_envs); give one scale per learner")
    return LearnerRewardScale(venv, scales[: venv.num_envs])


def agent_learners(venv: VecEnv) -> VecEnv:
    """Replace a VecEnv of B Cooperative Navigation worlds by the agent-grouped VecEnv over B worlds.

    The world parameters (``N``, ``reward_coefs``, ``max_cycles``, ...) are read from sub-env 0 (made from
    ``sb3_lapg/CooperativeNavigation-v0`` with the entry's ``env_kwargs``) and the base seed from the VecEnv's
    pending seeds, so copy c is seeded ``seed + c`` as ``make_vec_env`` seeds sub-env c. The given VecEnv is
    closed. The learners are then the N agents (``cooperative_navigation_v0.agent_vec_env``).

    :param venv: a VecEnv whose sub-envs are ``sb3_lapg/CooperativeNavigation-v0`` worlds (LAPG reward mode).
    """
    try:
        mode = venv.get_attr("reward_mode", [0])[0]
        world = {name: venv.get_attr(name, [0])[0] for name in WORLD_ATTRIBUTES}
    except AttributeError as error:
        raise ValueError("agent_learners needs sub-envs made from sb3_lapg/CooperativeNavigation-v0; "
                         f"{type(venv).__name__} has no {error}") from None
    for name in ("reward_coefs", "spawn_low", "spawn_high"):
        world[name] = [float(v) for v in world[name]]
    seeds = getattr(venv, "_seeds", None) or [None]
    n_copies = venv.num_envs
    venv.close()
    agents = cooperative_navigation_v0.agent_vec_env(n_copies=n_copies, reward=mode, **world)
    if seeds[0] is not None:
        agents.seed(int(seeds[0]))
    return agents


__all__ = ["agent_learners", "learner_reward_scales"]
