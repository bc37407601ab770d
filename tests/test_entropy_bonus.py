"""The entropy bonus (``ent_coef`` = c ≠ 0) is exactly the documented quantity (docs/algorithms.md, Entropy bonus).

Learner m's gradient estimate becomes ∇̂_m − c·Ĥ'_m with

    Ĥ'_m = (1/N_m) Σ_i Σ_t γ^t ∇_θ H(π_θ(·|s_{i,t})),            the states held fixed (the pathwise term),

and at the anchor θ̂ of the same-sample innovation (states sampled under θ^k)

    Ĥ'^IS_m = (1/N_m) Σ_i Σ_t ρ_{i,0:t−1} γ^t ∇_θ H(π_θ̂(·|s_{i,t})),  ρ_{0:t−1} the ratio of the actions before s_t.

The expectation of the package's estimator over every rollout its sampler can produce (``tests/enumeration.py``:
the package's own ``collect_round`` and ``learner_batch`` on every path) is compared with an independent
computation: E[Ĥ'] = Σ_t γ^t Σ_s d_t(s) ∇H_θ(s), d_t(s) the probability that an episode is still running at step t
in state s, from the MDP's own matrices (ρ, the transitions, the end probabilities) and π_θ; ∇H by autograd of the
analytic entropy −Σ_a π log π. Then E[estimate] = ∇L(θ) − c·E[Ĥ'] at θ and ∇L(θ̂) − c·E_θ̂[Ĥ'] at θ̂, to 1e-12.
The package's gradient functions (``gradients.learner_gradients`` and ``same_sample_gradients``, the ones
``learner_step`` and the torchrun learners call) are checked against the float64 contraction of the batch's
weights on the enumerated batches (float32 rounding). Multi-agent: learner m's bonus is its own agent's entropy.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common import gradients
from sb3_lapg.common.estimators import entropy_importance_weights, importance_weights, steps_in_episode
from sb3_lapg.wrappers import AgentVecEnv
from tests.enumeration import (
    GAMMA,
    NEXT,
    QUIT,
    QUIT2,
    RHO,
    T2,
    Holder,
    ScriptedGame,
    ScriptedMDP,
    T,
    batch_estimate,
    exact_loss_gradient,
    learner_batch,
    linear_softmax,
    paths,
    score_table,
    script_policy,
)

C = 0.5  # ent_coef: large enough that the bonus is of the gradient's size
TOL = 1e-12
ESTIMATORS = ("gpomdp", "reinforce")
# no baseline, a fixed critic V, and the package's default critic (V_m, then the residuals' leave-one-out mean)
BASELINES = ("none", "critic", "critic_loo")
IS_BASELINES = BASELINES
N_CHECKED = 40  # enumerated batches on which the package's gradient functions are compared with float64
WEIGHT = th.tensor([[0.4, -0.3], [-0.2, 0.5]], dtype=th.float64)
BIAS = th.tensor([0.1, -0.1], dtype=th.float64)
WEIGHT_HAT = WEIGHT + th.tensor([[0.5, -0.3], [-0.4, 0.2]], dtype=th.float64)
BIAS_HAT = BIAS + th.tensor([-0.3, 0.4], dtype=th.float64)
VALUES = np.array([[-1.8, -2.6], [-1.1, -1.7], [-0.6, -0.9]])  # a fixed critic V(τ, s)


def _leaves(*tensors: th.Tensor) -> list[th.Tensor]:
    return [t.clone().requires_grad_(True) for t in tensors]


def _entropy(log_pi: th.Tensor) -> th.Tensor:
    """The analytic entropy −Σ_a π log π of every row of a ``(S, A)`` table of log π."""
    return -(log_pi.exp() * log_pi).sum(dim=-1)


def _weighted(batch, weights: th.Tensor, table: th.Tensor, n_learners: int) -> th.Tensor:
    """``(M, P)`` Σ over learner m's weightings of Σ_{τ,e} weights[g, k, τ, e] table[e, s_{g,τ,e}], over N_m."""
    states = batch.observations.argmax(dim=-1)  # (G, L) or (G, L, N)
    if states.dim() == 2:
        states = states[..., None]
    agents = th.arange(states.shape[-1])
    per_step = table[agents, states]  # (G, L, E, P)
    grads = th.einsum("gkle,glep->gkp", weights.double(), per_step)
    out = th.zeros(n_learners, table.shape[-1], dtype=th.float64)
    for g, k in zip(*np.nonzero(batch.owner >= 0), strict=True):
        out[batch.owner[g, k]] += grads[g, k]
    return out / th.as_tensor(batch.n_episodes, dtype=th.float64)[:, None]


