"""Why a ported SB3 test is skipped or changed: each reason names the documented difference, by its row in the
compatibility table of docs/api.md ("SB3 compatibility")."""

_TABLE = "docs/api.md, SB3 compatibility"

GSDE = (f"gSDE (use_sde=True) is not supported by LAPG/DistPG: the estimators need a state-independent "
        f"distribution ({_TABLE}: gSDE)")
CLIP_RANGE = f"clip_range is PPO's; LAPG/DistPG have no clipped objective ({_TABLE}: PPO/A2C-only options)"
N_ENVS = (f"LAPG/DistPG's learners are the sub-envs: learn() on an env with another number of sub-envs is refused "
          f"({_TABLE}: set_env / load with another number of envs)")
ENV_ID_ENVS = (f"given an env id, LAPG/DistPG make 5 sub-envs (learners), not 1 ({_TABLE}: env id)")
PPO_A2C_OPTIONS = (f"the test is about PPO's mini-batches / advantage normalisation, options LAPG/DistPG do not have "
                   f"({_TABLE}: PPO/A2C-only options)")
RUNNING_NORMALIZATION = (f"VecNormalize(training=True) is refused by LAPG/DistPG: its running statistics change the "
                         f"losses between iterations; a VecNormalize with training=False is accepted "
                         f"({_TABLE}: VecNormalize)")
