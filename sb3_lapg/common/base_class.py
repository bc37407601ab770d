"""The machinery shared by distributed PG (Algorithm 1) and LAPG (Algorithm 2): an SB3 on-policy algorithm whose
learners are the sub-environments of the VecEnv (parallel RL) or the agents of shared environments (multi-agent RL).

One iteration is three public steps, called in this order by ``train()`` and by the multi-process runner
(:mod:`sb3_lapg.torchrun`) alike:

1. :meth:`AggregatedPolicyGradient.learner_step`: every learner's ∇̂_m (and σ²_m) from its rollout;
2. ``model.rule.decide(...)``: who uploads (:class:`~sb3_lapg.common.rules.CommunicationRule`);
3. :meth:`AggregatedPolicyGradient.apply_uploads`: the lagged aggregate, the optimizer step, the rule's memory,
   the ledger and the logs.
"""

from __future__ import annotations

import sys
import warnings
from abc import abstractmethod
from collections import deque
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import obs_as_tensor, update_learning_rate
from stable_baselines3.common.vec_env import VecEnv
from torch.func import functional_call, vjp, vmap

from sb3_lapg.common.batch import LearnerBatch
from sb3_lapg.common.critics import LocalCritics, critic_settings
from sb3_lapg.common.errors import NonFiniteError
from sb3_lapg.common.estimators import (
    ESTIMATORS,
    Estimator,
    batched_gradients,
    episode_ids,
    loss_to_go,
    steps_in_episode,
)
from sb3_lapg.common.estimators import importance_weights as weights_at_anchor
from sb3_lapg.common.horizon import episode_horizon
from sb3_lapg.common.layout import SETTINGS, LearnerLayout, resolve_layout
from sb3_lapg.common.ledger import CommunicationLedger
from sb3_lapg.common.multi_agent_policy import MultiAgentPolicy
from sb3_lapg.common.multi_agent_rl import MultiAgentSetting
from sb3_lapg.common.parallel_rl import ParallelSetting
from sb3_lapg.common.policies import ActorCnnPolicy, ActorPolicy, MultiInputActorPolicy
from sb3_lapg.common.rules import CommunicationRule, Decision
from sb3_lapg.common.train_mode import check_train_mode_layers, gradient_mode, update_running_statistics
from sb3_lapg.validation import check_choice, check_int, check_real, short

SelfAggregatedPG = TypeVar("SelfAggregatedPG", bound="AggregatedPolicyGradient")

DEFAULT_N_ENVS = 5
SILENT_ITERATIONS_WARNING = 20
#: the most learners (sub-envs) an algorithm accepts: a mistyped count should not exhaust memory
MAX_LEARNERS = 4096
#: the most steps per learner per iteration
MAX_N_STEPS = 10_000_000


@dataclass
class LearnerStepResult:
    """The learners' side of one iteration.

    :param batch: the rollout, arranged for the estimators.
    :param fresh: ``(M, P)`` ∇̂_m = ∇̂_{N,T} L_m(θ^k), every learner's mini-batch gradient (eq. (9)).
    :param sigma2: ``(M,)`` σ²_m as the rule uses it.
    :param reference: ``(M, P)`` ∇̂_m^IS(θ̂_m), the importance-weighted gradient of the same batch at each learner's
        last upload point (the same-sample innovation's comparison point); ``None`` unless it was asked for.
    """

    batch: LearnerBatch
    fresh: th.Tensor
    sigma2: np.ndarray
    reference: th.Tensor | None = None


@dataclass
class Uploads:
    """What the controller receives at iteration k, the input of :meth:`AggregatedPolicyGradient.apply_uploads`.

    :param uploaded: ``(M,)`` bool, the set M^k of learners whose innovation is applied.
    :param innovations: ``(M, P)`` δ∇_m^k = ∇̂_m(θ^k) − ∇̂_m(θ̂_m^{k−1}); rows of learners not in M^k are ignored.
    :param innovation_sq: ``(M,)`` ‖δ∇_m^k‖² as the learners computed it (NaN: the learner did not report).
    :param threshold: ``(M,)`` the rule's right-hand side per learner (NaN: the learner did not report).
    :param mean_return: mean over the reporting learners of their rollouts' mean return.
    :param sigma2: ``(M,)`` σ²_m (NaN where unknown), for the logs.
    :param forced: ``(M,)`` uploads forced by the rule's staleness bound, for the logs.
    """

    uploaded: np.ndarray
    innovations: th.Tensor
    innovation_sq: np.ndarray
    threshold: np.ndarray
    mean_return: float
    sigma2: np.ndarray | None = None
    forced: np.ndarray | None = None


@dataclass
class RoundResult:
    """What :meth:`AggregatedPolicyGradient.apply_uploads` did.

    :param iteration: k.
    :param uploaded: ``(M,)`` the learners whose innovation was applied.
    :param step_sq_norm: ‖θ^{k+1} − θ^k‖².
    :param grad_norm: ‖∇̂^k‖ of the lagged aggregate.
    """

    iteration: int
    uploaded: np.ndarray
    step_sq_norm: float
    grad_norm: float


class _Continue(BaseCallback):
    def _on_step(self) -> bool:
        return True


