"""The multi-agent setting (paper eq. (3)): learner m's gradient uses the JOINT score weighted by its own loss.

Exactness is checked against enumeration, block by block (agent m's own parameters, and the other agents'
parameters weighted by m's loss): on a two-agent one-step matrix game end to end through DistPG, and on a
multi-step game with state transitions where each agent sees its own view of the state, through the policy, the
setting and the batched estimator directly. The stacked policy is also checked against an independent per-agent
computation for every supported action space.
"""

import functools
import itertools

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from pettingzoo import ParallelEnv
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.distributions import make_proba_distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch.func import functional_call

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.batch import actions_for_log_prob
from sb3_lapg.common.estimators import batched_gradients
from sb3_lapg.common.layout import LearnerLayout
from sb3_lapg.common.multi_agent_policy import (
    LegacyMultiAgentStateError,
    MultiAgentPolicy,
    convert_legacy_state_dict,
)
from sb3_lapg.common.multi_agent_rl import MultiAgentSetting
from sb3_lapg.common.stacked import weighted_layer_gradients
from sb3_lapg.envs import cooperative_navigation_v0
from sb3_lapg.wrappers import AgentVecEnv
from tests.reference import loop_gradients

# R[m, a_0, a_1]: the private reward of agent m for the joint action (a_0, a_1)
R = np.array([[[1.0, -1.0], [0.0, 2.0]], [[0.5, 1.5], [-1.0, 0.0]]])


def constant(_: float) -> float:
    return 1e-3


def agent_params(policy: MultiAgentPolicy, j: int) -> list[tuple[th.Tensor, th.Tensor]]:
    """Agent j's layers as (W (in, out), b) pairs, read off the stacked parameters."""
    k = 0 if policy.share_parameters else j
    return [(layer.weight[k], layer.bias[k]) for layer in policy.actor.layers]


def reference_head(policy: MultiAgentPolicy, j: int, x: th.Tensor, layers=None) -> th.Tensor:
    """Agent j's distribution parameters computed on their own (F.linear per layer, no stacking)."""
    layers = layers if layers is not None else agent_params(policy, j)
    h = x
    for i, (w, b) in enumerate(layers):
        h = th.nn.functional.linear(h, w.T, b)
        if i < len(layers) - 1:
            h = th.tanh(h)
    return h