def _expected_entropy_gradient(pis: list[np.ndarray], grad_h: th.Tensor, step) -> th.Tensor:
    """``(N, P)`` Σ_t γ^t Σ_s d_t(s) ∇H_j(s) for every agent j: ``pis[j]`` ``(S, A)`` π_j, ``grad_h`` ``(N, S, P)``,
    ``step(d, pis)`` the visitation of the next step (alive and in s') from that of this one."""
    horizon = T if len(pis) == 1 else T2
    d, total = RHO.copy(), th.zeros(grad_h.shape[0], grad_h.shape[-1], dtype=th.float64)
    for t in range(horizon):
        total += GAMMA**t * th.einsum("s,jsp->jp", th.as_tensor(d), grad_h)
        d = step(d, pis)
    return total


def _mdp_step(d: np.ndarray, pis: list[np.ndarray]) -> np.ndarray:
    nxt = np.zeros_like(d)
    for s in range(len(d)):
        for a in range(pis[0].shape[1]):
            nxt[NEXT[s, a]] += d[s] * pis[0][s, a] * (1 - QUIT[s, a])
    return nxt


def _game_step(d: np.ndarray, pis: list[np.ndarray]) -> np.ndarray:
    nxt = np.zeros_like(d)
    for s in range(len(d)):
        for a0 in range(pis[0].shape[1]):
            for a1 in range(pis[1].shape[1]):
                nxt[a0] += d[s] * pis[0][s, a0] * pis[1][s, a1] * (1 - QUIT2[s, a0, a1])  # s' = a_0
    return nxt


def _enumerate(run) -> tuple[dict, float]:
    total: dict = {}
    mass = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for prob, estimates in paths(run):
            mass += prob
            for key, value in estimates.items():
                if key != "checked":
                    total[key] = total.get(key, 0.0) + prob * value
    return total, mass


# ------------------------------------------------------------------------------------------ parallel (one MDP)
def _single_tables(weight: th.Tensor, bias: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor, np.ndarray]:
    """Score table ``(S, A, P)``, entropy-gradient table ``(1, S, P)``, ∇L ``(1, P)``, π ``(S, A)``."""
    scores = score_table(lambda p: linear_softmax(*p), _leaves(weight, bias))
    grad_h = score_table(lambda p: _entropy(linear_softmax(*p)), _leaves(weight, bias))[None]
    grad_l = exact_loss_gradient(lambda p: [linear_softmax(*p)], _leaves(weight, bias))
    return scores, grad_h, grad_l, linear_softmax(weight, bias).exp().numpy()


