"""Port of RL Zoo 2.9.2's tests/test_hyperparams_opt.py (MIT, see README.md): RL Zoo's ``-optimize`` through
``python -m sb3_lapg.zoo train ... -optimize``, with the shim's Optuna samplers of lapg and distpg."""

import os

import optuna
import pytest
from optuna.trial import TrialState

from tests.zoo_compat._zoo import ALGOS, _assert_eq, zoo

N_STEPS = 100
N_TRIALS = 2
N_JOBS = 1

ENV_IDS = ("CartPole-v1",)

experiments = {}

for algo in ALGOS:
    for env_id in ENV_IDS:
        experiments[f"{algo}-{env_id}"] = (algo, env_id)

# RL Zoo skips every combination but random/median for its slower algorithms; lapg/distpg trials are quick
@pytest.mark.parametrize("sampler", ["random", "tpe"])
@pytest.mark.parametrize("pruner", ["none", "halving", "median"])
@pytest.mark.parametrize("experiment", experiments.keys())
def test_optimize(tmp_path, sampler, pruner, experiment):
    algo, env_id = experiments[experiment]

    # n_envs:1 keeps a trial's iteration (n_steps from the sampler, up to 5000) short
    cmd = (
        f"-n {N_STEPS} --algo {algo} --env {env_id} --log-folder {tmp_path} "
        f"-params policy_kwargs:'dict(net_arch=[32])' n_envs:1 "
        f"--no-optim-plots --seed 14 --n-trials {N_TRIALS} --n-jobs {N_JOBS} "
        f"--sampler {sampler} --pruner {pruner} --n-evaluations 2 --n-startup-trials 1 -optimize"
    )
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)


@pytest.mark.parametrize("algo", ALGOS)
def test_optimize_log_path(tmp_path, algo):
    env_id = "CartPole-v1"
    sampler = "random"
    pruner = "median"
    optimization_log_path = str(tmp_path / "optim_logs")

    cmd = (
        f"-n {N_STEPS} --algo {algo} --env {env_id} --log-folder {tmp_path} "
        f"-params policy_kwargs:'dict(net_arch=[32])' n_envs:1 --study-name demo --storage {tmp_path}/demo.log "
        f"--no-optim-plots --seed 14 --n-trials {N_TRIALS} --n-jobs {N_JOBS} "
        f"--sampler {sampler} --pruner {pruner} --n-evaluations 2 --n-startup-trials 1 "
        f"--optimization-log-path {optimization_log_path} -optimize"
    )
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)

    print(optimization_log_path)
    assert os.path.isdir(optimization_log_path)
    # Log folder of the first trial
    assert os.path.isdir(os.path.join(optimization_log_path, "trial_1"))
    assert os.path.isfile(os.path.join(optimization_log_path, "trial_1", "evaluations.npz"))

    # RL Zoo's scripts/parse_study.py (reading the best trials) is a script of its repository, not of the sdist

    # Test training using tuned hyperparameters
    cmd = (
        f"-n {N_STEPS} --algo {algo} --env {env_id} --log-folder {tmp_path} "
        f"-params policy_kwargs:'dict(net_arch=[32])' n_envs:1 --storage {tmp_path}/demo.log "
        f"--study-name demo --trial-id 1"
    )
    return_code = zoo("train", cmd)
    _assert_eq(return_code, 0)


@pytest.mark.parametrize("algo", ALGOS)
def test_multiple_workers(tmp_path, algo):
    study_name = "test-study"
    storage = f"sqlite:///{tmp_path}/optuna.db"
    # n trials per worker
    n_trials = 2
    # max total trials
    max_trials = 3
    # 1st worker will do 2 trials
    # 2nd worker will do 1 trial
    # 3rd worker will do nothing
    n_workers = 3
    cmd = (
        f"-n 100 --algo {algo} --env Pendulum-v1 --log-folder {tmp_path} "
        "-params n_envs:1 --n-evaluations 1 "
        f"--no-optim-plots --seed 12 --n-trials {n_trials} --max-total-trials {max_trials} "
        f"--storage {storage} --study-name {study_name} --no-optim-plots  -optimize"
    )

    # Sequencial execution to avoid race conditions
    return_codes = [zoo("train", cmd) for _ in range(n_workers)]

    study = optuna.load_study(study_name=study_name, storage=storage)
    assert len(study.get_trials(states=(TrialState.COMPLETE, TrialState.PRUNED))) == max_trials

    assert return_codes == [0] * n_workers
