"""The rule's hyper-parameters as algorithm attributes (:func:`rule_hyperparameter`), and what an algorithm keeps
besides θ, in the form files and the torchrun runner carry it: the lazy state in
``pytorch_variables.pth`` (lagged gradients, anchors, the rule's windows), the rule's hyper-parameters as plain saved
values, and each learner's local state (its critic, the rule's window) as one float64 vector. A mixin of
:class:`~sb3_lapg.common.base_class.AggregatedPolicyGradient`, whose attributes it reads."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.type_aliases import GymEnv

from sb3_lapg.common.critics import LocalCritics, resolve_critic_kwargs
from sb3_lapg.common.horizon import episode_horizon
from sb3_lapg.common.legacy import FILE_VERSION
from sb3_lapg.common.model_file import check_loaded_model, file_label, read_safely
from sb3_lapg.common.train_mode import check_per_episode_gradients
from sb3_lapg.limits import MAX_N_STEPS
from sb3_lapg.validation import short


def rule_hyperparameter(name: str, doc: str = "") -> property:
    """An algorithm attribute that IS the rule's hyper-parameter ``name``: reading it reads ``model.rule``, setting it
    sets (and validates) it there, so the two can never disagree. Before the rule is built (in the constructor),
    the value waits in the algorithm's pending hyper-parameters."""

    def get(self: Any) -> Any:
        rule = self.__dict__.get("rule")
        return getattr(rule, name) if rule is not None else self._rule_kwargs[name]

    def set_(self: Any, value: Any) -> None:
        rule = self.__dict__.get("rule")
        if rule is None:
            self._rule_kwargs = self.rule_class.validate({**self._rule_kwargs, name: value})
        else:
            ledger = self.__dict__.get("communication")
            previous = getattr(rule, name)
            rule.configure(trained=ledger is not None and ledger.n_iterations > 0, **{name: value})
            policy = self.__dict__.get("policy")
            if policy is not None:
                try:  # the constructor's check of the policy's layers, for the new value
                    check_per_episode_gradients(policy, rule.per_episode_gradients)
                except ValueError:
                    rule.configure(**{name: previous})
                    raise

    return property(get, set_, doc=doc or f"The rule's ``{name}`` (``model.rule.{name}``).")


def _algorithm_classes() -> list[type]:
    found, todo = [], [ModelState]
    while todo:
        cls = todo.pop()
        found.append(cls)
        todo.extend(cls.__subclasses__())
    return found