@pytest.fixture(scope="module")
def parallel() -> dict:
    holder = Holder()
    model = DistPG("MlpPolicy", DummyVecEnv([lambda: ScriptedMDP(holder)]), gamma=GAMMA, seed=0, n_steps=2 * T,
                   ent_coef=C, policy_kwargs=dict(net_arch=[]))
    assert model.n_episodes == "auto" and list(model.episode_targets(1)) == [2]  # N = 2 whole episodes
    with th.no_grad():
        model.policy.action_net.weight.copy_(WEIGHT.float())
        model.policy.action_net.bias.copy_(BIAS.float())
    scores, grad_h, grad_l, pi = _single_tables(WEIGHT, BIAS)
    scores_hat, grad_h_hat, grad_l_hat, pi_hat = _single_tables(WEIGHT_HAT, BIAS_HAT)
    own = model.policy.get_distribution(th.eye(2)).distribution.probs.detach().double().numpy()
    assert np.allclose(own, pi, atol=1e-6)
    script_policy(model.policy, holder, lambda i, s: pi[s])
    model.set_logger(Logger(folder=None, output_formats=[]))
    log_ratio_table = (linear_softmax(WEIGHT_HAT, BIAS_HAT) - linear_softmax(WEIGHT, BIAS)).detach()
    anchors = th.cat([WEIGHT_HAT.reshape(-1), BIAS_HAT]).float()[None]
    checked = []

    def run(path):
        holder.path = path
        model.episode_lengths = None
        model.collect_round()
        buffer = model.rollout_buffer
        values = VALUES[np.minimum(steps_in_episode(buffer.episode_starts), T - 1), buffer.observations.argmax(-1)]
        out = {}
        for estimator in ESTIMATORS:
            for baseline in BASELINES:
                for per_episode in (False, True):
                    batch = learner_batch(model._setting, buffer, model._last_episode_starts, estimator=estimator,
                                          per_episode=per_episode, baseline=baseline, state_values=values,
                                          importance=True, ent_coef=C)
                    bonus = _weighted(batch, batch.entropy_weights, grad_h, 1)
                    out[estimator, baseline, per_episode] = batch_estimate(batch, scores, 1) - C * bonus
                    if per_episode:
                        continue
                    obs, actions = batch.observations.argmax(dim=-1), batch.actions.long()
                    log_ratio = log_ratio_table[obs, actions][:, None, :].expand_as(batch.weights).double()
                    w_is = importance_weights(batch.weights.double(), log_ratio, batch.importance, estimator)
                    e_is = entropy_importance_weights(batch.entropy_weights, log_ratio, batch.importance)
                    pg_is = batch_estimate(batch, scores_hat, 1, weights=w_is)
                    out["is", estimator, baseline] = pg_is - C * _weighted(batch, e_is, grad_h_hat, 1)
                    # what the anchor's bonus would be without the prefix ratio (must be told apart)
                    out["no ratio", estimator, baseline] = pg_is - C * _weighted(batch, batch.entropy_weights,
                                                                                 grad_h_hat, 1)
                    if len(checked) < N_CHECKED and estimator == "gpomdp" and baseline == "none":
                        ours = model._setting.learner_batch(buffer, model._last_episode_starts, GAMMA, estimator,
                                                            per_episode=False, importance=True, ent_coef=C)
                        checked.append((ours, out[estimator, baseline, False], out["is", estimator, baseline]))
        return out

    total, mass = _enumerate(run)
    fresh_h = _expected_entropy_gradient([pi], grad_h, _mdp_step)
    hat_h = _expected_entropy_gradient([pi_hat], grad_h_hat, _mdp_step)
    return dict(total=total, mass=mass, target=grad_l - C * fresh_h, target_hat=grad_l_hat - C * hat_h,
                bonus=fresh_h, model=model, checked=checked, anchors=anchors)


def _worst(total: dict, target: th.Tensor, keys) -> dict:
    return {key: float((total[key] - target).abs().max()) for key in keys}


def test_the_fresh_gradient_with_the_bonus_is_exact(parallel: dict) -> None:
    """E[∇̂ − c·Ĥ'] = ∇L(θ) − c·Σ_t γ^t Σ_s d_t(s) ∇H(s), G(PO)MDP and REINFORCE, no baseline and the default
    critic, per learner and per episode."""
    assert abs(parallel["mass"] - 1.0) < 1e-12  # every path of the sampler was enumerated
    keys = [(e, b, p) for e in ESTIMATORS for b in BASELINES for p in (False, True)]
    errors = _worst(parallel["total"], parallel["target"], keys)
    assert max(errors.values()) < TOL, errors
    assert float(parallel["bonus"].abs().max()) * C > 0.05  # a bonus the comparison can see


