"""The machinery shared by distributed PG (Algorithm 1) and LAPG (Algorithm 2): an SB3 on-policy algorithm whose
learners are the sub-environments of the VecEnv (parallel RL) or the agents of shared environments (multi-agent RL).

One iteration is three public steps, called in this order by ``train()`` and by the multi-process runner
(:mod:`sb3_lapg.torchrun`) alike:

1. :meth:`AggregatedPolicyGradient.learner_step`: every learner's ∇̂_m (and σ²_m, and the gradient at θ̂_m where the
   rule asks for it) from its rollout (the math: :mod:`sb3_lapg.common.gradients`);
2. :meth:`AggregatedPolicyGradient.decide_uploads`: who uploads, and what (the rule object,
   :class:`~sb3_lapg.common.rules.CommunicationRule`, owns the whole scheme);
3. :meth:`AggregatedPolicyGradient.apply_uploads`: the lagged aggregate, the optimizer step, the rule's memory,
   the ledger and the logs.
"""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import update_learning_rate
from stable_baselines3.common.vec_env import VecEnv

from sb3_lapg.common import gradients
from sb3_lapg.common.agent_dict import AgentDictPredict
from sb3_lapg.common.alignment import warn_mid_iteration
from sb3_lapg.common.batch import LearnerBatch
from sb3_lapg.common.critics import LocalCritics, critic_inputs, fit_on_rollout, resolve_critic_kwargs
from sb3_lapg.common.env_info import BASELINES, baseline_kind, episode_horizon, pettingzoo_conversion
from sb3_lapg.common.errors import NonFiniteError
from sb3_lapg.common.estimators import ESTIMATORS, Estimator
from sb3_lapg.common.layout import SETTINGS, LearnerLayout, resolve_layout
from sb3_lapg.common.ledger import CommunicationLedger
from sb3_lapg.common.legacy import upgrade
from sb3_lapg.common.logging_steps import DeferredDump, check_ent_coef, check_on_policy_arguments
from sb3_lapg.common.model_state import ModelState, rule_hyperparameter
from sb3_lapg.common.multi_agent_cnn import MultiAgentCnnPolicy
from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy
from sb3_lapg.common.multi_agent_rl import MultiAgentSetting
from sb3_lapg.common.normalization import RefusesRunningNormalization
from sb3_lapg.common.parallel_rl import ParallelSetting
from sb3_lapg.common.policies import ActorCnnPolicy, ActorPolicy, MultiInputActorPolicy
from sb3_lapg.common.rollouts import EpisodeRollouts, check_n_episodes
from sb3_lapg.common.rounds import (
    AppliedUploads,
    LearnerStepResult,
    Uploads,
    clip_direction,
    log_entropy,
    log_round,
    optimizer_step,
)
from sb3_lapg.common.rules import CommunicationRule, Decision
from sb3_lapg.common.sizes import check_model_size, estimate_bytes
from sb3_lapg.common.train_mode import check_train_mode_layers, update_running_statistics
from sb3_lapg.common.user_warnings import find_user_stacklevel
from sb3_lapg.limits import MAX_HISTORY, MAX_LEARNERS, MAX_N_STEPS, MAX_SUB_ENVS
from sb3_lapg.validation import check_choice, check_int, check_real

SelfAggregatedPG = TypeVar("SelfAggregatedPG", bound="AggregatedPolicyGradient")

DEFAULT_N_ENVS = 5