class ModelState:
    """Loading and saving, the rule and the critics built from saved values, θ and the lazy state as vectors, and
    the learners' local state (see the module)."""

    def _setup_rule(self, loading_trained: bool) -> None:
        """Build the rule from its hyper-parameters. On load, SB3 has put the file's values (with any
        ``custom_objects`` or ``load`` keyword in their place) into ``__dict__``, and the file's rule into
        ``self.rule``: the new rule takes the values and the file rule's memory, so nothing can disagree."""
        saved = {name: self.__dict__.pop(name) for name in self.rule_class.HYPERPARAMETERS if name in self.__dict__}
        previous = self.rule
        if previous is not None and not isinstance(previous, self.rule_class):
            owner = next((c.__name__ for c in _algorithm_classes() if c.__dict__.get("rule_class") is type(previous)),
                         None)
            hint = f"; it is a {owner} model: load it with {owner}.load" if owner else ""
            raise ValueError(f"the file's rule is a {type(previous).__name__}, not the {self.rule_class.__name__} of "
                             f"{type(self).__name__}{hint}")
        known = previous.hyperparameters() if previous is not None else self._rule_kwargs
        self._rule_kwargs = self.rule_class.validate({**known, **saved})
        self.rule = None
        rule = self.rule_class(self.n_learners, **self._rule_kwargs)
        if previous is not None:
            rule.load_memory_from(previous)
        # NaN marks "not restored yet": load() checks that pytorch_variables.pth filled the windows in
        rule.attach(self.n_params, self.n_learners, self.device, fill=float("nan") if loading_trained else 0.0)
        self.rule = rule

    def _setup_critics(self) -> None:
        resolved = resolve_critic_kwargs(self.critic_kwargs)
        if getattr(self, "critic_horizon", None) is None:  # fixed at the first set-up, saved with the model
            self.critic_horizon = resolved.pop("horizon", None) or episode_horizon(self.env, self.n_steps)
            # saved with the model, so that a later default cannot change a loaded critic's parametrisation
            self.critic_kwargs = {**(self.critic_kwargs or {}),
                                  **{k: resolved[k] for k in ("time_left", "loss_feature")}}
        resolved["horizon"] = self.critic_horizon
        self.critics = LocalCritics(self.n_learners, self.observation_space, gamma=self.gamma,
                                    **resolved).to(self.device)

    @classmethod
    def load(cls, path: Any, env: GymEnv | None = None, device: th.device | str = "auto",
             custom_objects: dict[str, Any] | None = None, print_system_info: bool = False,
             force_reset: bool = True, trusted: bool = False, **kwargs: Any) -> Any:
        """SB3's ``load``, without running code from the file, refusing a file of the other algorithm class, a
        corrupt one, or one that lost its lazy state (``ValueError``, one line naming the file and the field).

        The rule's hyper-parameters may be replaced as any saved value (``custom_objects={"xi": 0.5}`` or
        ``xi=0.5``); the rule is built from them, so it decides with the new value.
        ``env`` may have another number of learners than the model was trained with (to predict or evaluate, e.g.
        on one env); continuing to train then needs the original learners, which :meth:`learn` checks.

        :param trusted: ``False`` (the default): the file's pickled entries are rebuilt with an allow-list of the
            types this package writes (:mod:`sb3_lapg.common.model_file`) and a file that needs anything else is
            refused. ``True``: unpickle them as SB3 does, which runs whatever code the file holds; only for a file
            from a source you trust (see docs/security.md).
        """
        if not isinstance(trusted, bool):
            raise ValueError(f"trusted must be True or False; got {short(trusted)}")
        if not trusted:
            custom_objects = read_safely(path, custom_objects)
        name = file_label(path)
        try:
            model = super().load(path, env=env, device=device, custom_objects=custom_objects,
                                 print_system_info=print_system_info, force_reset=force_reset, **kwargs)
        except (RuntimeError, KeyError, TypeError, AttributeError, AssertionError, IndexError) as error:
            # what SB3 and torch raise for a file whose entries have the wrong shape, type or keys
            first = " ".join(str(error).split()[:40]) or type(error).__name__
            raise ValueError(f"{name} is not a valid {cls.__name__} file ({type(error).__name__}: {first[:300]})"
                             ) from None
        except ValueError as error:
            message = " ".join(str(error).split())
            raise ValueError(message if name in message else f"{message} (in {name})") from None
        check_loaded_model(model, name)
        return model

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        """SB3's ``save``; the rule's hyper-parameters are written as plain values beside the rest (readable, and
        replaceable on load by ``custom_objects``)."""
        values = {**self.rule.hyperparameters(), "file_version": FILE_VERSION}
        self.__dict__.update(values)  # where SB3 reads what it saves; the properties shadow these meanwhile
        try:
            super().save(path, exclude=exclude, include=include)
        finally:
            for name in values:
                self.__dict__.pop(name, None)

    # The names model files give the learners' windows (pytorch_variables.pth). Files of earlier releases hold one
    # for every model, DistPG's and the fresh upload's included (all zeros): it is read into a throwaway tensor.
    @property
    def _window_sum(self) -> th.Tensor:
        window = self.rule.window if self.rule is not None else None
        return window.sum if window is not None else th.zeros(0, dtype=th.float64)

    @property
    def _window_count(self) -> th.Tensor:
        window = self.rule.window if self.rule is not None else None
        return window.count if window is not None else th.zeros(0, dtype=th.float64)

    # the learners' quantisation residuals and rounding counts (an upload_codec other than "none")
    @property
    def _codec_residual(self) -> th.Tensor:
        state = self.rule.codec_state if self.rule is not None else None
        return state.residual if state is not None else th.zeros(0, dtype=th.float64)

    @property
    def _codec_encoded(self) -> th.Tensor:
        state = self.rule.codec_state if self.rule is not None else None
        return state.encoded if state is not None else th.zeros(0, dtype=th.float64)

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
        variables = [*variables, "_lagged_gradients", "_anchor_parameters"]
        if self.rule.window is not None:
            variables += ["_window_sum", "_window_count"]
        if self.rule.codec_state is not None:
            variables += ["_codec_residual", "_codec_encoded"]
        if self.learner_local_states.numel() > 0:
            variables.append("learner_local_states")
        return state_dicts, variables

    def _excluded_save_params(self) -> list[str]:
        # learner_local_states travels in pytorch_variables.pth (when not empty), never as pickled data
        return [*super()._excluded_save_params(), "_setting", "_warned", "learner_local_states", "_rule_kwargs"]

    # ------------------------------------------------------------------------------- learner-local state
    # What a learner keeps that the controller does not know: its critic V_m with its Adam state, and the rule's
    # local state (with upload="window_mean" its window, Σ_j ∇̂_m(θ^j) and s). One flat float64 vector per learner,
    # so that sb3_lapg.torchrun can carry it to a checkpoint and back as plain numbers (never a pickle).
    @property
    def _critic_state_size(self) -> int:
        return self.critics.member_state_size if self.critics is not None else 0

    @property
    def _sampler_state_size(self) -> int:
        return 1 if self.n_episodes == "auto" else 0

    @property
    def local_state_size(self) -> int:
        """S, the length of one learner's :meth:`local_state_vector` (0: the learners keep nothing of their own)."""
        return self._critic_state_size + self.rule.local_state_size + self._sampler_state_size

    def local_state_vector(self, member: int = 0) -> th.Tensor:
        """Learner ``member``'s local state, float64 ``(S,)`` on the CPU (a copy): its critic's
        :meth:`~sb3_lapg.common.critics.LocalCritics.state_vector`, then the rule's
        :meth:`~sb3_lapg.common.rules.CommunicationRule.local_state` (its window sum and count), then with
        ``n_episodes="auto"`` the mean episode length that sizes its next rollout (0: none measured yet)."""
        parts = [] if self.critics is None else [self.critics.state_vector(member)]
        parts.append(self.rule.local_state(member))
        if self._sampler_state_size:
            lengths = self.episode_lengths
            parts.append(th.tensor([lengths[member] if lengths is not None else 0.0], dtype=th.float64))
        return th.cat(parts)

    def check_local_state(self, vector: th.Tensor) -> None:
        """Raise ``ValueError`` unless ``vector`` can be one learner's :meth:`local_state_vector`: float64 ``(S,)``,
        finite, a valid critic state, a valid rule state (a window count that is an integer in [0, 2**53])."""
        size = self.local_state_size
        if not isinstance(vector, th.Tensor) or vector.dtype != th.float64 or tuple(vector.shape) != (size,):
            shape = tuple(vector.shape) if isinstance(vector, th.Tensor) else type(vector).__name__
            raise ValueError(f"a learner's local state must be a float64 vector of shape ({size},); got {shape} "
                             f"{getattr(vector, 'dtype', None)}")
        if not bool(th.isfinite(vector).all()):
            raise ValueError(f"the learner's local state has {int((~th.isfinite(vector)).sum())} non-finite value(s)")
        critic, rule_end = self._critic_state_size, self._critic_state_size + self.rule.local_state_size
        if self.critics is not None:
            self.critics.check_state_vector(vector[:critic].clone())
        self.rule.check_local_state(vector[critic:rule_end])
        if self._sampler_state_size and not (0.0 <= float(vector[rule_end]) <= MAX_N_STEPS):
            raise ValueError(f"the learner's mean episode length {float(vector[rule_end])} is not in [0, "
                             f"{MAX_N_STEPS}]")

    def load_local_state(self, vector: th.Tensor, member: int = 0) -> None:
        """Set learner ``member``'s local state from a :meth:`local_state_vector` (checked first: nothing changes
        when it is invalid)."""
        self.check_local_state(vector)
        critic, rule_end = self._critic_state_size, self._critic_state_size + self.rule.local_state_size
        if self.critics is not None:
            self.critics.load_state_vector(vector[:critic].clone(), member)
        self.rule.load_local_state(vector[critic:rule_end], member)
        if self._sampler_state_size:
            lengths = list(self.episode_lengths or [0.0] * self.env.num_envs)
            lengths[member] = float(vector[rule_end])
            self.episode_lengths = lengths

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