def test_the_same_sample_gradient_with_the_bonus_is_exact_at_the_anchor(parallel: dict) -> None:
    """At θ̂ ≠ θ from the batch of θ: E = ∇L(θ̂) − c·Σ_t γ^t Σ_s d̂_t(s) ∇H_θ̂(s) (d̂: the visitation under θ̂), so
    the innovation is unbiased for the change of the regularised loss's gradient; without the prefix ratio it is
    not (the test can tell)."""
    total, target_hat = parallel["total"], parallel["target_hat"]
    errors = _worst(total, target_hat, [("is", e, b) for e in ESTIMATORS for b in IS_BASELINES])
    assert max(errors.values()) < TOL, errors
    dropped = _worst(total, target_hat, [("no ratio", e, b) for e in ESTIMATORS for b in IS_BASELINES])
    assert min(dropped.values()) > 1e-2, dropped
    assert float((target_hat - parallel["target"]).abs().max()) > 0.1  # θ̂ is far enough from θ


def test_the_package_gradient_functions_compute_the_bonus(parallel: dict) -> None:
    """``learner_gradients`` and ``same_sample_gradients`` (what ``learner_step`` calls) give the float64
    contraction of the batch's weights above, on enumerated batches, to float32 rounding."""
    model, anchors = parallel["model"], parallel["anchors"]
    assert len(parallel["checked"]) == N_CHECKED
    for batch, fresh64, hat64 in parallel["checked"]:
        fresh, _ = gradients.learner_gradients(model.policy, model._setting.log_prob, batch, 1, model._setting.entropy)
        hat = gradients.same_sample_gradients(model.policy, model._setting.log_prob, batch, anchors, "gpomdp", None,
                                              model._setting.entropy)
        assert th.allclose(fresh.double(), fresh64, atol=2e-6), (fresh, fresh64)
        assert th.allclose(hat.double(), hat64, atol=2e-6), (hat, hat64)
    with pytest.raises(ValueError, match="entropy"):  # a batch with a bonus and no entropy function
        gradients.learner_gradients(model.policy, model._setting.log_prob, batch, 1)