class MatrixGame(ParallelEnv):
    metadata = {"name": "matrix_game_v0"}
    render_mode = None

    def __init__(self) -> None:
        self.possible_agents = ["agent_0", "agent_1"]
        self.agents = []
        self._observation_space = spaces.Box(0.0, 1.0, (1,), dtype=np.float32)
        self._action_space = spaces.Discrete(2)

    def observation_space(self, agent):
        return self._observation_space

    def action_space(self, agent):
        return self._action_space

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        return {a: np.ones(1, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        joint = (int(actions["agent_0"]), int(actions["agent_1"]))
        rewards = {a: float(R[m][joint]) for m, a in enumerate(self.possible_agents)}
        obs = {a: np.ones(1, np.float32) for a in self.agents}
        self.agents = []
        return obs, rewards, {a: False for a in obs}, {a: True for a in obs}, {a: {} for a in obs}


def exact_loss_gradients(policy):
    """∇_θ L_m = −∇_θ E[R_m(a)] for both agents and the per-coordinate variance of a one-episode estimate, in θ's
    flat layout (stacked weight (2, 1, 2), then stacked bias (2, 2))."""
    weight = policy.actor.layers[0].weight.detach().double().requires_grad_(True)
    bias = policy.actor.layers[0].bias.detach().double().requires_grad_(True)
    log_pi = [th.log_softmax(weight[j, 0] + bias[j], dim=0) for j in range(2)]
    leaves = [weight, bias]
    grads, variances = [], []
    for m in range(2):
        J = sum(th.exp(log_pi[0][a0] + log_pi[1][a1]) * R[m, a0, a1] for a0 in range(2) for a1 in range(2))
        grads.append(-th.cat([g.reshape(-1) for g in th.autograd.grad(J, leaves, retain_graph=True)]))
        mean, second = 0.0, 0.0
        for a0 in range(2):
            for a1 in range(2):
                p = float(th.exp(log_pi[0][a0] + log_pi[1][a1]).detach())
                score = th.autograd.grad(log_pi[0][a0] + log_pi[1][a1], leaves, retain_graph=True)
                g = -R[m, a0, a1] * th.cat([s.reshape(-1) for s in score])
                mean, second = mean + p * g, second + p * g**2
        variances.append(second - mean**2)
    return th.stack(grads), th.stack(variances)


def test_joint_score_gradient_matches_enumeration() -> None:
    n_copies = 12000
    env = AgentVecEnv([MatrixGame for _ in range(n_copies)])
    model = DistPG("MultiAgentPolicy", env, n_steps=1, seed=0,
                   policy_kwargs=dict(net_arch=[], optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.0)))
    with th.no_grad():
        model.policy.actor.layers[0].bias.copy_(th.tensor([[0.3, -0.2], [-0.4, 0.1]]))
    # θ is every parameter of the policy, in named_parameters() order: the stacked weight, then the stacked bias
    assert [n for n, _ in model.policy.named_parameters()] == ["actor.layers.0.weight", "actor.layers.0.bias"]
    exact, variance = exact_loss_gradients(model.policy)
    model.collect_round()  # the public round API: one rollout, then the learners' step
    fresh = model.learner_step().fresh.double()
    assert model.n_learners == 2 and fresh.shape == (2, 8)
    tolerance = 5 * th.sqrt(variance / n_copies) + 1e-9
    own = {m: model.policy.agent_parameter_indices(m) for m in range(2)}
    th.testing.assert_close(own[0], th.tensor([0, 1, 4, 5]))
    for m in range(2):
        for block in (own[m], own[1 - m]):  # the diagonal and the off-diagonal block
            assert th.all((fresh[m, block] - exact[m, block]).abs() <= tolerance[m, block]), (m, block)
        # the off-diagonal block is really there: an independent learner would report zeros
        assert (exact[m, own[1 - m]].abs() > tolerance[m, own[1 - m]]).all()
    assert model.communication.uploads.all()


# ------------------------------------------------------------------- a multi-step game with private views
# Hidden state s in {0, 1, 2}; agent 0 sees one_hot(s), agent 1 only whether s == 2 (plus a constant): each agent
# acts on its own view. Joint actions move the state stochastically; each agent has its own reward.
S, H, GAMMA = 3, 3, 0.9
_rng = np.random.default_rng(7)
P_TRANS = _rng.dirichlet(np.ones(S), size=(S, 2, 2))  # P[s, a0, a1, s']
R_GAME = _rng.uniform(-1.0, 1.0, size=(2, S, 2, 2))  # R[m, s, a0, a1]
RHO_GAME = np.array([0.5, 0.3, 0.2])
VIEWS = np.array([
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],  # agent 0: the state
    [[0.0, 1.0, 0.5], [0.0, 1.0, 0.5], [1.0, 0.0, 0.5]],  # agent 1: only whether s == 2
], dtype=np.float32)  # VIEWS[j, s] = agent j's observation of s


def sample_game(policy: MultiAgentPolicy, n_episodes: int, seed: int) -> RolloutBuffer:
    """n_episodes copies of the game played once each under the policy, in SB3's rollout buffer."""
    rng = np.random.default_rng(seed)
    obs_space, act_space = spaces.Box(0.0, 1.0, (3,), np.float32), spaces.Discrete(2)
    buffer = RolloutBuffer(H, obs_space, act_space, device="cpu", n_envs=n_episodes * 2)
    state = rng.choice(S, size=n_episodes, p=RHO_GAME)
    for t in range(H):
        obs = VIEWS[:, state].transpose(1, 0, 2).reshape(-1, 3)  # rows copy × 2 + agent
        with th.no_grad():
            actions, log_prob = policy(th.as_tensor(obs))
        joint = actions.numpy().reshape(n_episodes, 2)
        rewards = R_GAME[:, state, joint[:, 0], joint[:, 1]].T.reshape(-1)  # (copies × 2,)
        buffer.add(obs, actions.numpy()[:, None], rewards, np.full(n_episodes * 2, float(t == 0)),
                   th.zeros(n_episodes * 2), log_prob)
        cdf = P_TRANS[state, joint[:, 0], joint[:, 1]].cumsum(axis=1)
        state = np.minimum((rng.random(n_episodes)[:, None] > cdf).sum(axis=1), S - 1)
    return buffer


