"""Optuna samplers of LAPG/DistPG hyper-parameters for RL Zoo's ``-optimize`` (``python -m sb3_lapg.zoo optimize``).

Registered into ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` (what a trial samples) and
``HYPERPARAMS_CONVERTER`` (turns a stored trial's parameters back into hyper-parameters, for ``--trial-id``).

Searched (Optuna parameter names):

* ``learning_rate``: the stepsize α, log-uniform in [1e-4, 3e-2];
* ``n_steps``: N·T steps per learner per iteration, one of :data:`N_STEPS` (multiples of the common time limits
  20, 100, 200 and 500, so that N = ``n_steps`` / T whole episodes fit);
* ``baseline``: ``"none"``, ``"leave_one_out"`` or ``"critic"`` (the local critics, the package default);
* LAPG only: ``D`` (1 to 20) and ``xi_times_D`` = ξ·D, log-uniform in [0.1, 10] (the paper's ξ = 1/D is 1), so
  ``xi`` = ``xi_times_D`` / D.

The estimator, γ, the network and the learners stay as the YAML entry sets them.
"""

from __future__ import annotations

from typing import Any

from sb3_lapg.common.env_info import BASELINES

#: the ``n_steps`` values a trial chooses from
N_STEPS = (100, 200, 500, 1000, 2000, 5000)
LEARNING_RATE = (1e-4, 3e-2)
D_RANGE = (1, 20)
XI_TIMES_D = (0.1, 10.0)


def convert_distpg_params(params: dict[str, Any]) -> dict[str, Any]:
    """DistPG hyper-parameters from a trial's parameters."""
    baseline = params["baseline"]  # a study stored before the critic was searched holds True / False
    return {"learning_rate": float(params["learning_rate"]), "n_steps": int(params["n_steps"]),
            "baseline": bool(baseline) if isinstance(baseline, bool) else str(baseline)}


def convert_lapg_params(params: dict[str, Any]) -> dict[str, Any]:
    """LAPG hyper-parameters from a trial's parameters (``xi`` = ``xi_times_D`` / ``D``)."""
    hyperparams = convert_distpg_params(params)
    hyperparams["D"] = int(params["D"])
    hyperparams["xi"] = float(params["xi_times_D"]) / hyperparams["D"]
    return hyperparams


def _sample_common(trial: Any) -> dict[str, Any]:
    return {"learning_rate": trial.suggest_float("learning_rate", *LEARNING_RATE, log=True),
            "n_steps": trial.suggest_categorical("n_steps", list(N_STEPS)),
            "baseline": trial.suggest_categorical("baseline", list(BASELINES))}


def sample_distpg_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """RL Zoo sampler signature; returns DistPG keyword arguments."""
    return convert_distpg_params(_sample_common(trial))


def sample_lapg_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """RL Zoo sampler signature; returns LAPG keyword arguments."""
    params = _sample_common(trial)
    params["D"] = trial.suggest_int("D", *D_RANGE)
    params["xi_times_D"] = trial.suggest_float("xi_times_D", *XI_TIMES_D, log=True)
    hyperparams = convert_lapg_params(params)
    trial.set_user_attr("xi", hyperparams["xi"])
    return hyperparams


SAMPLERS = {"lapg": sample_lapg_params, "distpg": sample_distpg_params}
CONVERTERS = {"lapg": convert_lapg_params, "distpg": convert_distpg_params}


def register_samplers() -> None:
    """Add the samplers and converters to RL Zoo's tables (idempotent)."""
    from rl_zoo3 import hyperparams_opt

    hyperparams_opt.HYPERPARAMS_SAMPLER.update(SAMPLERS)
    hyperparams_opt.HYPERPARAMS_CONVERTER.update(CONVERTERS)


__all__ = ["CONVERTERS", "SAMPLERS", "convert_distpg_params", "convert_lapg_params", "register_samplers",
           "sample_distpg_params", "sample_lapg_params"]