# ----------------------------------------------------------------------------------------- multi-agent game
@pytest.fixture(scope="module")
def game() -> dict:
    holder = Holder()
    model = DistPG("MultiAgentPolicy", AgentVecEnv([lambda: ScriptedGame(holder)]), n_steps=2 * T2, gamma=GAMMA,
                   seed=0, ent_coef=C, policy_kwargs=dict(net_arch=[]))
    layer = model.policy.actor.layers[0]
    with th.no_grad():  # agent j's logits: one_hot(s) @ weight[j] + bias[j]
        layer.weight.copy_(th.tensor([[[0.3, -0.4], [0.2, 0.5]], [[-0.5, 0.1], [0.4, -0.2]]]))
        layer.bias.copy_(th.tensor([[0.1, -0.2], [-0.3, 0.2]]))
    weight, bias = layer.weight.detach().double(), layer.bias.detach().double()
    hat = [weight + 0.4 * th.tensor([[[1.0, -0.5], [-0.5, 1.0]], [[0.5, 0.5], [-1.0, 0.0]]]),
           bias + 0.4 * th.tensor([[-0.5, 0.5], [0.5, -1.0]])]

    def log_pis(p):
        return [th.log_softmax(p[0][j] + p[1][j], dim=1) for j in range(2)]

    def tables(leaves):
        scores = th.stack([score_table(lambda p, j=j: log_pis(p)[j], leaves) for j in range(2)])  # (N, S, A, P)
        grad_h = th.stack([score_table(lambda p, j=j: _entropy(log_pis(p)[j]), leaves) for j in range(2)])
        return scores, grad_h, [t.detach().exp().numpy() for t in log_pis(leaves)]

    leaves, hat_leaves = _leaves(weight, bias), _leaves(*hat)
    scores, grad_h, pis = tables(leaves)
    scores_hat, grad_h_hat, pis_hat = tables(hat_leaves)
    script_policy(model.policy, holder, lambda i, s: pis[i % 2][s])
    model.set_logger(Logger(folder=None, output_formats=[]))
    log_ratio_table = th.stack([(h - t).detach() for h, t in zip(log_pis(hat_leaves), log_pis(leaves), strict=True)])
    anchors = th.cat([hat[0].reshape(-1), hat[1].reshape(-1)]).float()[None].repeat(2, 1)
    checked = []

    def run(path):
        holder.path = path
        model.episode_lengths = None
        model.collect_round()
        buffer = model.rollout_buffer
        states = buffer.observations.argmax(axis=-1)
        position = np.minimum(steps_in_episode(buffer.episode_starts), T2 - 1)
        values = np.stack([VALUES[position[:, m], states[:, m]] * (1.0 + m) for m in range(2)], axis=1)
        out = {}
        for estimator in ESTIMATORS:
            for baseline in BASELINES:
                for per_episode in (False, True):
                    batch = learner_batch(model._setting, buffer, model._last_episode_starts, estimator=estimator,
                                          per_episode=per_episode, baseline=baseline, state_values=values,
                                          importance=True, ent_coef=C)
                    bonus = _weighted(batch, batch.entropy_weights, grad_h, 2)
                    out[estimator, baseline, per_episode] = batch_estimate(batch, scores, 2, joint=True) - C * bonus
                    obs, actions = batch.observations.argmax(dim=-1), batch.actions.long()
                    joint = log_ratio_table[th.arange(2), obs, actions].sum(dim=-1)  # the joint policy's ratio
                    log_ratio = joint[:, None, :].expand_as(batch.weights).double()
                    w_is = importance_weights(batch.weights.double(), log_ratio, batch.importance, estimator)
                    e_is = entropy_importance_weights(batch.entropy_weights, log_ratio, batch.importance)
                    out["is", estimator, baseline, per_episode] = (
                        batch_estimate(batch, scores_hat, 2, joint=True, weights=w_is)
                        - C * _weighted(batch, e_is, grad_h_hat, 2))
                    if len(checked) < N_CHECKED and estimator == "gpomdp" and baseline == "none":
                        ours = model._setting.learner_batch(buffer, model._last_episode_starts, GAMMA, estimator,
                                                            per_episode=per_episode, importance=True, ent_coef=C)
                        checked.append((ours, out[estimator, baseline, per_episode],
                                        out["is", estimator, baseline, per_episode]))
        return out

    total, mass = _enumerate(run)
    grad_l = exact_loss_gradient(log_pis, leaves, n_agents=2)
    grad_l_hat = exact_loss_gradient(log_pis, hat_leaves, n_agents=2)
    own_h = _expected_entropy_gradient(pis, grad_h, _game_step)  # (N, P): row m, agent m's own entropy
    own_h_hat = _expected_entropy_gradient(pis_hat, grad_h_hat, _game_step)
    return dict(total=total, mass=mass, target=grad_l - C * own_h, target_hat=grad_l_hat - C * own_h_hat,
                bonus=own_h, model=model, checked=checked, anchors=anchors)


def test_the_multi_agent_bonus_is_each_agents_own_entropy_exactly(game: dict) -> None:
    """Learner m = agent m: E = ∇L_m − c·Σ_t γ^t Σ_s d_t(s) ∇H(π_m(·|s)), d_t the joint policy's visitation; at θ
    and (joint prefix ratio) at θ̂, per learner and per episode."""
    assert abs(game["mass"] - 1.0) < 1e-12
    keys = [(e, b, p) for e in ESTIMATORS for b in BASELINES for p in (False, True)]
    assert max(_worst(game["total"], game["target"], keys).values()) < TOL
    keys = [("is", e, b, p) for e in ESTIMATORS for b in IS_BASELINES for p in (False, True)]
    assert max(_worst(game["total"], game["target_hat"], keys).values()) < TOL
    bonus = game["bonus"]
    # each learner's bonus lives on its own agent's parameters only (no shared parameters here)
    own = [game["model"].policy.agent_parameter_indices(m) for m in range(2)]
    assert float(bonus[0, own[1]].abs().max()) == 0.0 and float(bonus[1, own[0]].abs().max()) == 0.0
    assert float(bonus.abs().max()) * C > 0.05