class AggregatedPolicyGradient(OnPolicyAlgorithm):
    """Base class of :class:`~sb3_lapg.DistPG` and :class:`~sb3_lapg.LAPG`: an SB3 on-policy algorithm that steps
    along an aggregate of M learners' policy gradients; subclasses choose the communication rule
    (:meth:`make_rule`). See :class:`~sb3_lapg.LAPG` for the arguments and their paper symbols."""

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": ActorPolicy,
        "CnnPolicy": ActorCnnPolicy,
        "MultiInputPolicy": MultiInputActorPolicy,
        "MultiAgentPolicy": MultiAgentPolicy,
    }
    #: which point the rule compares ∇̂_m(θ^k) with (LAPG's ``innovation``); models saved before it are "stale"
    innovation: str = "stale"
    #: the truncation c of the importance weights of the same-sample innovation (``None``: none)
    is_clip: float | None = None
    #: what a learner uploads relative to (LAPG's ``upload``); models saved before it are "fresh"
    upload: str = "fresh"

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
        n_episodes: int | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if not callable(learning_rate):
            check_real("learning_rate", learning_rate, low=0.0, low_open=True)
        check_int("n_steps", n_steps, minimum=1, maximum=MAX_N_STEPS)
        check_real("gamma", gamma, low=0.0, high=1.0, low_open=True)
        check_choice("estimator", estimator, ESTIMATORS)
        baseline_kind(baseline)
        if critic_kwargs is not None:
            critic_settings(critic_kwargs)
        check_choice("setting", setting, SETTINGS)
        if n_episodes is not None:
            check_int("n_episodes", n_episodes, minimum=1, maximum=n_steps)
        if n_envs is not None:
            check_int("n_envs", n_envs, minimum=1, maximum=MAX_LEARNERS)
        if isinstance(env, str):
            env = make_vec_env(env, n_envs=n_envs or DEFAULT_N_ENVS, seed=seed)
        elif n_envs is not None and isinstance(env, VecEnv) and env.num_envs != n_envs:
            raise ValueError(f"n_envs={n_envs} does not match the VecEnv's num_envs={env.num_envs}; omit n_envs")
        if isinstance(env, VecEnv) and env.num_envs > MAX_LEARNERS * 64:
            raise ValueError(f"the VecEnv has {env.num_envs} sub-envs; at most {MAX_LEARNERS * 64} are supported")
        # The default optimizer is the policy's, Adam: unlike the paper's heavy-ball SGD (the `*-paper` entries), its
        # step does not scale with the rewards, so one stepsize serves tasks of any reward scale (docs/benchmarks.md).
        policy_kwargs = dict(policy_kwargs or {})
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            gamma=gamma,
            gae_lambda=1.0,  # unused: no critic
            ent_coef=0.0,
            vf_coef=0.0,
            max_grad_norm=float("inf"),
            use_sde=False,
            sde_sample_freq=-1,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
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
        self.rule: CommunicationRule | None = None
        self._lagged_gradients: th.Tensor | None = None
        self._anchor_parameters: th.Tensor | None = None
        self._window_sum: th.Tensor | None = None
        self._window_count: th.Tensor | None = None
        if _init_setup_model:
            self._setup_model()

    # ----------------------------------------------------------------------------------------------- set-up
    @abstractmethod
    def make_rule(self, n_learners: int | None = None) -> CommunicationRule:
        """The algorithm's communication rule for ``n_learners`` learners (default: this model's M)."""

    @property
    def per_episode_gradients(self) -> bool:
        """Whether the rule needs every episode's gradient (for the on-the-fly variance estimate σ²_m)."""
        return False

    def rule_variance(self, estimated: np.ndarray) -> np.ndarray:
        """σ²_m as the rule uses it, given the on-the-fly estimate (zeros unless per-episode gradients were taken)."""
        return estimated

    def _setup_model(self) -> None:
        self._warned = set()
        if getattr(self, "algorithm", type(self).__name__) != type(self).__name__:
            raise ValueError(f"this file holds a {self.algorithm} model; load it with {self.algorithm}.load, not "
                             f"{type(self).__name__}.load (their communication rules differ)")
        if self.env is not None:
            layout = resolve_layout(self.setting, self.env)
            if self.layout is None:
                self.layout = layout
            elif layout.n_learners == self.layout.n_learners:
                self.layout = layout  # the same learners (e.g. another number of world copies)
            # else: loaded onto an env with other learners, for prediction; learn() refuses it
        uses_joint_policy = isinstance(self.policy_class, type) and issubclass(self.policy_class, MultiAgentPolicy)
        if uses_joint_policy != (self.layout.setting == "multi_agent"):
            raise ValueError(
                "policy='MultiAgentPolicy' and the multi-agent setting go together: use it with an agent-grouped "
                "VecEnv (sb3_lapg.wrappers.AgentVecEnv or cooperative_navigation_v0.agent_vec_env), and "
                f"'MlpPolicy' etc. for the parallel setting; got {self.policy_class.__name__} with "
                f"setting={self.layout.setting!r} on {type(self.env).__name__}"
            )
        if uses_joint_policy:
            self.policy_kwargs.setdefault("n_agents", self.layout.n_agents)
        elif self.env is not None and _pettingzoo_conversion(self.env):
            warnings.warn(
                f"{_pettingzoo_conversion(self.env)} comes from a PettingZoo conversion: its {self.env.num_envs} "
                "sub-envs (agents x copies) are treated as independent learners of the parallel setting, each with "
                "its own gradient of the shared policy. For the paper's multi-agent setting (learners = agents, a "
                "joint policy) use sb3_lapg.wrappers.AgentVecEnv with policy='MultiAgentPolicy'",
                stacklevel=find_user_stacklevel(),
            )
        super()._setup_model()
        check_train_mode_layers(self.policy, self.per_episode_gradients)
        self.n_learners = self.layout.n_learners
        self._setting = (ParallelSetting(self.layout) if self.layout.setting == "parallel"
                         else MultiAgentSetting(self.layout, self.policy))
        self.n_params = sum(p.numel() for p in self.policy.parameters())
        if baseline_kind(self.baseline) == "critic":
            settings = critic_settings(self.critic_kwargs)
            if getattr(self, "critic_horizon", None) is None:  # fixed at the first set-up, saved with the model
                self.critic_horizon = settings.pop("horizon", None) or episode_horizon(self.env, self.n_steps)
                # saved with the model, so that a later default cannot change a loaded critic's parametrisation
                self.critic_kwargs = {**(self.critic_kwargs or {}),
                                      **{k: settings[k] for k in ("time_left", "loss_feature")}}
            else:  # a model saved before these options existed keeps its critics' parametrisation
                old = {"time_left": False, "loss_feature": False}
                settings.update({k: v for k, v in old.items() if k not in (self.critic_kwargs or {})})
            settings["horizon"] = self.critic_horizon
            self.critics = LocalCritics(self.n_learners, self.observation_space, gamma=self.gamma,
                                        **settings).to(self.device)
        # On load, SB3 restores __dict__ before calling _setup_model: keep the restored lazy state.
        loading_trained = self.communication is not None and self.communication.n_iterations > 0
        if self.communication is None:
            if self._n_updates > 0:
                raise ValueError("the model file has trained but lacks its communication ledger ('communication'); "
                                 "it cannot be resumed")
            self.communication = CommunicationLedger(self.n_learners, self.n_params)
        if self.rule is None:
            self.rule = self.make_rule()
        if self._lagged_gradients is None:
            # NaN marks "not restored yet": load() checks that pytorch_variables.pth filled them in
            fill = float("nan") if loading_trained else 0.0
            self._lagged_gradients = th.full((self.n_learners, self.n_params), fill, device=self.device)
        if getattr(self, "_anchor_parameters", None) is None:  # files saved before θ̂_m was kept: NaN, "unknown"
            fill = float("nan") if loading_trained else 0.0
            self._anchor_parameters = th.full((self.n_learners, self.n_params), fill, device=self.device)
        if getattr(self, "_window_sum", None) is None:  # each learner's Σ ∇̂_m(θ^j) and s since its last upload
            fill = float("nan") if loading_trained and self.upload == "window_mean" else 0.0
            self._window_sum = th.full((self.n_learners, self.n_params), fill, dtype=th.float64, device=self.device)
            self._window_count = th.full((self.n_learners,), fill, dtype=th.float64, device=self.device)

    @classmethod
    def load(cls, path: Any, env: GymEnv | None = None, device: th.device | str = "auto",
             custom_objects: dict[str, Any] | None = None, print_system_info: bool = False,
             force_reset: bool = True, **kwargs: Any) -> Any:
        """SB3's ``load``, refusing a file of the other algorithm class or one that lost its lazy state.

        ``env`` may have another number of learners than the model was trained with (to predict or evaluate, e.g.
        on one env); continuing to train then needs the original learners, which :meth:`learn` checks.
        """
        model = super().load(path, env=env, device=device, custom_objects=custom_objects,
                             print_system_info=print_system_info, force_reset=force_reset, **kwargs)
        if th.isnan(model._lagged_gradients).any():
            raise ValueError(f"{short(path)} has trained but lacks its lagged gradients (pytorch_variables.pth); "
                             "it cannot be resumed")
        if model.innovation == "same_sample" and th.isnan(model._anchor_parameters).any():
            raise ValueError(f"{short(path)} has trained with innovation='same_sample' but lacks the learners' "
                             "upload points θ̂_m (pytorch_variables.pth); it cannot be resumed")
        if model.upload == "window_mean" and th.isnan(model._window_count).any():
            raise ValueError(f"{short(path)} has trained with upload='window_mean' but lacks the learners' gradient "
                             "windows (pytorch_variables.pth); it cannot be resumed")
        counts = model._window_count
        if not (bool(th.isfinite(model._window_sum).all()) and bool(th.isfinite(counts).all())
                and bool(((counts >= 0) & (counts == counts.round())).all())):
            raise ValueError(f"{short(path)} holds invalid gradient windows (a non-finite sum, or a count that is not "
                             "an integer >= 0); it cannot be loaded")
        return model

    @property
    def learner_critic_states(self) -> th.Tensor:
        """The former name of :attr:`learner_local_states` (what checkpoints written before the windows hold)."""
        return self.learner_local_states

    @learner_critic_states.setter
    def learner_critic_states(self, value: th.Tensor) -> None:
        self.learner_local_states = value

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        if self.critics is not None:  # each learner's V_m and its optimizer: local state, saved, never uploaded
            state_dicts = [*state_dicts, "critics", "critics.optimizer"]
        variables = [*variables, "_lagged_gradients", "_anchor_parameters", "_window_sum", "_window_count"]
        if self.learner_local_states.numel() > 0:
            variables.append("learner_local_states")
        return state_dicts, variables

    def _excluded_save_params(self) -> list[str]:
        # learner_local_states travels in pytorch_variables.pth (when not empty), never as pickled data
        return [*super()._excluded_save_params(), "_setting", "_warned", "learner_local_states"]

    # ------------------------------------------------------------------------------------------- parameters
    def parameter_vector(self) -> th.Tensor:
        """θ as one flat vector (a copy), in the order of the gradients and the ledger."""
        return th.nn.utils.parameters_to_vector(self.policy.parameters()).detach().clone()

    def set_parameter_vector(self, theta: th.Tensor) -> None:
        """Set θ from a flat vector (as broadcast by the controller)."""
        theta = th.as_tensor(theta)
        if theta.shape != (self.n_params,) or not bool(th.isfinite(theta).all()):
            raise ValueError(f"theta must be a finite vector of shape ({self.n_params},); got shape "
                             f"{tuple(theta.shape)}")
        with th.no_grad():
            th.nn.utils.vector_to_parameters(theta.to(self.device), self.policy.parameters())

    @property
    def lagged_gradients(self) -> th.Tensor:
        """``(M, P)`` the controller's ∇̂_m(θ̂_m) of every learner, a copy."""
        return self._lagged_gradients.detach().clone()

    def lagged_gradient(self, learner: int) -> th.Tensor:
        """The controller's ∇̂_m(θ̂_m) of learner m, a copy (sent to a learner that must resync)."""
        return self._lagged_gradients[learner].detach().cpu().clone()

    @property
    def anchor_parameters(self) -> th.Tensor:
        """``(M, P)`` θ̂_m, the parameters at every learner's last upload (known to the controller, which knows
        θ^k and who uploaded when), a copy."""
        return self._anchor_parameters.detach().clone()

    def anchor_parameter(self, learner: int) -> th.Tensor:
        """θ̂_m of learner m, a copy (sent with the lagged gradient to a learner that must resync, when the rule
        uses the same-sample innovation)."""
        return self._anchor_parameters[learner].detach().cpu().clone()

    # ------------------------------------------------------------------------------- learner-local state
    # What a learner keeps that the controller does not know: its critic V_m with its Adam state, and with
    # upload="window_mean" its window (Σ_j ∇̂_m(θ^j) and s). One flat float64 vector per learner, so that
    # sb3_lapg.torchrun can carry it to a checkpoint and back as plain numbers (never a pickle).
    @property
    def local_state_size(self) -> int:
        """S, the length of one learner's :meth:`local_state_vector` (0: the learners keep nothing of their own)."""
        critic = self.critics.member_state_size if self.critics is not None else 0
        return critic + (self.n_params + 1 if self.upload == "window_mean" else 0)

    def local_state_vector(self, member: int = 0) -> th.Tensor:
        """Learner ``member``'s local state, float64 ``(S,)`` on the CPU (a copy): its critic's
        :meth:`~sb3_lapg.common.critics.LocalCritics.state_vector`, then its window sum and count."""
        parts = [] if self.critics is None else [self.critics.state_vector(member)]
        if self.upload == "window_mean":
            parts += [self._window_sum[member].detach().cpu().double(),
                      self._window_count[member].detach().cpu().double().reshape(1)]
        return th.cat(parts) if parts else th.zeros(0, dtype=th.float64)

    def check_local_state(self, vector: th.Tensor) -> None:
        """Raise ``ValueError`` unless ``vector`` can be one learner's :meth:`local_state_vector`: float64 ``(S,)``,
        finite, a valid critic state, a window count that is an integer in [0, 2**53]."""
        size = self.local_state_size
        if not isinstance(vector, th.Tensor) or vector.dtype != th.float64 or tuple(vector.shape) != (size,):
            shape = tuple(vector.shape) if isinstance(vector, th.Tensor) else type(vector).__name__
            raise ValueError(f"a learner's local state must be a float64 vector of shape ({size},); got {shape} "
                             f"{getattr(vector, 'dtype', None)}")
        if not bool(th.isfinite(vector).all()):
            raise ValueError(f"the learner's local state has {int((~th.isfinite(vector)).sum())} non-finite value(s)")
        critic = self.critics.member_state_size if self.critics is not None else 0
        if self.critics is not None:
            self.critics.check_state_vector(vector[:critic].clone())
        if self.upload == "window_mean":
            count = float(vector[-1])
            if count != round(count) or not 0 <= count <= 2.0**53:
                raise ValueError(f"the learner's window count {count} is not an integer in [0, 2**53]")
            if count == 0 and bool((vector[critic:-1] != 0).any()):
                raise ValueError("the learner's window is empty (count 0) but its sum is not zero")

    def load_local_state(self, vector: th.Tensor, member: int = 0) -> None:
        """Set learner ``member``'s local state from a :meth:`local_state_vector` (checked first: nothing changes
        when it is invalid)."""
        self.check_local_state(vector)
        critic = self.critics.member_state_size if self.critics is not None else 0
        if self.critics is not None:
            self.critics.load_state_vector(vector[:critic].clone(), member)
        if self.upload == "window_mean":
            self._window_sum[member] = vector[critic:-1].to(self._window_sum.device, self._window_sum.dtype)
            self._window_count[member] = vector[-1].to(self._window_count.device, self._window_count.dtype)

    # ---------------------------------------------------------------------------------------------- rollouts
    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """Sample iteration k's rollout under θ^k only, every episode from the reset distribution ρ_m.

        SB3's loop without a critic: no value predictions and no timeout bootstrap (the estimators use the
        rewards as they are); an episode left unfinished by the last rollout is not continued (it would span two
        parameter values), the envs are reset instead.
        """
        if self._last_episode_starts is not None and not np.all(self._last_episode_starts):
            self._last_obs = env.reset()
            self._last_episode_starts = np.ones((env.num_envs,), dtype=bool)
        self.policy.set_training_mode(False)
        rollout_buffer.reset()
        callback.on_rollout_start()
        no_values = th.zeros(env.num_envs, device=self.device)
        completed = np.zeros(env.num_envs, dtype=np.int64)  # whole episodes per sub-env (for n_episodes)
        last_needed = np.full(env.num_envs, n_rollout_steps - 1)  # the step that ends a sub-env's n-th episode
        steps = 0
        while steps < n_rollout_steps:
            self._check_observation_finite(self._last_obs)
            with th.no_grad():
                actions, log_probs = self.policy(obs_as_tensor(self._last_obs, self.device))
            actions = actions.cpu().numpy()
            env_actions = actions
            if isinstance(self.action_space, spaces.Box):  # a Gaussian sample may leave the bounds
                env_actions = np.clip(actions, self.action_space.low, self.action_space.high)
            new_obs, rewards, dones, infos = env.step(env_actions)
            self.num_timesteps += env.num_envs
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.reshape(-1, 1)
            rollout_buffer.add(self._last_obs, actions, rewards, self._last_episode_starts, no_values, log_probs)
            self._last_obs = new_obs
            self._last_episode_starts = dones
            if self.n_episodes is not None:
                reached = dones & (completed < self.n_episodes)
                completed += reached
                last_needed[reached & (completed == self.n_episodes)] = steps
            steps += 1
            if self.n_episodes is not None and (completed >= self.n_episodes).all():
                break
        if self.n_episodes is not None:
            self._keep_first_episodes(rollout_buffer, steps, completed, last_needed)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def _keep_first_episodes(self, buffer: RolloutBuffer, steps: int, completed: np.ndarray,
                             last_needed: np.ndarray) -> None:
        """``n_episodes``: cut the buffer to the steps taken and make every sub-env's steps after its n-th whole
        episode one trailing unfinished episode, which the estimators drop."""
        if steps < buffer.buffer_size:
            for name in ("actions", "rewards", "episode_starts", "values", "log_probs"):
                setattr(buffer, name, getattr(buffer, name)[:steps])
            if isinstance(buffer.observations, dict):
                buffer.observations = {key: value[:steps] for key, value in buffer.observations.items()}
            else:
                buffer.observations = buffer.observations[:steps]
        dones = np.asarray(self._last_episode_starts, dtype=bool).copy()
        for column in np.flatnonzero((completed >= self.n_episodes) & (last_needed < steps - 1)):
            first_extra = int(last_needed[column]) + 1
            buffer.episode_starts[first_extra:, column] = 0.0
            buffer.episode_starts[first_extra, column] = 1.0
            dones[column] = False
        self._last_episode_starts = dones
        short = np.flatnonzero(completed < self.n_episodes)
        if len(short) and "n_episodes" not in self._warned:
            self._warned.add("n_episodes")
            warnings.warn(f"n_episodes={self.n_episodes}: sub-env {int(short[0])} completed only "
                          f"{int(completed[short[0]])} episodes within the cap n_steps={self.n_steps}; raise "
                          "n_steps (it caps the steps per learner per iteration)", stacklevel=find_user_stacklevel())

    def collect_round(self, callback: BaseCallback | None = None) -> None:
        """Collect one iteration's rollout into ``rollout_buffer`` outside :meth:`learn`, from a reset of the env
        (what a learner process of :mod:`sb3_lapg.torchrun` does each iteration)."""
        if not hasattr(self, "_logger"):  # learn() has not set one up: record nowhere
            self.set_logger(Logger(folder=None, output_formats=[]))
        if self.ep_info_buffer is None:
            self.ep_info_buffer = deque(maxlen=self._stats_window_size)
            self.ep_success_buffer = deque(maxlen=self._stats_window_size)
        callback = callback or _Continue()
        callback.init_callback(self)
        self._last_obs = self.env.reset()
        self._last_episode_starts = np.ones((self.env.num_envs,), dtype=bool)
        self.collect_rollouts(self.env, callback, self.rollout_buffer, n_rollout_steps=self.n_steps)

    @property
    def rollout_last_dones(self) -> np.ndarray:
        """``(n_envs,)`` whether the last step of the latest rollout ended each sub-env's episode (a copy)."""
        return np.asarray(self._last_episode_starts, dtype=bool).copy()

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
        super().learn(total_timesteps=total_timesteps, callback=callback, log_interval=log_interval,
                      tb_log_name=tb_log_name or type(self).__name__, reset_num_timesteps=reset_num_timesteps,
                      progress_bar=progress_bar)
        if self.logger.name_to_value:  # the last iteration's train/* and comm/* values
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
        # learners: each computes ∇̂_m from its own rollout (and σ²_m, when the rule estimates it; and, for the
        # same-sample innovation, ∇̂_m^IS(θ̂_m) from the same rollout)
        same_sample = self.innovation == "same_sample" and not first
        step = self.learner_step(anchors=self._anchor_parameters if same_sample else None)
        # each learner tests its innovation with the communication rule (every learner uploads at k = 1) and
        # prepares δ∇_m^k, the upload relative to the controller's ∇̂_m(θ̂_m)
        window = (self._window_sum.clone(), self._window_count.clone()) if self.upload == "window_mean" else None
        decision, innovations = self.decide_uploads(step, self._lagged_gradients, alpha, first)
        # controller: the lagged aggregate, the step, the rule's memory, the ledger
        try:
            self.apply_uploads(Uploads(decision.uploaded, innovations, decision.innovation_sq, decision.threshold,
                                       step.batch.mean_return, step.sigma2, decision.forced), alpha)
        except NonFiniteError:  # nothing was applied: the learners' windows stay as they were, too
            if window is not None:
                self._window_sum, self._window_count = window
            raise

    @property
    def iteration(self) -> int:
        """k, the number of the next iteration (1-based)."""
        return self.communication.n_iterations + 1

    def set_round_learning_rate(self, progress_remaining: float) -> float:
        """α^k = ``lr_schedule(progress_remaining)``, set on the optimizer and returned (refused if not finite)."""
        alpha = float(self.lr_schedule(progress_remaining))
        if not np.isfinite(alpha) or alpha < 0:
            raise NonFiniteError("learning rate", self.iteration, detail=f"the schedule gave {alpha!r}")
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
        inputs = self._critic_inputs() if kind == "critic" else None  # one pass for the baseline and the fit
        values = self._critic_values(inputs) if inputs is not None else None
        applied = "critic_loo" if kind == "critic" and self.critics.leave_one_out else kind
        batch = self._setting.learner_batch(self.rollout_buffer, self._last_episode_starts, self.gamma,
                                            self.estimator, per_episode=self.per_episode_gradients,
                                            baseline=applied, state_values=values, importance=anchors is not None)
        fresh, estimated_sigma2 = self._learner_gradients(batch)
        update_running_statistics(self.policy, batch.observations)  # batch-norm layers, once per iteration
        reference = None if anchors is None else self.same_sample_gradients(batch, anchors)
        if kind == "critic":
            self._fit_critics(inputs)
        sigma2 = np.asarray(self.rule_variance(estimated_sigma2), dtype=np.float64)
        for m in range(self.n_learners):
            if not bool(th.isfinite(fresh[m]).all()):
                raise NonFiniteError("gradient", self.iteration, m, detail=(
                    "the rollout was finite, so the policy saturated (e.g. a Gaussian's log_std ran off): lower "
                    "learning_rate, which only has meaning relative to the reward scale (docs: troubleshooting)"))
            if not np.isfinite(sigma2[m]):
                raise NonFiniteError("sigma2", self.iteration, m)
            if reference is not None and not bool(th.isfinite(reference[m]).all()):
                raise NonFiniteError("gradient", self.iteration, m, detail=(
                    f"its importance-weighted gradient at θ̂_m (same-sample innovation); set is_clip (now "
                    f"{self.is_clip}) to truncate the ratios"))
        if hasattr(self, "_logger") and self.logger.output_formats:
            self._log_entropy()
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
        upload decision and its innovation δ∇_m^k. The same code runs in ``train()`` (all M learners) and in a
        learner process of :mod:`sb3_lapg.torchrun` (its own row, its own ``rule``).

        The candidate upload u_m is ∇̂_m(θ^k) (``upload="fresh"``) or the mean of learner m's gradients since its last
        upload (``"window_mean"``; this model's window of learner m is updated, and emptied where m uploads). The
        rule tests ‖u_m − ∇̂_m(θ̂_m)‖² (``innovation="stale"``) or ‖∇̂_m(θ^k) − ∇̂_m^IS(θ̂_m)‖² (``"same_sample"``,
        when ``step.reference`` was computed).

        :param step: the learners' :class:`LearnerStepResult` of iteration k.
        :param lagged: ``(K, P)`` ∇̂_m(θ̂_m), the last upload of each learner (the controller's copy).
        :param learning_rate: α^k, as broadcast.
        :param first: k = 1 of Algorithm 2 (every learner uploads).
        :param rule: the rule to apply (default: this model's).
        :param learners: which learners the K rows are (default: all, in order).
        :return: the decision and ``(K, P)`` δ∇_m^k = u_m − ∇̂_m(θ̂_m) (rows of silent learners are not sent).
        """
        candidate = step.fresh
        if self.upload == "window_mean":
            self._window_sum += step.fresh.to(self._window_sum.dtype)
            self._window_count += 1.0
            candidate = (self._window_sum / self._window_count[:, None]).to(step.fresh.dtype)
        same_sample = step.reference is not None
        tested, compared = (step.fresh, step.reference) if same_sample else (candidate, lagged)
        decision = (rule or self.rule).decide(tested, compared, learning_rate, step.sigma2, first_iteration=first,
                                              learners=learners)
        if self.upload == "window_mean":
            mask = th.as_tensor(decision.uploaded, device=self._window_sum.device)
            self._window_sum[mask] = 0.0
            self._window_count[mask] = 0.0
        return decision, candidate - lagged.to(candidate.device, candidate.dtype)

    def _log_entropy(self) -> None:
        """``train/learner_<m>/entropy``: the mean entropy of learner m's action distribution over its rollout (the
        collapse that a stale aggregate can cause shows here first)."""
        buffer = self.rollout_buffer

        def rows(a: np.ndarray) -> np.ndarray:
            return a.reshape(-1, *a.shape[2:])

        obs = {k: rows(v) for k, v in buffer.observations.items()} if isinstance(buffer.observations, dict) \
            else rows(buffer.observations)
        with th.no_grad(), gradient_mode(self.policy):  # a log must not move batch-norm statistics
            entropy = self.policy.get_distribution(obs_as_tensor(obs, self.device)).entropy()
        if entropy is None:  # no closed form (e.g. a squashed Gaussian)
            return
        entropy = entropy.reshape(buffer.rewards.shape).cpu().numpy()
        learner_of = self.layout.learner_of_column()
        for m in range(self.n_learners):
            self.logger.record(f"train/learner_{m}/entropy", float(entropy[:, learner_of == m].mean()))

    def _by_learner(self, array: Any) -> Any:
        """``(n_steps, n_envs, ...)`` buffer arrays → ``(rows, M, ...)`` with learner m on axis 1 (multi-agent:
        every copy's agent m)."""
        def one(a: np.ndarray) -> th.Tensor:
            a = np.asarray(a)
            if self.layout.setting == "multi_agent":
                a = a.reshape(-1, self.layout.n_agents, *a.shape[2:])
            return th.as_tensor(a, device=self.device)

        return {k: one(v) for k, v in array.items()} if isinstance(array, dict) else one(array)

    def _critic_inputs(self) -> tuple[Any, th.Tensor, th.Tensor]:
        """The critics' inputs from the rollout, by learner: observations, every step's position in its episode,
        and the loss received on the step into it (0 at an episode's start)."""
        buffer = self.rollout_buffer
        starts = np.asarray(buffer.episode_starts, dtype=bool)
        last_loss = np.zeros_like(buffer.rewards)
        last_loss[1:] = np.where(starts[1:], 0.0, -buffer.rewards[:-1])
        return (self._by_learner(buffer.observations), self._by_learner(steps_in_episode(buffer.episode_starts)),
                self._by_learner(last_loss))

    def _critic_values(self, inputs: tuple[Any, th.Tensor, th.Tensor] | None = None) -> np.ndarray:
        """V_m(s_t) of the learner of every sub-env, ``(n_steps, n_envs)``; ``inputs`` from :meth:`_critic_inputs`."""
        obs, steps, last_loss = inputs if inputs is not None else self._critic_inputs()
        return self.critics.values(obs, steps, last_loss).reshape(self.rollout_buffer.rewards.shape)

    def _fit_critics(self, inputs: tuple[Any, th.Tensor, th.Tensor] | None = None) -> None:
        """Each V_m regresses learner m's own discounted loss-to-go on its own kept steps."""
        buffer = self.rollout_buffer
        ids, _ = episode_ids(buffer.episode_starts, self.rollout_last_dones)
        targets = loss_to_go(-buffer.rewards, ids, self.gamma)
        obs, steps, last_loss = inputs if inputs is not None else self._critic_inputs()
        mse = self.critics.fit(obs, self._by_learner(targets).cpu().numpy(), self._by_learner(ids >= 0).cpu().numpy(),
                               steps, last_loss)
        self.logger.record("train/critic_loss", mse)

    def _check_observation_finite(self, obs: Any) -> None:
        """A NaN observation would reach the policy's distribution (a torch error) and then θ: refuse it here."""
        for _, array in _observation_arrays(obs):
            finite = np.isfinite(array.reshape(array.shape[0], -1)).all(axis=1)
            if not finite.all():
                column = int(np.flatnonzero(~finite)[0])
                raise NonFiniteError("observation", self.iteration, int(self.layout.learner_of_column()[column]),
                                     detail=f"sub-env {column} returned NaN or inf")

    def _check_rollout_finite(self) -> None:
        buffer = self.rollout_buffer
        learner_of = self.layout.learner_of_column()
        for what, array in (("reward", buffer.rewards), *_observation_arrays(buffer.observations)):
            bad = ~np.isfinite(array.reshape(array.shape[0], array.shape[1], -1)).all(axis=(0, 2))
            if bad.any():
                column = int(np.flatnonzero(bad)[0])
                raise NonFiniteError(what, self.iteration, int(learner_of[column]),
                                     detail=f"sub-env {column}'s rollout holds NaN or inf")

    def _check_rollout_coverage(self) -> None:
        """Warn once when a learner's rollout holds no whole episode, or the cut trailing episode is a large share."""
        buffer = self.rollout_buffer
        ids, _ = episode_ids(buffer.episode_starts, self.rollout_last_dones)
        started = np.asarray(buffer.episode_starts, dtype=bool).sum(axis=0)
        no_episode = (started == 1) & ~self.rollout_last_dones  # one episode, cut by the end of the rollout
        dropped = (ids < 0).mean(axis=0)
        if no_episode.any() and "no_episode" not in self._warned:
            self._warned.add("no_episode")
            warnings.warn(f"sub-env {int(np.flatnonzero(no_episode)[0])} completed no episode in its "
                          f"n_steps={self.n_steps} steps: its gradient uses one truncated episode. Raise n_steps "
                          "to a multiple of the episode length, or set n_episodes", stacklevel=find_user_stacklevel())
        elif (dropped > 0.25).any() and "dropped" not in self._warned:
            self._warned.add("dropped")
            warnings.warn(f"{dropped.max():.0%} of a learner's steps belong to an episode cut by the end of the "
                          f"rollout and are dropped (n_steps={self.n_steps}); choose n_steps as a multiple of the "
                          "episode length, or set n_episodes to collect whole episodes",
                          stacklevel=find_user_stacklevel())

    def _log_prob_function(self, batch: LearnerBatch) -> tuple[Any, Any]:
        """``log_prob(θ, obs, actions)``, a pure function of θ by name, and the batch's observations as it wants
        them (preprocessed once, outside the vectorised passes)."""
        log_prob_module = _LogProb(self.policy, self._setting.log_prob)
        observations = batch.observations
        if isinstance(self.policy, ActorPolicy):  # one-hot etc. once, outside the vectorised gradient
            observations = preprocess_groups(self.policy, observations)

        def log_prob(theta: dict[str, th.Tensor], obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
            with gradient_mode(self.policy):  # each group's own batch statistics, no dropout (common/train_mode.py)
                return functional_call(log_prob_module, {f"policy.{n}": p for n, p in theta.items()}, (obs, actions))

        return log_prob, observations

    def _per_learner(self, grads: th.Tensor, batch: LearnerBatch) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``(G, K, P)`` gradients of the weightings → ``(M, P)`` learner means; also the flat rows and owners."""
        grads = grads.reshape(-1, grads.shape[-1])
        owner = th.as_tensor(batch.owner.reshape(-1), device=grads.device)
        n_episodes = th.as_tensor(batch.n_episodes, dtype=grads.dtype, device=grads.device)
        valid = owner >= 0
        means = th.zeros(self.n_learners, grads.shape[-1], dtype=grads.dtype, device=grads.device)
        means.index_add_(0, owner[valid], grads[valid])
        means /= n_episodes[:, None]
        return means, grads, owner

    def _learner_gradients(self, batch: LearnerBatch) -> tuple[th.Tensor, np.ndarray]:
        """∇̂_m for every learner ``(M, P)`` and the variance σ²_m of each mini-batch mean ``(M,)``."""
        params = {n: p.detach() for n, p in self.policy.named_parameters()}
        log_prob, observations = self._log_prob_function(batch)
        if isinstance(self.policy, MultiAgentPolicy):  # every weighting from one backward pass
            grads = self.policy.score_gradients(observations, batch.actions, batch.weights)  # (G, K, P)
        else:
            grads = batched_gradients(log_prob, params, observations, batch.actions, batch.weights)
        fresh, grads, owner = self._per_learner(grads, batch)
        n_episodes = th.as_tensor(batch.n_episodes, dtype=grads.dtype, device=grads.device)
        valid = owner >= 0
        sigma2 = np.zeros(self.n_learners)
        if batch.per_episode:
            # variance of the mini-batch mean from the spread of the per-episode gradients
            deviations = ((grads[valid] - fresh[owner[valid]]) ** 2).sum(dim=1)
            spread = th.zeros(self.n_learners, dtype=grads.dtype, device=grads.device)
            spread.index_add_(0, owner[valid], deviations)
            denom = n_episodes * (n_episodes - 1)
            sigma2 = th.where(denom > 0, spread / denom.clamp(min=1), th.zeros_like(spread)).cpu().numpy()
        return fresh, sigma2

    # ------------------------------------------------------------------------------ same-sample innovation
    def _anchored_parameters(self, batch: LearnerBatch, flat: th.Tensor) -> dict[str, th.Tensor]:
        """``(M, P)`` flat parameter sets → by name, ``(G, K, *shape)``: the set of each weighting's learner."""
        owner = th.as_tensor(batch.owner, device=flat.device).clamp(min=0)  # padding: any set (its weights are 0)
        per_weighting = flat[owner]  # (G, K, P)
        params, offset = {}, 0
        for name, p in self.policy.named_parameters():
            params[name] = per_weighting[..., offset : offset + p.numel()].reshape(*owner.shape, *p.shape)
            offset += p.numel()
        return params

    def _check_anchors(self, anchors: th.Tensor) -> th.Tensor:
        anchors = th.as_tensor(anchors)
        if anchors.shape != (self.n_learners, self.n_params) or not bool(th.isfinite(anchors).all()):
            raise ValueError(f"anchors (θ̂_m of every learner) must be finite of shape ({self.n_learners}, "
                             f"{self.n_params}); got shape {tuple(anchors.shape)}")
        return anchors.to(self.device, next(self.policy.parameters()).dtype)

    def importance_weights(self, batch: LearnerBatch, anchors: th.Tensor) -> th.Tensor:
        """``(G, K, L)`` the per-step weights of ∇̂_m^IS(θ̂_m) (:func:`~sb3_lapg.common.estimators.importance_weights`)
        with learner m's ratios π(a|s; θ̂_m)/π(a|s; θ^k), truncated at ``is_clip``; θ^k is the policy's θ.

        Both log-probabilities come from one batched forward pass each, over per-weighting parameter sets of the
        same layout, so θ̂_m = θ^k gives ratios of exactly 1 (and the ordinary weights bit for bit).
        """
        return self._importance_weights(batch, self._check_anchors(anchors), *self._log_prob_function(batch))

    def _importance_weights(self, batch: LearnerBatch, anchors: th.Tensor, log_prob: Any,
                            observations: Any) -> th.Tensor:
        if batch.importance is None:
            raise ValueError("the batch has no importance terms: build it with importance=True")

        def log_probs(params: dict[str, th.Tensor]) -> th.Tensor:  # (G, K, L)
            def per_group(p: dict[str, th.Tensor], obs: Any, actions: th.Tensor) -> th.Tensor:
                return vmap(lambda q: log_prob(q, obs, actions))(p)
            with th.no_grad():
                return vmap(per_group)(params, observations, batch.actions)

        theta = self.parameter_vector().to(anchors.dtype)
        current = theta[None].expand(self.n_learners, -1).contiguous()
        log_ratio = log_probs(self._anchored_parameters(batch, anchors)) - log_probs(
            self._anchored_parameters(batch, current))
        return weights_at_anchor(batch.weights, log_ratio, batch.importance, self.estimator, self.is_clip)

    def same_sample_gradients(self, batch: LearnerBatch, anchors: th.Tensor) -> th.Tensor:
        """``(M, P)`` ∇̂_m^IS(θ̂_m): learner m's gradient at its own θ̂_m from its current batch (sampled under θ^k),
        importance weighted (:meth:`importance_weights`). One batched vjp over the per-learner parameter sets: no
        extra samples and no communication. The same-sample innovation tests ‖∇̂_m(θ^k) − ∇̂_m^IS(θ̂_m)‖², in which
        the sampling noise of the shared batch largely cancels.

        :param batch: the batch, built with ``importance=True``.
        :param anchors: ``(M, P)`` θ̂_m of every learner.
        """
        anchors = self._check_anchors(anchors)
        log_prob, observations = self._log_prob_function(batch)  # observations preprocessed once for both passes
        weights = self._importance_weights(batch, anchors, log_prob, observations)
        names = [name for name, _ in self.policy.named_parameters()]

        def per_weighting(p: dict[str, th.Tensor], obs: Any, actions: th.Tensor, w: th.Tensor) -> th.Tensor:
            _, pullback = vjp(lambda q: log_prob(q, obs, actions), p)
            grads = pullback(w)[0]
            return th.cat([grads[name].reshape(-1) for name in names])

        def per_group(p: dict[str, th.Tensor], obs: Any, actions: th.Tensor, w: th.Tensor) -> th.Tensor:
            return vmap(per_weighting, in_dims=(0, None, None, 0))(p, obs, actions, w)

        grads = vmap(per_group)(self._anchored_parameters(batch, anchors), observations, batch.actions, weights)
        return self._per_learner(grads, batch)[0]

    def apply_uploads(self, uploads: Uploads, learning_rate: float) -> RoundResult:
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
        for m in np.flatnonzero(uploaded):
            if not bool(th.isfinite(innovations[m]).all()):
                raise NonFiniteError("gradient", k, int(m), detail="its uploaded innovation")
        mask = th.as_tensor(uploaded, device=self._lagged_gradients.device)
        lagged = self._lagged_gradients.clone()
        lagged[mask] = lagged[mask] + innovations[mask]
        aggregate = lagged.sum(dim=0)  # ∇̂^k = Σ_m ∇̂_m(θ̂_m^k)
        theta = self.parameter_vector()
        step_sq_norm = self._step(aggregate, k)  # raises, restoring θ and the optimizer, if the step is not finite
        self._lagged_gradients = lagged
        # θ̂_m = θ^k for the learners in M^k: the controller knows it without being told
        self._anchor_parameters[mask] = theta.to(self._anchor_parameters.dtype)
        self.rule.observe_round(uploaded, step_sq_norm, float(learning_rate**2 * (aggregate.double() ** 2).sum()))
        self._n_updates += 1
        self.communication.record(uploaded, self.num_timesteps, uploads.mean_return)
        self._log_round(uploads, learning_rate, float(aggregate.norm()))
        return RoundResult(k, uploaded, step_sq_norm, float(aggregate.norm()))

    def _step(self, direction: th.Tensor, iteration: int) -> float:
        """One optimizer step along ``direction`` (a loss gradient); ‖θ^{k+1} − θ^k‖². A non-finite result is
        undone (θ and the optimizer's state restored) and raised."""
        params = list(self.policy.parameters())
        before = th.nn.utils.parameters_to_vector(params).detach().clone()
        saved_state = {id(p): {key: (value.clone() if th.is_tensor(value) else value)
                               for key, value in self.policy.optimizer.state[p].items()} for p in params}
        self.policy.optimizer.zero_grad(set_to_none=True)
        offset = 0
        for p in params:
            p.grad = direction[offset : offset + p.numel()].reshape(p.shape).to(p.dtype).clone()
            offset += p.numel()
        try:
            self.policy.optimizer.step()
            overflow = False
        except (RuntimeError, OverflowError) as error:
            if "overflow" not in str(error):  # only an overflow is a non-finite step; anything else is a real error
                raise
            overflow = True  # e.g. Adam: "value cannot be converted to type float without overflow"
        self.policy.optimizer.zero_grad(set_to_none=True)
        after = th.nn.utils.parameters_to_vector(params).detach()
        step_sq_norm = float("inf") if overflow else float(((after - before) ** 2).sum())
        if not np.isfinite(step_sq_norm):
            with th.no_grad():
                th.nn.utils.vector_to_parameters(before, params)
            for p in params:
                self.policy.optimizer.state[p] = saved_state[id(p)]
            raise NonFiniteError("step", iteration, detail="θ^{k+1} would not be finite (stepsize too large?)")
        return step_sq_norm

    def _log_round(self, uploads: Uploads, learning_rate: float, grad_norm: float) -> None:
        ledger = self.communication
        silent = ledger.iterations_since_any_upload()
        reported = ~np.isnan(uploads.innovation_sq)
        innovation_sq = uploads.innovation_sq[reported]
        threshold = uploads.threshold[reported]
        finite_threshold = threshold[np.isfinite(threshold)]
        if silent == SILENT_ITERATIONS_WARNING and len(innovation_sq):
            advice = ("lower sigma2_coef or use a number for sigma2" if self.per_episode_gradients
                      else "lower xi or D")
            warnings.warn(
                f"No learner has uploaded for {silent} iterations: θ moves along a stale aggregate. The rule's "
                f"threshold (mean {np.mean(finite_threshold) if len(finite_threshold) else np.inf:.3g}) exceeds "
                f"every innovation (max {innovation_sq.max():.3g}); {advice}.",
                stacklevel=find_user_stacklevel(),
            )
        record = self.logger.record
        record("train/n_updates", self._n_updates, exclude="tensorboard")
        record("train/learning_rate", learning_rate)
        record("train/grad_norm", grad_norm)
        record("train/innovation_sq_mean", float(innovation_sq.mean()) if len(innovation_sq) else float("nan"))
        record("train/trigger_rhs", float(finite_threshold.mean()) if len(finite_threshold) else 0.0)
        if uploads.sigma2 is not None:
            record("train/sigma2_mean", float(np.nanmean(uploads.sigma2)) if reported.any() else float("nan"))
        record("train/learner_return_mean", uploads.mean_return)
        record("comm/uploads", int(np.sum(uploads.uploaded)))
        record("comm/total_uploads", ledger.total_uploads)
        record("comm/upload_fraction", ledger.upload_fraction)
        record("comm/bytes_uploaded", ledger.bytes_uploaded)
        record("comm/silent_iterations", silent)
        staleness = ledger.staleness
        for m, count in enumerate(ledger.uploads_per_learner):
            record(f"comm/learner_{m}/uploads", int(count))
            if uploads.forced is not None:
                record(f"comm/learner_{m}/forced", int(uploads.forced[m]))
            record(f"comm/learner_{m}/staleness", int(staleness[m]))
            if not np.isnan(uploads.innovation_sq[m]):
                record(f"train/learner_{m}/innovation_sq", float(uploads.innovation_sq[m]))
                if np.isfinite(uploads.threshold[m]):
                    record(f"train/learner_{m}/threshold", float(uploads.threshold[m]))


class _LogProb(th.nn.Module):
    """``forward(obs, actions) = log π(actions | obs)`` as the setting defines it, for ``functional_call``."""

    def __init__(self, policy: BasePolicy, log_prob: Any) -> None:
        super().__init__()
        self.policy = policy
        self.log_prob = log_prob

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return self.log_prob(self.policy, obs, actions)


def _observation_arrays(observations: Any) -> list[tuple[str, np.ndarray]]:
    values = observations.values() if isinstance(observations, dict) else [observations]
    return [("observation", np.asarray(v)) for v in values]


BASELINES = ("none", "leave_one_out", "critic")


def baseline_kind(baseline: bool | str) -> str:
    """The baseline option as one of :data:`BASELINES` (``False`` is ``"none"``, ``True`` ``"leave_one_out"``)."""
    if isinstance(baseline, (bool, np.bool_)):
        return "leave_one_out" if baseline else "none"
    if baseline not in BASELINES:
        raise ValueError(f"baseline={short(baseline)} is invalid: allowed values are True, False, "
                         f"{', '.join(repr(b) for b in BASELINES)}")
    return baseline


def _pettingzoo_conversion(env: Any) -> str | None:
    """The class name of a VecEnv layer made by SuperSuit or PettingZoo (agents flattened into sub-envs), if any."""
    layer, seen = env, 0
    while layer is not None and seen < 32:
        module = type(layer).__module__ or ""
        if module.startswith(("supersuit", "pettingzoo")):
            return type(layer).__name__
        layer, seen = getattr(layer, "venv", None), seen + 1
    return None


def preprocess_groups(policy: ActorPolicy, observations: Any) -> Any:
    """``policy.preprocess`` on ``(G, L, ...)`` groups of observations (SB3 preprocesses ``(batch, ...)``)."""

    def one(obs: th.Tensor, space: spaces.Space) -> th.Tensor:
        groups, length = obs.shape[:2]
        flat = obs.reshape(groups * length, *space.shape)
        out = preprocess_obs(flat, space, normalize_images=policy.normalize_images)
        return out.reshape(groups, length, *out.shape[1:])

    if isinstance(observations, dict):
        return {key: one(value, policy.observation_space[key]) for key, value in observations.items()}
    return one(observations, policy.observation_space)


def find_user_stacklevel() -> int:
    """The ``stacklevel`` that makes a warning raised by the caller point at the first frame outside sb3_lapg and
    stable_baselines3 (the user's code)."""
    frame, level = sys._getframe(1), 1  # the caller of this function, i.e. the frame that calls warnings.warn
    while frame is not None and frame.f_globals.get("__name__", "").startswith(("sb3_lapg", "stable_baselines3")):
        frame, level = frame.f_back, level + 1
    return level


__all__ = ["AggregatedPolicyGradient", "LearnerStepResult", "RoundResult", "Uploads"]
