"""MultiAgentCnnPolicy: image observations per agent, a CNN per agent stacked over the agents. Its joint score
gradients equal a plain autograd loop over the agents, each with its own ordinary conv and linear layers built from
its block of θ; a short learn() runs through AgentVecEnv (a PettingZoo ParallelEnv of 2 agents with 1x8x8 images);
save/load round-trips; a non-image or channel-last observation space is one clear line."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from pettingzoo import ParallelEnv
from torch.nn import functional as F

from sb3_lapg import LAPG, DistPG
from sb3_lapg.common.multi_agent_cnn import MultiAgentCnnPolicy
from sb3_lapg.wrappers import AgentVecEnv

SIZE, HORIZON = 8, 4
MOVES = np.array([[0, 1], [0, -1], [1, 0], [-1, 0]])


class ImageGrid(ParallelEnv):
    """Two agents on an 8x8 grid, each seeing a 1x8x8 uint8 image of its own position (255) and the goal (128);
    agent m is rewarded by minus its own distance to the goal (heterogeneous losses)."""

    metadata = {"name": "image_grid_v0"}
    render_mode = None

    def __init__(self) -> None:
        self.possible_agents = ["agent_0", "agent_1"]
        self.agents: list[str] = []
        self._obs = spaces.Box(0, 255, (1, SIZE, SIZE), dtype=np.uint8)
        self._act = spaces.Discrete(4)
        self.rng = np.random.default_rng(0)

    def observation_space(self, agent):
        return self._obs

    def action_space(self, agent):
        return self._act

    def _images(self) -> dict[str, np.ndarray]:
        out = {}
        for m, agent in enumerate(self.possible_agents):
            image = np.zeros((1, SIZE, SIZE), np.uint8)
            image[0, self.goal[0], self.goal[1]] = 128
            image[0, self.pos[m, 0], self.pos[m, 1]] = 255
            out[agent] = image
        return out

    def reset(self, seed=None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.pos = self.rng.integers(0, SIZE, (2, 2))
        self.goal = self.rng.integers(0, SIZE, 2)
        self.t = 0
        return self._images(), {a: {} for a in self.agents}

    def step(self, actions):
        for m, agent in enumerate(self.possible_agents):
            self.pos[m] = np.clip(self.pos[m] + MOVES[int(actions[agent])], 0, SIZE - 1)
        self.t += 1
        rewards = {a: -float(np.abs(self.pos[m] - self.goal).sum()) for m, a in enumerate(self.possible_agents)}
        done = self.t >= HORIZON
        obs = self._images()
        if done:
            self.agents = []
        return obs, rewards, {a: False for a in obs}, {a: done for a in obs}, {a: {} for a in obs}


KWARGS = dict(net_arch=[8], cnn_layers=[[4, 3, 1], [4, 3, 2]])


def make_model(algo=LAPG, n_copies: int = 2, **policy_kwargs) -> LAPG:
    env = AgentVecEnv([ImageGrid for _ in range(n_copies)])
    return algo("MultiAgentCnnPolicy", env, n_steps=HORIZON, seed=0, policy_kwargs={**KWARGS, **policy_kwargs})


def plain_log_prob(policy: MultiAgentCnnPolicy, theta: dict[str, th.Tensor], obs: th.Tensor, actions: th.Tensor,
                   agent: int) -> th.Tensor:
    """log π_j(a | s) of agent j by ordinary per-agent layers: its own conv kernels (F.conv2d, no groups) and its
    own linear layers, read from its block of θ (member j, or 0 when shared)."""
    k = 0 if policy.share_parameters else agent
    h = obs.to(theta["actor.layers.0.weight"].dtype) / 255.0
    for i, (_, _, stride) in enumerate(policy.cnn_layers):
        h = F.relu(F.conv2d(h, theta[f"cnn.weights.{i}"][k], theta[f"cnn.biases.{i}"][k], stride=stride))
    h = h.reshape(h.shape[0], -1)
    n_layers = len(policy.net_arch) + 1
    for i in range(n_layers):
        h = h @ theta[f"actor.layers.{i}.weight"][k] + theta[f"actor.layers.{i}.bias"][k]
        if i < n_layers - 1:
            h = th.tanh(h)
    return th.log_softmax(h, dim=-1).gather(1, actions.long()[:, None])[:, 0]


@pytest.mark.parametrize("share", [False, True])
def test_score_gradients_equal_a_plain_autograd_loop_over_agents(share: bool) -> None:
    policy = make_model(share_parameters=share).policy
    gen = th.Generator().manual_seed(1)
    n_groups, length, n_w = 3, 5, 2
    obs = (th.rand(n_groups, length, 2, 1, SIZE, SIZE, generator=gen) * 255).round().to(th.uint8)
    actions = th.randint(0, 4, (n_groups, length, 2), generator=gen)
    weights = th.randn(n_groups, n_w, length, generator=gen, dtype=th.float32)
    got = policy.score_gradients(obs, actions, weights)
    names = [n for n, _ in policy.named_parameters()]
    assert names[0].startswith("actor.") and any(n.startswith("cnn.") for n in names)
    theta = {n: p.detach().double().clone().requires_grad_(True) for n, p in policy.named_parameters()}
    for g in range(n_groups):
        for w in range(n_w):
            total = sum((weights[g, w].double() * plain_log_prob(policy, theta, obs[g, :, j].double(),
                                                                 actions[g, :, j], j)).sum() for j in range(2))
            expected = th.cat([t.reshape(-1) for t in th.autograd.grad(total, [theta[n] for n in names])])
            th.testing.assert_close(got[g, w].double(), expected, rtol=1e-4, atol=1e-5)


def test_each_learners_gradient_is_its_own_weighting_of_the_joint_score() -> None:
    """learner_step's ∇̂_m is the gradient of learner m's weighting of the joint score (eq. (3)); checked on the
    rollout it collected, against the plain per-agent loop, with the estimator's weights taken from the batch."""
    model = make_model(algo=DistPG, n_copies=3)
    model.collect_round()
    step = model.learner_step()
    batch = step.batch
    policy = model.policy
    names = [n for n, _ in policy.named_parameters()]
    theta = {n: p.detach().double().clone().requires_grad_(True) for n, p in policy.named_parameters()}
    owner = np.asarray(batch.owner)
    expected = []
    for m in range(model.n_learners):
        total = 0.0
        for g in range(owner.shape[0]):
            for w in np.flatnonzero(owner[g] == m):
                for j in range(2):
                    total = total + (batch.weights[g, w].double() * plain_log_prob(
                        policy, theta, batch.observations[g, :, j].double(), batch.actions[g, :, j], j)).sum()
        grad = th.autograd.grad(total, [theta[n] for n in names])
        expected.append(th.cat([t.reshape(-1) for t in grad]) / float(batch.n_episodes[m]))
    th.testing.assert_close(step.fresh.double(), th.stack(expected), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("algo", [LAPG, DistPG])
def test_learns_saves_and_loads(algo, tmp_path) -> None:
    model = make_model(algo)
    assert model.n_learners == 2 and model.policy.n_agents == 2
    model.learn(HORIZON * 4 * 2)
    assert model.communication.n_iterations == 2
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip", env=model.env)
    assert isinstance(loaded.policy, MultiAgentCnnPolicy) and loaded.policy.cnn_layers == KWARGS["cnn_layers"]
    for (n, p), (n2, q) in zip(model.policy.named_parameters(), loaded.policy.named_parameters(), strict=True):
        assert n == n2 and th.equal(p, q)
    obs = model.env.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    loaded.learn(HORIZON * 4, reset_num_timesteps=False)
    assert loaded.communication.n_iterations == 3


def test_agents_own_their_cnn_blocks() -> None:
    """θ_j (agent_parameter_indices) holds agent j's conv kernels too: changing agent 1's block leaves agent 0's
    action probabilities unchanged."""
    policy = make_model().policy
    obs = th.randint(0, 256, (2, 1, SIZE, SIZE)).to(th.uint8)  # one copy: rows agent 0, agent 1
    before = policy.get_distribution(obs).distribution.probs.detach().clone()
    flat = th.nn.utils.parameters_to_vector(policy.parameters()).detach().clone()
    flat[policy.agent_parameter_indices(1)] += 0.5
    th.nn.utils.vector_to_parameters(flat, policy.parameters())
    after = policy.get_distribution(obs).distribution.probs.detach()
    th.testing.assert_close(after[0], before[0])
    assert not th.allclose(after[1], before[1])


@pytest.mark.parametrize(("space", "match"), [
    (spaces.Box(-1, 1, (4,), dtype=np.float32), r"needs image observations per agent, a Box of shape \(C, H, W\)"),
    (spaces.Discrete(3), "needs image observations per agent"),
    (spaces.Box(0, 255, (8, 8, 3), dtype=np.uint8), "channel-first"),
])
def test_a_non_image_space_is_one_line(space, match) -> None:
    with pytest.raises(ValueError, match=match) as error:
        MultiAgentCnnPolicy(space, spaces.Discrete(2), lambda _: 1e-3, n_agents=2)
    assert "\n" not in str(error.value)


def test_bad_cnn_layers_are_named() -> None:
    with pytest.raises(ValueError, match=r"cnn_layers\[0\]"):
        make_model(cnn_layers=[[4, 3]])


class MixedGrid(ImageGrid):
    """agent_1 sees a larger image than agent_0: heterogeneous observation spaces."""

    def observation_space(self, agent):
        return self._obs if agent == "agent_0" else spaces.Box(0, 255, (1, 2 * SIZE, 2 * SIZE), dtype=np.uint8)


def test_heterogeneous_image_spaces_are_one_line() -> None:
    with pytest.raises(ValueError, match="Heterogeneous agents are not") as error:
        AgentVecEnv([MixedGrid for _ in range(2)])
    assert "\n" not in str(error.value)