class AggregatedPolicyGradient(AgentDictPredict, DeferredDump, EpisodeRollouts, ModelState, RefusesRunningNormalization,
                               OnPolicyAlgorithm):
    """Base class of :class:`~sb3_lapg.DistPG` and :class:`~sb3_lapg.LAPG`: an SB3 on-policy algorithm that steps
    along an aggregate of M learners' policy gradients. Subclasses choose the communication rule
    (:attr:`rule_class`, built by :meth:`make_rule`). See :class:`~sb3_lapg.LAPG` for the arguments and their paper
    symbols."""

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": ActorPolicy, "CnnPolicy": ActorCnnPolicy, "MultiInputPolicy": MultiInputActorPolicy,
        "MultiAgentPolicy": MultiAgentPolicy, "MultiAgentCnnPolicy": MultiAgentCnnPolicy,
    }
    #: the communication rule's class; its hyper-parameters are attributes of the algorithm too
    rule_class: ClassVar[type[CommunicationRule]]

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
        # the rule's hyper-parameters (a subclass's constructor sets them first), checked before anything is built;
        # from _setup_model on, the rule holds them
        self._rule_kwargs = self.rule_class.validate(dict(self.__dict__.get("_rule_kwargs", {})))
        if not callable(learning_rate):
            check_real("learning_rate", learning_rate, low=0.0, low_open=True)
        check_int("n_steps", n_steps, minimum=1, maximum=MAX_N_STEPS)
        check_int("stats_window_size", stats_window_size, minimum=1, maximum=MAX_HISTORY)
        check_real("gamma", gamma, low=0.0, high=1.0, low_open=True)
        check_choice("estimator", estimator, ESTIMATORS)
        baseline_kind(baseline)
        if critic_kwargs is not None:
            resolve_critic_kwargs(critic_kwargs)
        check_choice("setting", setting, SETTINGS)
        check_n_episodes(n_episodes, n_steps)
        check_on_policy_arguments(max_grad_norm, ent_coef)
        if n_envs is not None:
            check_int("n_envs", n_envs, minimum=1, maximum=MAX_LEARNERS)
        if isinstance(env, str):
            env = make_vec_env(env, n_envs=n_envs or DEFAULT_N_ENVS, seed=seed)
        elif n_envs is not None and isinstance(env, VecEnv) and env.num_envs != n_envs:
            raise ValueError(f"n_envs={n_envs} does not match the VecEnv's num_envs={env.num_envs}; omit n_envs")
        if isinstance(env, VecEnv) and env.num_envs > MAX_SUB_ENVS:
            raise ValueError(f"the VecEnv has {env.num_envs} sub-envs; at most {MAX_SUB_ENVS} are supported")
        # The default optimizer is the policy's, Adam: unlike the paper's heavy-ball SGD (the `*-paper` entries), its
        # step does not scale with the rewards, so one stepsize serves tasks of any reward scale (docs/benchmarks.md).
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            gamma=gamma,
            gae_lambda=1.0,  # unused: no critic
            ent_coef=float(ent_coef),  # the entropy bonus of every learner's loss (docs/algorithms.md)
            vf_coef=0.0,
            max_grad_norm=float(max_grad_norm),
            use_sde=False,
            sde_sample_freq=-1,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=dict(policy_kwargs or {}),
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
            supported_action_spaces=(spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary),
        )
        self.estimator = estimator
        self.baseline = baseline
        self.critic_kwargs = critic_kwargs
        self.critics: LocalCritics | None = None
        self.critic_horizon: int | None = None
        self.setting = setting
        self.n_episodes = n_episodes
        #: with ``n_episodes="auto"``: each sub-env's mean episode length in the last iteration (sizes the next)
        self.episode_lengths: list[float] | None = None
        self._warned: set[str] = set()  # warnings given once per model
        #: the class that trained the model; a file is refused by the other algorithm class
        self.algorithm = type(self).__name__
        #: set by :mod:`sb3_lapg.torchrun` to the run's configuration (saved, checked on resume)
        self.run_fingerprint: dict[str, str] | None = None
        #: set by :mod:`sb3_lapg.torchrun`'s controller: ``(M, S)`` float64, row m learner m's own local state (its
        #: critic, its window) as it sent it at a checkpoint (:meth:`local_state_vector`), NaN until it did; saved, so
        #: a resumed run gives every learner its state back. Empty otherwise (this model's own state is used).
        self.learner_local_states: th.Tensor = th.empty(0, dtype=th.float64)
        self.layout: LearnerLayout | None = None
        self.communication: CommunicationLedger | None = None
        #: what the controller received at the last iteration (:class:`Uploads`: the rule's ‖δ∇_m‖² and threshold
        #: per learner); None before the first
        self.last_uploads: Uploads | None = None
        self.rule: CommunicationRule | None = None
        self._lagged_gradients: th.Tensor | None = None
        self._anchor_parameters: th.Tensor | None = None
        if _init_setup_model:
            self._setup_model()

    # ----------------------------------------------------------------------------------------------- set-up
    def make_rule(self, n_learners: int | None = None, rows: int | None = None) -> CommunicationRule:
        """A new rule for a run of ``n_learners`` learners (default: this model's M) with this model's rule
        hyper-parameters, holding the local state of ``rows`` learners (default: all of them; a torchrun learner
        process holds its own row only)."""
        n_learners = n_learners or self.n_learners
        rule = self.rule_class(n_learners, **self.rule_hyperparameters())
        rule.attach(self.n_params, rows or n_learners, self.device)
        return rule

    def rule_hyperparameters(self) -> dict[str, Any]:
        """The rule's hyper-parameters (``model.rule``'s, or those waiting for it in the constructor)."""
        return self.rule.hyperparameters() if self.rule is not None else dict(self._rule_kwargs)

    def _setup_model(self) -> None:
        self._warned = set()
        check_ent_coef(self.ent_coef)  # also a loaded file's
        version = self.__dict__.pop("file_version", None)
        if self.rule is not None:  # read from a file (or set up again): bring an older file's state up to date
            upgrade(self.__dict__, version)
        if getattr(self, "algorithm", type(self).__name__) != type(self).__name__:
            raise ValueError(f"this file holds a {self.algorithm} model; load it with {self.algorithm}.load, not "
                             f"{type(self).__name__}.load (their communication rules differ)")
        uses_joint_policy = isinstance(self.policy_class, type) and issubclass(self.policy_class, MultiAgentPolicy)
        if self.setting == "auto" and not uses_joint_policy:
            # a single-agent policy on an agent-grouped VecEnv: every agent is a learner sharing θ (parallel RL)
            self.setting = "parallel"
        if self.env is not None:
            layout = resolve_layout(self.setting, self.env)
            if self.layout is None:
                self.layout = layout
            elif layout.n_learners == self.layout.n_learners:
                self.layout = layout  # the same learners (e.g. another number of world copies)
            # else: loaded onto an env with other learners, for prediction; learn() refuses it
        if uses_joint_policy != (self.layout.setting == "multi_agent"):
            raise ValueError(
                "policy='MultiAgentPolicy' and the multi-agent setting go together: use it with an agent-grouped "
                "VecEnv (sb3_lapg.wrappers.AgentVecEnv or cooperative_navigation_v0.agent_vec_env), and "
                f"'MlpPolicy' etc. for the parallel setting; got {self.policy_class.__name__} with "
                f"setting={self.layout.setting!r} on {type(self.env).__name__}"
            )
        if uses_joint_policy:
            self.policy_kwargs.setdefault("n_agents", self.layout.n_agents)
        elif self.env is not None and pettingzoo_conversion(self.env):
            warnings.warn(
                f"{pettingzoo_conversion(self.env)} comes from a PettingZoo conversion: its {self.env.num_envs} "
                "sub-envs (agents x copies) are treated as independent learners of the parallel setting, each with "
                "its own gradient of the shared policy. For the paper's multi-agent setting (learners = agents, a "
                "joint policy) use sb3_lapg.wrappers.AgentVecEnv with policy='MultiAgentPolicy'",
                stacklevel=find_user_stacklevel(),
            )
        # before the policy, the buffer and the critics are allocated
        critic = (resolve_critic_kwargs(self.critic_kwargs)["net_arch"] if baseline_kind(self.baseline) == "critic"
                  else None)
        check_model_size(estimate_bytes(self.observation_space, self.action_space, self.policy_kwargs,
                                        self.layout.n_learners, self.layout.n_agents, self.n_envs, self.n_steps,
                                        critic))
        super()._setup_model()
        self.n_learners = self.layout.n_learners
        self._setting = (ParallelSetting(self.layout) if self.layout.setting == "parallel"
                         else MultiAgentSetting(self.layout, self.policy))
        self.n_params = sum(p.numel() for p in self.policy.parameters())
        if baseline_kind(self.baseline) == "critic":
            self._setup_critics()
        # On load, SB3 restores __dict__ before calling _setup_model: keep the restored lazy state.
        loading_trained = self.communication is not None and self.communication.n_iterations > 0
        if self.communication is None:
            if self._n_updates > 0:
                raise ValueError("the model file has trained but lacks its communication ledger ('communication'); "
                                 "it cannot be resumed")
            self.communication = CommunicationLedger(self.n_learners, self.n_params)
        self._setup_rule(loading_trained)
        check_train_mode_layers(self.policy, self.rule.per_episode_gradients)
        # NaN marks "not restored yet": load() checks that pytorch_variables.pth filled them in; files saved before
        # θ̂_m was kept have NaN anchors, "unknown"
        fill = float("nan") if loading_trained else 0.0
        if self._lagged_gradients is None:
            self._lagged_gradients = th.full((self.n_learners, self.n_params), fill, device=self.device)
        if getattr(self, "_anchor_parameters", None) is None:
            self._anchor_parameters = th.full((self.n_learners, self.n_params), fill, device=self.device)

    # ---------------------------------------------------------------------------------------------- training
    def learn(self: SelfAggregatedPG, total_timesteps: int, callback: MaybeCallback = None, log_interval: int = 1,
              tb_log_name: str | None = None, reset_num_timesteps: bool = True,
              progress_bar: bool = False) -> SelfAggregatedPG:
        """SB3's ``learn``; the TensorBoard run is named after the class (``LAPG_1``, ``DistPG_1``)."""
        check_int("total_timesteps", total_timesteps, minimum=1)
        if self.env is not None:
            layout = resolve_layout(self.setting, self.env)
            if layout.n_learners != self.n_learners:
                raise ValueError(
                    f"the model was trained with {self.n_learners} learners; the env gives {layout.n_learners}. "
                    "A resumed run needs the same learners (another env is fine for predict/evaluate_policy)"
                )
            if self.rollout_buffer.n_envs != self.env.num_envs:
                self._setup_model_buffers()
        warn_mid_iteration(self, callback)
        super().learn(total_timesteps=total_timesteps, callback=callback, log_interval=log_interval,
                      tb_log_name=tb_log_name or type(self).__name__, reset_num_timesteps=reset_num_timesteps,
                      progress_bar=progress_bar)
        if self.logger.name_to_value:  # values recorded after the last dump (e.g. by a callback)
            self.logger.dump(self.num_timesteps)
        return self

    def _setup_model_buffers(self) -> None:
        self.rollout_buffer = self.rollout_buffer_class(
            self.n_steps, self.observation_space, self.action_space, device=self.device, gamma=self.gamma,
            gae_lambda=self.gae_lambda, n_envs=self.n_envs, **self.rollout_buffer_kwargs)
        self.layout = resolve_layout(self.setting, self.env)
        self._setting = (ParallelSetting(self.layout) if self.layout.setting == "parallel"
                         else MultiAgentSetting(self.layout, self.policy))

    # ------------------------------------------------------------------------------------------------ update
    def train(self) -> None:
        """One iteration k of Algorithm 2 (Algorithm 1 when every learner uploads).

        θ^k: the policy's parameters; ∇̂_m = ∇̂_{N,T} L_m(θ^k), learner m's mini-batch gradient of its loss (eq. (9));
        ∇̂_m(θ̂_m) the last one it uploaded; δ∇_m = ∇̂_m − ∇̂_m(θ̂_m) its innovation; M^k the learners that upload;
        θ^{k+1} = θ^k − α Σ_m ∇̂_m(θ̂_m^k) (eqs. (11)–(12)).
        """
        alpha = self.set_round_learning_rate(self._current_progress_remaining)
        first = self.communication.n_iterations == 0
        # learners: each computes ∇̂_m from its own rollout (and what the rule asks for: σ²_m, ∇̂_m^IS(θ̂_m))
        anchors = self._anchor_parameters if self.rule.needs_anchor_gradient(first) else None
        step = self.learner_step(anchors=anchors)
        # each learner tests its innovation with the communication rule (every learner uploads at k = 1) and
        # prepares δ∇_m^k, the upload relative to the controller's ∇̂_m(θ̂_m)
        local_state = self.rule.snapshot()
        decision, innovations = self.decide_uploads(step, self._lagged_gradients, alpha, first)
        # controller: the lagged aggregate, the step, the rule's memory, the ledger
        try:
            self.apply_uploads(Uploads(decision.uploaded, innovations, decision.innovation_sq, decision.threshold,
                                       step.batch.mean_return, step.sigma2, decision.forced), alpha)
        except NonFiniteError:  # nothing was applied: the learners' local state stays as it was, too
            self.rule.restore(local_state)
            raise
        self._dump_pending_logs()  # iteration k's values at iteration k's step, as in communication.csv

    @property
    def iteration(self) -> int:
        """k, the number of the next iteration (1-based)."""
        return self.communication.n_iterations + 1

    def set_round_learning_rate(self, progress_remaining: float) -> float:
        """α^k = ``lr_schedule(progress_remaining)``, set on the optimizer and returned (refused if not finite)."""
        # SB3's progress_remaining passes below 0 at the last iteration when the budget is not a whole number of
        # iterations (1 − num_timesteps / total); schedules are evaluated on [0, 1], as SB3's LinearSchedule clamps
        progress_remaining = min(1.0, max(0.0, float(progress_remaining)))
        alpha = float(self.lr_schedule(progress_remaining))
        if not np.isfinite(alpha):
            raise NonFiniteError("learning rate", self.iteration, detail=f"the schedule gave {alpha!r}")
        if alpha < 0:
            raise ValueError(f"learning_rate: the schedule gave {alpha!r} at progress_remaining "
                             f"{progress_remaining:.4g} (iteration {self.iteration}); a learning rate must be >= 0 "
                             "over the whole of [0, 1]")
        self.policy.set_training_mode(True)
        update_learning_rate(self.policy.optimizer, alpha)
        return alpha

    def learner_step(self, anchors: th.Tensor | None = None) -> LearnerStepResult:
        """The learners' side of an iteration, from the rollout in ``self.rollout_buffer``: every learner's ∇̂_m
        ``(M, P)`` and σ²_m ``(M,)`` as the rule uses it. Raises :class:`NonFiniteError` on a non-finite reward,
        observation or gradient, naming the learner.

        :param anchors: ``(M, P)`` θ̂_m of every learner: then ``reference`` is ∇̂_m^IS(θ̂_m), the importance-weighted
            gradient of the same batch at θ̂_m (:meth:`same_sample_gradients`).
        """
        self._check_rollout_finite()
        self._check_rollout_coverage()
        kind = baseline_kind(self.baseline)
        # the critic baseline of iteration k is V_m as it was BEFORE fitting on iteration k's batch (unbiased)
        inputs = critic_inputs(self.rollout_buffer, self.layout, self.device) if kind == "critic" else None
        values = self._critic_values(inputs) if inputs is not None else None
        applied = "critic_loo" if kind == "critic" and self.critics.leave_one_out else kind
        batch = self._setting.learner_batch(self.rollout_buffer, self._last_episode_starts, self.gamma, self.estimator,
                                            per_episode=self.rule.per_episode_gradients, baseline=applied,
                                            state_values=values, importance=anchors is not None, ent_coef=self.ent_coef)
        fresh, estimated_sigma2 = gradients.learner_gradients(self.policy, self._setting.log_prob, batch,
                                                              self.n_learners, self._setting.entropy)
        update_running_statistics(self.policy, batch.observations)  # batch-norm layers, once per iteration
        reference = None if anchors is None else self.same_sample_gradients(batch, anchors)
        if inputs is not None:
            mse = fit_on_rollout(self.critics, self.rollout_buffer, self.rollout_last_dones, self.gamma, self.layout,
                                 self.device, inputs)
            self.logger.record("train/critic_loss", mse)
        sigma2 = np.asarray(self.rule.variance(estimated_sigma2), dtype=np.float64)
        gradients.check_finite(fresh, sigma2, reference, self.iteration, self.rule.is_clip)
        if hasattr(self, "_logger") and self.logger.output_formats:
            log_entropy(self.logger, self.policy, self.rollout_buffer, self.layout.learner_of_column(),
                        self.n_learners, self.device, self.ent_coef)
        if batch.per_episode and hasattr(self, "_logger"):
            # gradient signal-to-noise per learner: ‖E ĝ_m‖² / σ²(ĝ_m), with ‖E ĝ_m‖² ≈ ‖ĝ_m‖² − σ² (unbiased)
            norm_sq = (fresh.double() ** 2).sum(dim=1).cpu().numpy()
            for m, (g2, v) in enumerate(zip(norm_sq, estimated_sigma2, strict=True)):
                if v > 0:
                    self.logger.record(f"train/learner_{m}/gradient_snr", float(max(g2 - v, 0.0) / v))
        return LearnerStepResult(batch, fresh, sigma2, reference)

    def decide_uploads(self, step: LearnerStepResult, lagged: th.Tensor, learning_rate: float, first: bool,
                       rule: CommunicationRule | None = None, learners: list[int] | None = None,
                       ) -> tuple[Decision, th.Tensor]:
        """The learners' side of the communication at iteration k, after :meth:`learner_step`: each learner's
        upload decision and its innovation δ∇_m^k (:meth:`~sb3_lapg.common.rules.CommunicationRule.learner_decision`).
        The same code runs in ``train()`` (all M learners) and in a learner process of :mod:`sb3_lapg.torchrun`
        (its own row).

        :param step: the learners' :class:`LearnerStepResult` of iteration k.
        :param lagged: ``(K, P)`` ∇̂_m(θ̂_m), the last upload of each learner (the controller's copy).
        :param learning_rate: α^k, as broadcast.
        :param first: k = 1 of Algorithm 2 (every learner uploads).
        :param rule: the rule to apply (default: this model's).
        :param learners: which learners the K rows are (default: all, in order).
        :return: the decision and ``(K, P)`` δ∇_m^k = u_m − ∇̂_m(θ̂_m) (rows of silent learners are not sent).
        """
        return (rule or self.rule).learner_decision(step.fresh, step.reference, lagged, learning_rate, step.sigma2,
                                                    first, learners)

    def _critic_values(self, inputs: tuple[Any, th.Tensor, th.Tensor] | None = None) -> np.ndarray:
        """V_m(s_t) of the learner of every sub-env, ``(n_steps, n_envs)``."""
        obs, steps, last_loss = inputs if inputs is not None else critic_inputs(self.rollout_buffer, self.layout,
                                                                                self.device)
        return self.critics.values(obs, steps, last_loss).reshape(self.rollout_buffer.rewards.shape)

    # ------------------------------------------------------------------------------ same-sample innovation
    def _check_anchors(self, anchors: th.Tensor) -> th.Tensor:
        anchors = th.as_tensor(anchors)
        if anchors.shape != (self.n_learners, self.n_params) or not bool(th.isfinite(anchors).all()):
            raise ValueError(f"anchors (θ̂_m of every learner) must be finite of shape ({self.n_learners}, "
                             f"{self.n_params}); got shape {tuple(anchors.shape)}")
        return anchors.to(self.device, next(self.policy.parameters()).dtype)

    def importance_weights(self, batch: LearnerBatch, anchors: th.Tensor) -> th.Tensor:
        """``(G, K, L)`` the per-step weights of ∇̂_m^IS(θ̂_m) at this model's θ
        (:func:`sb3_lapg.common.gradients.importance_weights`), truncated at the rule's ``is_clip``."""
        log_prob, observations = gradients.log_prob_function(self.policy, self._setting.log_prob, batch)
        return gradients.importance_weights(self.policy, log_prob, observations, batch, self._check_anchors(anchors),
                                            self.estimator, self.rule.is_clip)

    def same_sample_gradients(self, batch: LearnerBatch, anchors: th.Tensor) -> th.Tensor:
        """``(M, P)`` ∇̂_m^IS(θ̂_m), every learner's gradient at its own θ̂_m from its current batch
        (:func:`sb3_lapg.common.gradients.same_sample_gradients`).

        :param batch: the batch, built with ``importance=True``.
        :param anchors: ``(M, P)`` θ̂_m of every learner.
        """
        return gradients.same_sample_gradients(self.policy, self._setting.log_prob, batch, self._check_anchors(anchors),
                                               self.estimator, self.rule.is_clip, self._setting.entropy)

    def apply_uploads(self, uploads: Uploads, learning_rate: float) -> AppliedUploads:
        """The controller's side of iteration k (eqs. (11)–(12)), given what the learners sent.

        Checks that everything is finite before any state changes (else :class:`NonFiniteError`, and nothing
        changes), then refreshes the lagged gradients of M^k, steps θ^{k+1} = θ^k − α Σ_m ∇̂_m(θ̂_m^k) with the
        model's optimizer, feeds ‖θ^{k+1} − θ^k‖² to the rule, records the ledger and logs ``train/*`` and
        ``comm/*`` (the same values in every runner).
        """
        k = self.iteration
        uploaded = np.asarray(uploads.uploaded, dtype=bool)
        if uploaded.shape != (self.n_learners,):
            raise ValueError(f"uploaded has shape {uploaded.shape}, expected ({self.n_learners},)")
        if not np.isfinite(learning_rate) or learning_rate < 0:
            raise NonFiniteError("learning rate", k, detail=f"got {learning_rate!r}")
        innovations = uploads.innovations.to(self._lagged_gradients.device, self._lagged_gradients.dtype)
        bad = uploaded & ~th.isfinite(innovations).all(dim=1).cpu().numpy()  # one reduction, not one per learner
        if bad.any():
            raise NonFiniteError("gradient", k, int(np.flatnonzero(bad)[0]), detail="its uploaded innovation")
        mask = th.as_tensor(uploaded, device=self._lagged_gradients.device)
        lagged = self._lagged_gradients.clone()
        lagged[mask] = lagged[mask] + innovations[mask]
        aggregate = lagged.sum(dim=0)  # ∇̂^k = Σ_m ∇̂_m(θ̂_m^k)
        theta = self.parameter_vector()
        # max_grad_norm rescales the step direction only: the lagged gradients and the innovations stay unclipped
        direction = clip_direction(aggregate, self.max_grad_norm)
        # raises, restoring θ and the optimizer, if the step is not finite
        step_sq_norm = optimizer_step(self.policy, direction, k)
        self._lagged_gradients = lagged
        # θ̂_m = θ^k for the learners in M^k: the controller knows it without being told
        self._anchor_parameters[mask] = theta.to(self._anchor_parameters.dtype)
        self.rule.observe_reports(uploads.innovation_sq, uploads.threshold)
        self.rule.observe_round(uploaded, step_sq_norm, float(learning_rate**2 * (direction.double() ** 2).sum()))
        self._n_updates += 1
        self.communication.record(uploaded, self.num_timesteps, uploads.mean_return,
                                  upload_nbytes=self.rule.upload_nbytes(self.n_params))
        log_round(self.logger, self.communication, uploads, learning_rate, float(aggregate.norm()), self._n_updates,
                  self.rule.per_episode_gradients)
        self.last_uploads = uploads  # the trigger's two sides of iteration k, for callbacks (not saved)
        return AppliedUploads(k, uploaded, step_sq_norm, float(aggregate.norm()))


__all__ = ["BASELINES", "AggregatedPolicyGradient", "LearnerStepResult", "AppliedUploads", "Uploads", "baseline_kind",
           "episode_horizon", "rule_hyperparameter"]