class _SettingLogProb(th.nn.Module):
    """``forward(obs, actions) = setting.log_prob(policy, obs, actions)``, for ``torch.func.functional_call``."""

    def __init__(self, policy: MultiAgentPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return MultiAgentSetting.log_prob(self.policy, obs, actions)


def functional_log_prob(policy: MultiAgentPolicy):
    """``log_prob(theta, obs, actions)``, a pure function of θ as the estimator differentiates it."""
    module = _SettingLogProb(policy)

    def log_prob(theta: dict[str, th.Tensor], obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        return functional_call(module, {f"policy.{n}": p for n, p in theta.items()}, (obs, actions))

    return log_prob


def estimate(policy: MultiAgentPolicy, buffer: RolloutBuffer, n_episodes: int, estimator: str, per_episode: bool):
    """Every learner's ∇̂L_m (eq. (9)) from the setting's batch and the batched vjp, as the algorithm forms it."""
    setting = MultiAgentSetting(LearnerLayout("multi_agent", n_episodes * 2, n_agents=2), policy)
    batch = setting.learner_batch(buffer, np.ones(n_episodes * 2, bool), GAMMA, estimator, per_episode)
    params = {n: p.detach() for n, p in policy.named_parameters()}
    grads = batched_gradients(functional_log_prob(policy), params, batch.observations, batch.actions, batch.weights)
    grads = grads.reshape(-1, grads.shape[-1]).double()
    owner = th.as_tensor(batch.owner.reshape(-1))
    fresh = th.zeros(2, grads.shape[-1], dtype=th.float64).index_add_(0, owner, grads)
    return fresh / th.as_tensor(batch.n_episodes, dtype=th.float64)[:, None], batch


def enumerate_game(policy: MultiAgentPolicy, estimator: str):
    """Exact −∇J_m for both agents, and the exact per-coordinate mean and variance of one episode's estimate,
    by enumerating every trajectory (states and joint actions), in θ's flat layout."""
    leaves = [p.detach().double().requires_grad_(True) for p in policy.parameters()]
    n_layers = len(policy.actor.layers)
    layers = [[(leaves[2 * i][j], leaves[2 * i + 1][j]) for i in range(n_layers)] for j in range(2)]
    views = th.as_tensor(VIEWS, dtype=th.float64)
    log_pi = th.stack([th.log_softmax(reference_head(policy, j, views[j], layers[j]), dim=-1) for j in range(2)])
    # log_pi[j, s, a]; the joint step score ∇[log π_0(a0|v_0(s)) + log π_1(a1|v_1(s))] for every (s, a0, a1)
    score = np.zeros((S, 2, 2, sum(p.numel() for p in leaves)))
    for s, a0, a1 in itertools.product(range(S), range(2), range(2)):
        g = th.autograd.grad(log_pi[0, s, a0] + log_pi[1, s, a1], leaves, retain_graph=True)
        score[s, a0, a1] = th.cat([x.reshape(-1) for x in g]).numpy()
    trajectories = []
    for states in itertools.product(range(S), repeat=H):
        p_env = RHO_GAME[states[0]]
        for joint in itertools.product(itertools.product(range(2), repeat=2), repeat=H):
            p = p_env * np.prod([P_TRANS[states[t], joint[t][0], joint[t][1], states[t + 1]] for t in range(H - 1)])
            trajectories.append((states, joint, p))
    st = np.array([t[0] for t in trajectories])  # (T, H)
    ac = np.array([t[1] for t in trajectories])  # (T, H, 2)
    p_env = th.as_tensor([t[2] for t in trajectories])
    logp = (log_pi[0][st, ac[..., 0]] + log_pi[1][st, ac[..., 1]]).sum(dim=1)
    prob = p_env * th.exp(logp)
    discount = GAMMA ** np.arange(H)
    exact, mean, var = [], [], []
    for m in range(2):
        rewards = R_GAME[m][st, ac[..., 0], ac[..., 1]]  # (T, H)
        J = (prob * th.as_tensor((rewards * discount).sum(axis=1))).sum()
        exact.append(-th.cat([g.reshape(-1) for g in th.autograd.grad(J, leaves, retain_graph=True)]))
        losses = -rewards * discount
        weights = (np.cumsum(losses[:, ::-1], axis=1)[:, ::-1] if estimator == "gpomdp"
                   else np.repeat(losses.sum(axis=1, keepdims=True), H, axis=1))
        per_traj = np.einsum("th,thp->tp", weights, score[st, ac[..., 0], ac[..., 1]])
        q = prob.detach().numpy()[:, None]
        mean.append((q * per_traj).sum(axis=0))
        var.append((q * per_traj**2).sum(axis=0) - mean[-1] ** 2)
    return th.stack(exact).detach(), th.as_tensor(np.stack(mean)), th.as_tensor(np.stack(var))


@pytest.mark.parametrize(("estimator", "per_episode"), [("gpomdp", False), ("reinforce", True)])
def test_multi_step_game_with_private_views_matches_enumeration(estimator: str, per_episode: bool) -> None:
    th.manual_seed(3)
    policy = MultiAgentPolicy(spaces.Box(0.0, 1.0, (3,), np.float32), spaces.Discrete(2), constant, n_agents=2,
                              net_arch=[4], ortho_init=False)
    exact, mean, var = enumerate_game(policy, estimator)
    th.testing.assert_close(mean, exact, rtol=0, atol=1e-10)  # the enumerated estimator is unbiased
    n_episodes = 20000
    buffer = sample_game(policy, n_episodes, seed=11)
    fresh, batch = estimate(policy, buffer, n_episodes, estimator, per_episode)
    assert batch.per_episode == per_episode and (batch.n_episodes == n_episodes).all()
    sigma = th.sqrt(var / n_episodes)
    for m in range(2):
        for j in range(2):  # diagonal (j = m) and off-diagonal blocks
            block = policy.agent_parameter_indices(j)
            error = (fresh[m, block] - exact[m, block]).abs()
            assert th.all(error <= 5 * sigma[m, block] + 1e-9), (m, j, error.max())
            # the test can tell: some coordinates of every block are far from zero at this sample size
            assert (exact[m, block].abs() > 8 * sigma[m, block]).any(), (m, j)


# ------------------------------------------------------------------------- the stacked policy, space by space
ACTION_SPACES = {
    "discrete": spaces.Discrete(4),
    "box": spaces.Box(-1.0, 1.0, (2,), np.float32),
    "multidiscrete": spaces.MultiDiscrete([3, 2]),
    "multibinary": spaces.MultiBinary(3),
}


def reference_log_prob(policy: MultiAgentPolicy, j: int, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """log π_j(a|o) with agent j's own head and a fresh SB3 distribution, rows (L, ...)."""
    head = reference_head(policy, j, obs)
    dist = make_proba_distribution(policy.action_space)
    if isinstance(policy.action_space, spaces.Box):
        k = 0 if policy.share_parameters else j
        dist = dist.proba_distribution(head, policy.log_std[k].expand_as(head))
    else:
        dist = dist.proba_distribution(head)
    return dist.log_prob(actions)


@pytest.mark.parametrize("space_name", list(ACTION_SPACES))
@pytest.mark.parametrize("share", [False, True])
def test_joint_log_prob_and_forward_match_per_agent_networks(space_name: str, share: bool) -> None:
    th.manual_seed(0)
    n_agents, n_copies, dim = 3, 5, 4
    space = ACTION_SPACES[space_name]
    policy = MultiAgentPolicy(spaces.Box(-5, 5, (dim,), np.float32), space, constant, n_agents=n_agents,
                              share_parameters=share, net_arch=[8, 6], log_std_init=-0.5)
    if isinstance(space, spaces.Box):
        with th.no_grad():
            policy.log_std.normal_()
    assert policy.n_networks == (1 if share else n_agents)
    obs = th.randn(n_copies * n_agents, dim)
    with th.no_grad():
        actions, log_prob = policy(obs)
    assert actions.shape == (n_copies * n_agents, *space.shape) and log_prob.shape == (n_copies * n_agents,)
    stored = actions_for_log_prob(actions.numpy().reshape(n_copies * n_agents, -1), space, "cpu")
    for i in range(n_copies * n_agents):  # row i is agent i % N's
        expected = reference_log_prob(policy, i % n_agents, obs[i : i + 1], stored[i : i + 1])
        th.testing.assert_close(log_prob[i : i + 1], expected, rtol=1e-5, atol=1e-5)
    with th.no_grad():
        th.manual_seed(9)
        sampled, _ = policy(obs)
        th.manual_seed(9)
        sb3_sampled = policy.get_distribution(obs).sample()  # SB3's own distribution over the same rows
        mode, _ = policy(obs, deterministic=True)
    th.testing.assert_close(sampled.reshape(sb3_sampled.shape), sb3_sampled)
    expected_mode = np.clip(mode.numpy(), space.low, space.high) if isinstance(space, spaces.Box) else mode.numpy()
    np.testing.assert_allclose(policy.predict(obs.numpy(), deterministic=True)[0].reshape(mode.shape), expected_mode,
                               rtol=1e-6)
    # joint samples (L, N, ...): log π = Σ_j log π_j, against the per-agent loop
    joint_obs = obs.reshape(n_copies, n_agents, dim)
    joint_actions = stored.reshape(n_copies, n_agents, *stored.shape[1:])
    expected = sum(reference_log_prob(policy, j, joint_obs[:, j], joint_actions[:, j]) for j in range(n_agents))
    th.testing.assert_close(policy.joint_log_prob(joint_obs, joint_actions), expected, rtol=1e-5, atol=1e-5)
    # the batched gradient (vjp under vmap) of the setting's log_prob equals a plain autograd loop
    params = {n: p.detach() for n, p in policy.named_parameters()}
    weights = th.randn(1, n_agents, n_copies)
    args = (params, joint_obs[None], joint_actions[None], weights)
    log_prob_fn = functional_log_prob(policy)
    batched, loop = batched_gradients(log_prob_fn, *args), loop_gradients(log_prob_fn, *args)
    th.testing.assert_close(batched, loop, rtol=1e-4, atol=1e-5)
    assert batched.abs().sum() > 0


@pytest.mark.parametrize("space_name", list(ACTION_SPACES))
@pytest.mark.parametrize("share", [False, True])
def test_score_gradients_equal_the_batched_vjp(space_name: str, share: bool) -> None:
    """One backward pass and a contraction per weighting give the gradients of one vjp per weighting."""
    th.manual_seed(1)
    n_agents, n_groups, length, n_w, dim = 3, 4, 6, 5, 4
    space = ACTION_SPACES[space_name]
    policy = MultiAgentPolicy(spaces.Box(-5, 5, (dim,), np.float32), space, constant, n_agents=n_agents,
                              share_parameters=share, net_arch=[8, 6], activation_fn=th.nn.ELU, ortho_init=False)
    if isinstance(space, spaces.Box):
        with th.no_grad():
            policy.log_std.normal_(0.0, 0.3)
    obs = th.randn(n_groups, length, n_agents, dim)
    with th.no_grad():
        actions, _ = policy(obs.reshape(-1, dim))
    actions = actions_for_log_prob(actions.numpy().reshape(n_groups * length * n_agents, -1), space, "cpu")
    actions = actions.reshape(n_groups, length, n_agents, *actions.shape[1:])
    weights = th.randn(n_groups, n_w, length)
    weights[0, :, -2:] = 0.0  # padding, as in the per-episode layout
    params = {n: p.detach() for n, p in policy.named_parameters()}
    expected = batched_gradients(functional_log_prob(policy), params, obs, actions, weights)
    got = policy.score_gradients(obs, actions, weights)
    assert got.shape == expected.shape == (n_groups, n_w, sum(p.numel() for p in policy.parameters()))
    th.testing.assert_close(got, expected, rtol=1e-4, atol=1e-5)


def test_weighted_layer_gradients_chunking_is_exact() -> None:
    """Chunks of rows and of groups (to bound memory) add up to the unchunked contraction."""
    th.manual_seed(0)
    x, d, w = th.randn(3, 4, 7, 5), th.randn(3, 4, 7, 2), th.randn(3, 4, 7, 6)
    expected = th.einsum("kgli,kglw,kglo->gwkio", x, w, d)
    for chunk in (1, 13, 200, 1 << 24):
        weight, bias = weighted_layer_gradients(x, d, w, max_chunk=chunk)
        th.testing.assert_close(weight, expected, rtol=1e-5, atol=1e-5)
        th.testing.assert_close(bias, th.einsum("kglw,kglo->gwko", w, d), rtol=1e-5, atol=1e-5)
    weight, _ = weighted_layer_gradients(d, x, w, max_chunk=13)  # in < out: the other side is weighted
    th.testing.assert_close(weight, th.einsum("kgli,kglw,kglo->gwkio", d, w, x), rtol=1e-5, atol=1e-5)


def test_deterministic_actions_are_each_agents_own_mode() -> None:
    env = cooperative_navigation_v0.agent_vec_env(n_copies=3, N=2, max_cycles=5)
    model = LAPG("MultiAgentPolicy", env, n_steps=10, seed=0)
    assert model.layout.setting == "multi_agent" and model.n_learners == 2
    np.testing.assert_array_equal(env.copy_index, [0, 0, 1, 1, 2, 2])
    np.testing.assert_array_equal(env.agent_index, [0, 1, 0, 1, 0, 1])
    obs = env.reset()
    actions, _ = model.predict(obs, deterministic=True)
    with th.no_grad():  # row i is answered by agent (i % N)'s own network
        for i in range(6):
            logits = reference_head(model.policy, i % 2, th.as_tensor(obs[i]))
            assert actions[i] == int(logits.argmax())
    with pytest.raises(ValueError, match="not a whole number of 2-agent copies"):
        model.policy.predict(obs[:3])


def test_shared_parameters_option() -> None:
    env = cooperative_navigation_v0.agent_vec_env(n_copies=2, N=3, max_cycles=5)
    model = LAPG("MultiAgentPolicy", env, n_steps=10, policy_kwargs=dict(share_parameters=True), seed=0)
    assert model.policy.n_networks == 1 and model.n_learners == 3
    n_params = sum(p.numel() for p in model.policy.parameters())
    assert model.communication.n_params == n_params
    obs = env.reset()
    np.testing.assert_array_equal(model.predict(obs[:1], deterministic=True)[0],  # a lone row is fine: one network
                                  model.predict(obs, deterministic=True)[0][:1])
    model.learn(60)
    assert model.communication.uploads[0].all()


@pytest.mark.parametrize("cls", [LAPG, DistPG])
def test_trains_end_to_end_on_mpe2_through_agent_vec_env(cls, tmp_path) -> None:
    from tests.mpe2_reference import simple_spread

    env = AgentVecEnv([functools.partial(simple_spread.parallel_env, N=2, max_cycles=10) for _ in range(2)])
    model = cls("MultiAgentPolicy", env, n_steps=20, n_episodes=None, learning_rate=1e-3, seed=0)
    model.learn(20 * 4 * 3)
    assert model.communication.n_iterations == 3 and model.n_learners == 2
    model.save(tmp_path / "ma")
    loaded = cls.load(tmp_path / "ma", env=env)
    assert th.equal(loaded.lagged_gradients, model.lagged_gradients)
    assert loaded.layout == model.layout
    for (name, p), (name2, q) in zip(model.policy.named_parameters(), loaded.policy.named_parameters(), strict=True):
        assert name == name2 and th.equal(p, q)
    obs = env.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


def test_get_and_set_parameters_round_trip() -> None:
    env = cooperative_navigation_v0.agent_vec_env(n_copies=2, N=2, max_cycles=5)
    model = LAPG("MultiAgentPolicy", env, n_steps=10, seed=0)
    params = model.get_parameters()
    assert set(params["policy"]) == {n for n, _ in model.policy.named_parameters()}
    other = LAPG("MultiAgentPolicy", env, n_steps=10, seed=1)
    assert not th.equal(other.policy.actor.layers[0].weight, model.policy.actor.layers[0].weight)
    other.set_parameters(params, exact_match=True)
    for p, q in zip(model.policy.parameters(), other.policy.parameters(), strict=True):
        assert th.equal(p, q)


def test_policy_save_and_load_alone(tmp_path) -> None:
    policy = MultiAgentPolicy(spaces.Box(-1, 1, (3,), np.float32), ACTION_SPACES["box"], constant, n_agents=4,
                              net_arch=[5], activation_fn=th.nn.ReLU, log_std_init=-1.0)
    policy.save(tmp_path / "policy.pt")
    loaded = MultiAgentPolicy.load(tmp_path / "policy.pt")
    assert loaded.n_agents == 4 and loaded.net_arch == [5] and loaded.activation_fn is th.nn.ReLU
    for p, q in zip(policy.parameters(), loaded.parameters(), strict=True):
        assert th.equal(p, q)


def legacy_policies(obs_space, act_space, n_agents):
    """The pre-stacking layout: one SB3 ActorCriticPolicy per agent, state-dict keys agents.{j}.…"""
    th.manual_seed(5)
    olds = [ActorCriticPolicy(obs_space, act_space, constant, net_arch=[8, 6]) for _ in range(n_agents)]
    state = {f"agents.{j}.{k}": v for j, old in enumerate(olds) for k, v in old.state_dict().items()}
    return olds, state


@pytest.mark.parametrize("space_name", ["discrete", "box"])
def test_model_saved_before_stacking_gives_named_error_and_converts(space_name: str) -> None:
    obs_space, space = spaces.Box(-5, 5, (4,), np.float32), ACTION_SPACES[space_name]
    olds, state = legacy_policies(obs_space, space, 3)
    policy = MultiAgentPolicy(obs_space, space, constant, n_agents=3, net_arch=[8, 6])
    with pytest.raises(LegacyMultiAgentStateError, match="saved by an older sb3-lapg.*convert_legacy_state_dict"):
        policy.load_state_dict(state)
    policy.load_state_dict(convert_legacy_state_dict(state))
    obs = th.randn(6, 4)
    with th.no_grad():
        new = policy.get_distribution(obs).distribution
        for i in range(6):
            old = olds[i % 3].get_distribution(obs[i : i + 1]).distribution
            if space_name == "discrete":
                th.testing.assert_close(new.logits[i : i + 1], old.logits, rtol=1e-5, atol=1e-6)
            else:
                th.testing.assert_close(new.mean[i : i + 1], old.mean, rtol=1e-5, atol=1e-6)
                th.testing.assert_close(new.stddev[i : i + 1], old.stddev, rtol=1e-5, atol=1e-6)


def test_legacy_model_through_set_parameters_names_the_cause() -> None:
    env = cooperative_navigation_v0.agent_vec_env(n_copies=2, N=2, max_cycles=5)
    model = LAPG("MultiAgentPolicy", env, n_steps=10, seed=0)
    _, state = legacy_policies(env.observation_space, env.action_space, 2)
    with pytest.raises(LegacyMultiAgentStateError, match="older sb3-lapg"):
        model.set_parameters({"policy": state}, exact_match=True)


def test_bad_policy_arguments_are_named() -> None:
    box = spaces.Box(-1, 1, (2,), np.float32)
    with pytest.raises(ValueError, match="n_agents=0"):
        MultiAgentPolicy(box, spaces.Discrete(2), constant, n_agents=0)
    with pytest.raises(ValueError, match="use_sde=True"):
        MultiAgentPolicy(box, spaces.Discrete(2), constant, n_agents=2, use_sde=True)
    with pytest.raises(ValueError, match=r"net_arch\[1\]=-3"):
        MultiAgentPolicy(box, spaces.Discrete(2), constant, n_agents=2, net_arch=[4, -3])
    with pytest.raises(ValueError, match="net_arch=.*dict\\(pi"):
        MultiAgentPolicy(box, spaces.Discrete(2), constant, n_agents=2, net_arch=dict(qf=[4]))
    with pytest.raises(ValueError, match="observation_space=Dict.*allowed"):
        MultiAgentPolicy(spaces.Dict({"a": box}), spaces.Discrete(2), constant, n_agents=2)
    with pytest.raises(ValueError, match="share_parameters='yes'"):
        MultiAgentPolicy(box, spaces.Discrete(2), constant, n_agents=2, share_parameters="yes")


def test_multi_agent_policy_requires_grouped_env_and_vice_versa() -> None:
    env = cooperative_navigation_v0.agent_vec_env(n_copies=2, N=2, max_cycles=5)
    # docs/troubleshooting.md: MlpPolicy on an agent-grouped VecEnv makes the agents independent parallel learners
    # that share θ ("auto" resolves to the parallel setting for a single-agent policy; issue 23)
    assert LAPG("MlpPolicy", env).n_learners == 4
    with pytest.raises(ValueError, match="MultiAgentPolicy"):
        LAPG("MlpPolicy", env, setting="multi_agent")
    model = LAPG("MlpPolicy", env, setting="parallel", n_steps=10)  # agents as independent parallel learners
    assert model.n_learners == 4