def test_the_joint_policy_gradient_functions_compute_the_bonus(game: dict) -> None:
    """``score_gradients`` + the bonus, and the joint same-sample path + the bonus, against the float64 contraction."""
    model, anchors = game["model"], game["anchors"]
    assert len(game["checked"]) == N_CHECKED
    for batch, fresh64, hat64 in game["checked"]:
        fresh, _ = gradients.learner_gradients(model.policy, model._setting.log_prob, batch, 2, model._setting.entropy)
        hat = gradients.same_sample_gradients(model.policy, model._setting.log_prob, batch, anchors, "gpomdp", None,
                                              model._setting.entropy)
        assert th.allclose(fresh.double(), fresh64, atol=2e-6), (fresh, fresh64)
        assert th.allclose(hat.double(), hat64, atol=2e-6), (hat, hat64)


# ----------------------------------------------------------------------------------------- the argument
@pytest.mark.parametrize("value", [-0.01, float("nan"), float("inf"), "0.1", True, None])
def test_ent_coef_must_be_a_finite_real_at_least_zero(value) -> None:
    with pytest.raises(ValueError, match=r"ent_coef=.* is invalid: it must be a finite number in \[0, inf\]"):
        LAPG("MlpPolicy", "CartPole-v1", n_steps=8, ent_coef=value)


def test_the_bonus_moves_the_gradient_and_is_logged() -> None:
    """ent_coef = 0 builds no entropy term at all; c > 0 raises the entropy along the step and logs SB3's
    ``train/entropy_loss``; a loaded model keeps its c."""
    common = dict(n_steps=64, seed=0, baseline=False)
    plain = DistPG("MlpPolicy", "CartPole-v1", **common)
    plain.collect_round()
    assert plain.learner_step().batch.entropy_weights is None
    model = DistPG("MlpPolicy", "CartPole-v1", ent_coef=1.0, **common)
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.collect_round()
    step = model.learner_step()
    batch = step.batch
    assert batch.entropy_weights is not None and batch.ent_coef == 1.0
    bonus = gradients.learner_means(gradients.entropy_gradients(model.policy, model._setting.entropy, batch), batch,
                                    model.n_learners)[0]
    # −∇H summed over the learners is a descent direction of −H: a small step along −bonus raises the entropy
    obs = th.as_tensor(model.rollout_buffer.observations.reshape(-1, 4))
    with th.no_grad():
        before = float(model.policy.get_distribution(obs).entropy().mean())
        theta = model.parameter_vector()
        model.set_parameter_vector(theta - 1e-3 * bonus.sum(0))
        assert float(model.policy.get_distribution(obs).entropy().mean()) > before
    model.set_parameter_vector(theta)

    logged = {}
    model.logger.record = lambda key, value, exclude=None: logged.__setitem__(key, value)  # type: ignore[method-assign]
    model.logger.output_formats = [object()]  # learner_step logs the entropies only for a logger that writes
    model.learner_step()
    assert logged["train/entropy_loss"] < 0 and "train/learner_0/entropy" in logged


def test_torchrun_carries_ent_coef(tmp_path) -> None:
    """The distributed runner: ``ent_coef`` is in the run's fingerprint, every process's model has it (the learners
    compute their gradients with the same ``learner_step``), and a resume with another value is refused."""
    from sb3_lapg.torchrun import build_config, simulate
    from sb3_lapg.torchrun.config import ConfigError
    from sb3_lapg.torchrun.runner import open_controller

    def config(ent_coef: float, resume: bool = False):
        return build_config(algo="lapg", env_id="CartPole-v1", n_learners=2, n_timesteps=2 * 32 * 2, seed=0,
                            conf_file=None, config_name=None, hp=["n_steps=32", f"ent_coef={ent_coef}"],
                            logdir=str(tmp_path), resume=resume)

    assert "'ent_coef': 0.05" in config(0.05).fingerprint()["hyperparams"]
    sim = simulate(config(0.05))
    assert sim.controller.model.ent_coef == 0.05
    assert all(learner.model.ent_coef == 0.05 for learner in sim.learners)
    with pytest.raises(ConfigError, match="hyperparams=.*differs from the checkpoint"):
        open_controller(config(0.1, resume=True))
