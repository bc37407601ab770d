"""LAPG: Lazily Aggregated Policy Gradient (Algorithm 2 of the paper)."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_lapg.common.adaptive_rule import ADAPTIVE_HYPERPARAMETERS, trigger_rule
from sb3_lapg.common.base_class import AggregatedPolicyGradient, rule_hyperparameter
from sb3_lapg.common.estimators import Estimator
from sb3_lapg.common.rules import CommunicationRule


class LAPG(AggregatedPolicyGradient):
    """Lazily Aggregated Policy Gradient.

    Paper: https://arxiv.org/abs/1812.03239 (T. Chen, K. Zhang, G. B. Giannakis, T. Başar, "Communication-Efficient
    Policy Gradient Methods for Distributed Reinforcement Learning", IEEE Transactions on Control of Network Systems,
    2021).

    A controller and M learners. At iteration k every learner m computes its mini-batch policy gradient
    ∇̂_m = ∇̂_{N,T} L_m(θ^k) of its own discounted loss L_m (eq. (9)), and uploads the innovation
    δ∇_m^k = ∇̂_m − ∇̂_m(θ̂_m^{k−1}) only when the LAPG condition (eq. (15)) holds:

        ‖δ∇_m^k‖² ≥ ξ/(α²M²) Σ_{d=1..D} ‖θ^{k+1−d} − θ^{k−d}‖² + c_σ σ²_m.

    The controller steps along the lagged aggregate, θ^{k+1} = θ^k − α Σ_m ∇̂_m(θ̂_m^k) (eqs. (11)–(12)), reusing
    the stale gradients of the learners that stayed silent. Every learner uploads at the first iteration.
    The paper's rule is ``innovation="stale", upload="fresh"`` (and ``movement="step"`` with its heavy-ball SGD, the
    ``*-paper`` config entries). The defaults, chosen by the Pareto sweep of ``docs/benchmarks.md``, test the
    innovation on the current batch (``innovation="same_sample"``) and upload the mean of a learner's gradients since
    its last upload (``upload="window_mean"``): at the paper's N = 10 the gradients are mostly noise, which the two
    average out (what they save, measured against the paper's rule: ``docs/benchmarks.md``, the Pareto sweep).
    Learners are the sub-envs of the VecEnv (parallel RL) or, with an agent-grouped VecEnv and
    ``"MultiAgentPolicy"``, the agents (multi-agent RL, eq. (3)). Uploads are recorded in ``model.communication``.

    Paper symbols ↔ arguments: M = number of learners (``model.n_learners``); α = ``learning_rate``;
    N·T ≈ ``n_steps`` (N whole episodes of at most T steps; T is the env's time limit); γ = ``gamma``; D = ``D``;
    ξ = ``xi``; σ²_m = ``sigma2``; c_σ (the constant 6 of eq. (15)) = ``sigma2_coef``; ℓ_m = −(learner m's reward).

    :param policy: the policy model (``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``,
        ``"MultiAgentPolicy"``, or a class)
    :param env: the environment: a VecEnv whose sub-envs are the learners, or a registered env id (then ``n_envs``
        copies are made with ``make_vec_env``)
    :param learning_rate: the stepsize α (a float or a schedule of the remaining progress). The default 3e-3 is
        chosen for the default Adam optimizer (docs/benchmarks.md); with SGD a stepsize only has meaning relative to
        the reward scale (the paper's 0.01 with rewards × 0.3 is the same run as 0.003)
    :param n_steps: about this many steps per learner per iteration, in whole episodes (N·T, default 500); with
        ``n_episodes=None`` exactly this many, the trailing episode cut by the rollout dropped
    :param gamma: the discount factor γ of the losses
    :param estimator: ``"gpomdp"`` (G(PO)MDP, eq. (9)) or ``"reinforce"``
    :param baseline: a baseline subtracted from each weight, local to the learner, unbiased, not in the paper:
        ``"critic"`` (default: learner m's own value function V_m of its own loss and of the time step,
        ``γ^τ V_m(s_τ, τ)``, fitted by learner m after each iteration and used from the next: never uploaded),
        ``True``/``"leave_one_out"`` (the mean loss-to-go of the learner's other episodes at the same step) or
        ``False``/``"none"`` (the paper's estimator)
    :param critic_kwargs: with ``baseline="critic"``: ``net_arch`` (default ``[64, 64]``), ``learning_rate``
        (Adam, default 1e-3), ``n_epochs`` (full-batch steps per iteration, default 10), ``activation_fn``,
        ``time_feature`` (default ``True``: τ / horizon is an input), ``time_left`` (default ``True``: V_m is the
        discounted number of steps left times the network's output), ``loss_feature`` (default ``True``: the loss
        received on the step into s_τ is an input), ``leave_one_out`` (default ``True``: then the leave-one-out
        mean of the residuals) and ``horizon`` (default: the env's episode cap, ``spec.max_episode_steps`` or
        ``max_cycles``, else ``n_steps``)
    :param D: D, the number of past parameter differences in the LAPG condition
    :param xi: ξ, the weight of the parameter-movement term; ``None`` means 1/D (the paper's choice)
    :param sigma2: σ²_m: a number used for every learner, or ``"batch"`` for an on-the-fly estimate of the variance
        of each learner's mini-batch mean from its per-episode gradients (the paper's literal rule; costs one
        backward pass per episode). The default 0 is the LAG rule: see ``docs/benchmarks.md`` for why
    :param sigma2_coef: c_σ, the coefficient of σ²_m (6 in the paper)
    :param movement: the movement term of eq. (15): ``"gradient"`` (default: ‖α ∇̂^{k−d}‖², the plain gradient step
        of the derivation, Δθ = −α∇̂, whatever the optimizer does with it) or ``"step"`` (‖θ^{k+1−d} − θ^{k−d}‖², the
        paper's literal term; with heavy-ball SGD it includes the momentum, with Adam it no longer scales with the
        gradients). Not in the paper as an option
    :param max_staleness: D̄, a bound on staleness (the clock rule of LAQ/LASG): a learner that has been silent for
        D̄ iterations uploads whatever its innovation. ``None`` (default): no bound, the paper's rule
    :param innovation: what ∇̂_m(θ^k) is compared with in the test of eq. (15). ``"stale"`` (the paper's):
        ∇̂_m(θ̂_m), the gradient learner m last uploaded, computed on an older batch. ``"same_sample"`` (default,
        chosen by the sweep of ``docs/benchmarks.md``; the policy-gradient analogue of LASG's same-sample rule, not
        in the paper): ∇̂_m^IS(θ̂_m), the gradient at θ̂_m (the parameters at m's last upload, which m knows)
        estimated from the current batch with importance weights ρ_{0:t} = Π_{τ≤t} π(a_τ|s_τ; θ̂_m)/π(a_τ|s_τ; θ^k)
        (G(PO)MDP: per decision; REINFORCE: the whole episode's), so the two gradients share the batch's sampling
        noise, which largely cancels in ‖∇̂_m(θ^k) − ∇̂_m^IS(θ̂_m)‖². Only the test changes, not what is uploaded
        (``upload``), so the messages and their sizes are those of ``"stale"``. It costs one batched vjp (and two
        forward passes) per iteration over the learners' parameter sets; no extra samples. A baseline enters as
        −ρ_{0:τ} b_τ (G(PO)MDP) or inside the whole-episode weight (REINFORCE), and keeps the estimate unbiased; in
        the multi-agent setting learner m's ratios are those of the joint policy. The logged
        ``train/innovation_sq`` is then the same-sample quantity
    :param is_clip: with ``innovation="same_sample"``: c ≥ 1, the truncation min(ρ_{0:t}, c) of the importance
        ratios (as truncated SVRPG-style estimators do), which bounds the variance at the price of a bias (measured
        against enumeration in ``tests/test_same_sample.py``). ``None`` (default) or ``inf``: no truncation,
        unbiased
    :param upload: what learner m uploads, as the innovation relative to the controller's copy ∇̂_m(θ̂_m):
        ``"fresh"`` (the paper's): its mini-batch gradient of this iteration, δ∇_m^k = ∇̂_m(θ^k) − ∇̂_m(θ̂_m).
        ``"window_mean"`` (default, chosen by the sweep of ``docs/benchmarks.md``; not in the paper): the mean
        ḡ_m = (1/s) Σ_{j=k−s+1..k} ∇̂_m(θ^j) of its gradients over the s iterations since its last upload,
        δ∇_m^k = ḡ_m − ∇̂_m(θ̂_m). A silent learner's batches then still count, and the stale gradient the
        controller keeps for it averages s batches' noise instead of freezing one batch's. Each ∇̂_m(θ^j) is
        unbiased for ∇L_m(θ^j), so ḡ_m is unbiased for the window's mean gradient (a delayed gradient, as a stale
        one is). The learner keeps the running sum and s locally (saved with the model; in
        :mod:`sb3_lapg.torchrun` sent with its checkpoint state). With ``innovation="stale"`` the test is on the
        upload itself, ‖ḡ_m − ∇̂_m(θ̂_m)‖² (whose noise shrinks as the window grows: combine it with
        ``max_staleness``); with ``"same_sample"`` the test is unchanged. Messages and their sizes are those of
        ``"fresh"``
    :param trigger: the rule kind. ``"fixed"`` (default): the LAPG condition above with a fixed ξ
        (:class:`~sb3_lapg.common.rules.LAPGCondition`; the paper's rule with ``innovation="stale"``,
        ``upload="fresh"``, ``movement="step"``). ``"adaptive"`` (not in the paper): the same condition with ξ^k set
        online by the controller so that the uploads spend a budget ``upload_budget`` of plain PG's, the learners with
        the largest innovation relative to the movement term first, and staleness bounded by ``max_staleness``
        (default 4M) (:class:`~sb3_lapg.common.adaptive_rule.AdaptiveLAPG`; derivation in ``docs/algorithms.md``)
    :param upload_budget: with ``trigger="adaptive"``: ρ, the fraction of plain PG's uploads the learners may make
        after iteration 1, in (0, 1] (``None``: 1/(2M))
    :param xi_max: with ``trigger="adaptive"``: a cap on ξ^k (``None``: none; ≤ 1/(3D) keeps Theorem 1's condition)
    :param upload_codec: how an upload is encoded (:mod:`sb3_lapg.common.codecs`): ``"none"`` (default: float32,
        4P bytes, the paper's), ``"fp16"`` (4 + 2P bytes), ``"int8"`` (4 + P) or ``"int4"`` (4 + ⌈P/2⌉), each
        with a per-upload scale. The test is on the decoded innovation, the one the controller receives (with
        ``innovation="same_sample"`` the test stays on the same-sample difference). Not in the paper (LAQ's)
    :param codec_rounding: ``"stochastic"`` (default: unbiased) or ``"deterministic"`` (to nearest), for int8/int4
    :param error_feedback: with a codec: ``True`` (default) encodes the innovation relative to the controller's copy,
        so each upload carries the quantisation error of the earlier ones; ``False`` drops it (the errors add up).
        Each learner keeps its residual (what the controller's copy lacks of its last upload) as local state
    :param setting: ``"auto"`` (multi-agent for ``MultiAgentPolicy`` on an agent-grouped VecEnv, else parallel:
        ``MlpPolicy`` on an agent-grouped VecEnv makes every agent a learner sharing θ), ``"parallel"`` or
        ``"multi_agent"``
    :param n_envs: number of learners M when ``env`` is an env id (default 5)
    :param n_episodes: how many whole episodes each sub-env collects per iteration, fixed before the iteration so
        that every baseline stays unbiased (docs/algorithms.md, Whole episodes). ``"auto"`` (default):
        N = n_steps / (the sub-env's mean episode length in the last iteration), rounded down, at least 1 (at the first
        iteration n_steps // T); the rollout buffer grows as far as the episodes need, up to N·T. An integer N:
        exactly N, as the paper samples N episodes, ``n_steps`` then the cap. ``None``: a fixed ``n_steps`` per
        sub-env, the trailing cut episode dropped (the default before; biased, its expectation depends on which
        episodes the cut drops). In the multi-agent setting a sub-env's episodes are its world copy's, so learner m
        gets N episodes per copy
    :param max_grad_norm: the controller's step direction ∇̂^k = Σ_m ∇̂_m(θ̂_m) is rescaled to this norm when it is
        longer, before the optimizer's step (SB3's gradient clipping, applied to the aggregate). The learners'
        gradients, the lagged gradients, the innovations and the left-hand side of eq. (15) are unclipped; the rule's
        movement term sees the step actually taken (‖θ^{k+1} − θ^k‖², or α²‖clipped ∇̂^k‖² with
        ``movement="gradient"``); ``train/grad_norm`` logs the unclipped norm. Default ``inf``: no clipping, the
        paper's step (SB3's A2C uses 0.5)
    :param ent_coef: only 0 (the default) is accepted: the estimators are unbiased for the return's gradient, and an
        entropy bonus would change what the innovations and eq. (15) measure; any other value is a one-line error
    :param stats_window_size: window size for the rollout logging (episodes)
    :param tensorboard_log: the log location for TensorBoard (if None, no logging)
    :param policy_kwargs: additional arguments for the policy; the default optimizer is Adam (the paper's Section V
        uses heavy-ball SGD with momentum 0.6: ``optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6)``,
        as the ``*-paper`` config entries set it)
    :param verbose: verbosity level: 0 no output, 1 info, 2 debug
    :param seed: seed for the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    @property
    def rule_class(self) -> type[CommunicationRule]:  # type: ignore[override]
        """The rule kind ``trigger`` names (:data:`sb3_lapg.common.adaptive_rule.TRIGGERS`)."""
        return trigger_rule(self.__dict__.get("trigger", "fixed"))

    # the rule's hyper-parameters, one source of truth: reading or setting model.xi reads or sets model.rule.xi
    D = rule_hyperparameter("D", "D, the number of past parameter differences in the LAPG condition.")
    xi = rule_hyperparameter("xi", "ξ, the weight of the parameter-movement term (1/D when constructed with None).")
    sigma2 = rule_hyperparameter("sigma2", "σ²_m: a number, or ``\"batch\"`` (on-the-fly estimate).")
    sigma2_coef = rule_hyperparameter("sigma2_coef", "c_σ, the coefficient of σ²_m.")
    movement = rule_hyperparameter("movement", "The movement term of eq. (15): ``\"gradient\"`` or ``\"step\"``.")
    max_staleness = rule_hyperparameter("max_staleness", "D̄, the bound on staleness (``None``: none).")
    innovation = rule_hyperparameter("innovation", "``\"same_sample\"`` or ``\"stale\"`` (eq. (15)'s).")
    is_clip = rule_hyperparameter("is_clip", "The truncation c of the importance ratios (``None``: none).")
    upload = rule_hyperparameter("upload", "``\"window_mean\"`` or ``\"fresh\"`` (the paper's).")
    upload_budget = rule_hyperparameter("upload_budget", "ρ, the adaptive trigger's upload budget (``None``: 1/(2M)).")
    xi_max = rule_hyperparameter("xi_max", "The adaptive trigger's cap on ξ^k (``None``: none).")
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
        D: int = 10,
        xi: float | None = None,
        sigma2: float | str = 0.0,
        sigma2_coef: float = 6.0,
        movement: str = "gradient",
        max_staleness: int | None = None,
        innovation: str = "same_sample",
        is_clip: float | None = None,
        upload: str = "window_mean",
        trigger: str = "fixed",
        upload_budget: float | None = None,
        xi_max: float | None = None,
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
        self.trigger = trigger
        rule_class = trigger_rule(trigger)
        self._rule_kwargs = dict(D=D, xi=xi, sigma2=sigma2, sigma2_coef=sigma2_coef, movement=movement,
                                 max_staleness=max_staleness, innovation=innovation, is_clip=is_clip, upload=upload,
                                 upload_codec=upload_codec, codec_rounding=codec_rounding,
                                 error_feedback=error_feedback)
        for name, value in (("upload_budget", upload_budget), ("xi_max", xi_max)):
            if name in rule_class.HYPERPARAMETERS:
                self._rule_kwargs[name] = value
            elif value is not None:
                raise ValueError(f"{name}={value!r} applies only with trigger='adaptive' (got trigger={trigger!r}); "
                                 f"drop {name}")
        assert set(ADAPTIVE_HYPERPARAMETERS) <= set(trigger_rule("adaptive").HYPERPARAMETERS)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            gamma=gamma,
            estimator=estimator,
            baseline=baseline,
            critic_kwargs=critic_kwargs,
            setting=setting,
            n_envs=n_envs,
            n_episodes=n_episodes,
            max_grad_norm=max_grad_norm,
            ent_coef=ent_coef,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )
