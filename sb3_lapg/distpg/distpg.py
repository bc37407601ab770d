"""Distributed policy gradient (Algorithm 1 of the paper): every learner uploads at every iteration."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_lapg.common.base_class import AggregatedPolicyGradient, rule_hyperparameter
from sb3_lapg.common.estimators import Estimator
from sb3_lapg.common.rules import AlwaysUpload


class DistPG(AggregatedPolicyGradient):
    """Plain distributed policy gradient, the baseline of the LAPG paper (Algorithm 1, eq. (10)).

    Paper: https://arxiv.org/abs/1812.03239 (T. Chen, K. Zhang, G. B. Giannakis, T. Başar, "Communication-Efficient
    Policy Gradient Methods for Distributed Reinforcement Learning", IEEE Transactions on Control of Network Systems,
    2021).

    At iteration k the controller broadcasts θ^k, every learner m computes and uploads its mini-batch gradient
    ∇̂_m = ∇̂_{N,T} L_m(θ^k) (eq. (9)), and θ^{k+1} = θ^k − α Σ_m ∇̂_m. It is :class:`~sb3_lapg.LAPG` with a rule
    that always uploads, so both share every other piece of machinery.

    Paper symbols ↔ arguments: M = number of learners; α = ``learning_rate``; N·T = ``n_steps``; γ = ``gamma``.

    :param policy: the policy model (``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``,
        ``"MultiAgentPolicy"``, or a class)
    :param env: the environment: a VecEnv whose sub-envs are the learners, or a registered env id (then ``n_envs``
        copies are made with ``make_vec_env``)
    :param learning_rate: the stepsize α (a float or a schedule of the remaining progress). The default 3e-3 is
        chosen for the default Adam optimizer (docs/benchmarks.md); with SGD a stepsize only has meaning relative to
        the reward scale (the paper's 0.01 with rewards × 0.3 is the same run as 0.003)
    :param n_steps: about this many steps per learner per iteration, in whole episodes (see :class:`~sb3_lapg.LAPG`)
    :param gamma: the discount factor γ of the losses
    :param estimator: ``"gpomdp"`` (G(PO)MDP, eq. (9)) or ``"reinforce"``
    :param baseline: ``False``, ``True``/``"leave_one_out"`` or ``"critic"`` (see :class:`~sb3_lapg.LAPG`)
    :param critic_kwargs: the local critics' settings (see :class:`~sb3_lapg.LAPG`)
    :param upload_codec: how an upload is encoded: ``"none"`` (default, float32), ``"fp16"``, ``"int8"`` or
        ``"int4"`` (see :class:`~sb3_lapg.LAPG`)
    :param codec_rounding: ``"stochastic"`` (default) or ``"deterministic"`` (see :class:`~sb3_lapg.LAPG`)
    :param error_feedback: whether each upload carries the earlier quantisation errors (default ``True``)
    :param setting: ``"auto"``, ``"parallel"`` or ``"multi_agent"`` (see :class:`~sb3_lapg.LAPG`)
    :param n_envs: number of learners M when ``env`` is an env id (default 5)
    :param n_episodes: ``"auto"`` (default), N or ``None``: whole episodes per sub-env and iteration (see
        :class:`~sb3_lapg.LAPG`)
    :param max_grad_norm: the aggregate step direction is rescaled to this norm when longer (default ``inf``: none;
        see :class:`~sb3_lapg.LAPG`)
    :param ent_coef: c ≥ 0, the entropy bonus of every learner's loss, L_m − c·H_m (default 0: none; see
        :class:`~sb3_lapg.LAPG`)
    :param stats_window_size: window size for the rollout logging (episodes)
    :param tensorboard_log: the log location for TensorBoard (if None, no logging)
    :param policy_kwargs: additional arguments for the policy; the default optimizer is Adam (the paper's is
        heavy-ball SGD with momentum 0.6: ``optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6)``)
    :param verbose: verbosity level: 0 no output, 1 info, 2 debug
    :param seed: seed for the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    rule_class = AlwaysUpload
    upload_codec = rule_hyperparameter("upload_codec", "How uploads are encoded: none, fp16, int8 or int4.")
    codec_rounding = rule_hyperparameter("codec_rounding", "``\"stochastic\"`` or ``\"deterministic\"``.")
    error_feedback = rule_hyperparameter("error_feedback", "Whether each upload carries the earlier quantisation "
                                         "errors.")

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-3,
        n_steps: int = 500,
        gamma: float = 0.99,
        estimator: Estimator = "gpomdp",
        baseline: bool | str = "critic",
        critic_kwargs: dict[str, Any] | None = None,
        upload_codec: str = "none",
        codec_rounding: str = "stochastic",
        error_feedback: bool = True,
        setting: str = "auto",
        n_envs: int | None = None,
        n_episodes: int | str | None = "auto",
        max_grad_norm: float = float("inf"),
        ent_coef: float = 0.0,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        self._rule_kwargs = dict(upload_codec=upload_codec, codec_rounding=codec_rounding,
                                 error_feedback=error_feedback)
        super().__init__(policy, env, learning_rate=learning_rate, n_steps=n_steps, gamma=gamma, estimator=estimator,
                         baseline=baseline, critic_kwargs=critic_kwargs, setting=setting, n_envs=n_envs,
                         n_episodes=n_episodes, max_grad_norm=max_grad_norm, ent_coef=ent_coef,
                         stats_window_size=stats_window_size, tensorboard_log=tensorboard_log,
                         policy_kwargs=policy_kwargs, verbose=verbose, seed=seed, device=device,
                         _init_setup_model=_init_setup_model)
