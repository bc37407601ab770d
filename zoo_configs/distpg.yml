# DistPG (plain distributed policy gradient, Algorithm 1 of the LAPG paper) hyper-parameters, RL Zoo format.
#
# The same entries as zoo_configs/lapg.yml without LAPG's own keys (D, xi, sigma2, sigma2_coef), so that
# `sb3-lapg compare` runs both algorithms on identical set-ups (tests/test_paper_configs.py checks it).
# See zoo_configs/lapg.yml for the paper's settings and why the main entries differ from them.

# REINFORCE (`--estimators reinforce` or -params estimator:reinforce) at the entries' stepsize 0.003 is unstable
# in the parallel entries (some seeds collapse after 150-200 iterations); at 0.001 (-params learning_rate:0.001)
# it learns stably (docs/reproduction.md).

# ---------------------------------------------------------------------------------------------- parallel RL
# M learners, each its own copy of an M-agent world with the joint action; learner m's reward is times c_m.
coopnav-parallel-M2:
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 2                       # M = 2 learners
  n_timesteps: 120000             # K = 300 iterations
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))"
  env_kwargs: {N: 2, reward: lapg, max_cycles: 20}
  vec_env_wrapper:
    - sb3_lapg.zoo.wrappers.learner_reward_scales:
        reward_scales: [1.0, 0.2]
  learning_rate: 0.003            # paper: 0.01 (does not learn, see above)
  baseline: true                  # paper: none
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

coopnav-parallel-M5:
  # Paper: each of the 5 learners solves a 5-agent world. With the 5-agent joint action (a team reward of 5
  # agents) PG did not move in 160 iterations here (-47.5 -> -47.3, entry coopnav-parallel-M5-N5); this entry gives
  # every learner a 2-agent world so that the 5-learner comparison of Fig. 4 is measurable in our budget.
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 5                       # M = 5 learners
  n_timesteps: 250000             # K = 250 iterations
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[50, 20], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))"
  env_kwargs: {N: 2, reward: lapg, max_cycles: 20}   # paper: N: 5
  vec_env_wrapper:
    - sb3_lapg.zoo.wrappers.learner_reward_scales:
        reward_scales: [1.0, 0.5, 0.2, 0.1, 0.05]
  learning_rate: 0.003
  baseline: true
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

coopnav-parallel-M5-N5:
  # The paper's M = 5 parallel set-up literally (5-agent worlds); does not learn within 300 iterations here.
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 5
  n_timesteps: 300000             # K = 300 iterations
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[50, 20], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))"
  env_kwargs: {N: 5, reward: lapg, max_cycles: 20}
  vec_env_wrapper:
    - sb3_lapg.zoo.wrappers.learner_reward_scales:
        reward_scales: [1.0, 0.5, 0.2, 0.1, 0.05]
  learning_rate: 0.003
  baseline: true
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

# --------------------------------------------------------------------------------------------- multi-agent RL
# One shared M-agent world; the learners are the agents (own networks, MultiAgentPolicy); agent m's reward is
# times c_m (env_kwargs.reward_coefs). n_envs = 1 world copy: N = 10 episodes of it per iteration.
coopnav-multiagent-M2:
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 1
  n_timesteps: 64000              # K = 160 iterations (M = 2 agent sub-envs)
  policy: MultiAgentPolicy
  policy_kwargs: "dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))"
  env_kwargs: {N: 2, reward: lapg, max_cycles: 20, reward_coefs: [1.0, 0.2]}
  vec_env_wrapper: sb3_lapg.zoo.wrappers.agent_learners
  learning_rate: 0.003
  baseline: true
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

coopnav-multiagent-M5:
  # Paper: N = 10 episodes per learner. With one world copy (N = 10) PG stayed flat for 120 iterations here
  # (-9.5 -> -9.8); 8 copies (N = 80 episodes of the shared world per iteration, the same n_steps) learn.
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 8                       # world copies (paper: 1)
  n_timesteps: 1200000            # K = 150 iterations (8 copies x 5 agent sub-envs x 200 steps)
  policy: MultiAgentPolicy
  policy_kwargs: "dict(net_arch=[50, 20], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))"
  env_kwargs: {N: 5, reward: lapg, max_cycles: 20, reward_coefs: [1.0, 0.5, 0.2, 0.1, 0.05]}
  vec_env_wrapper: sb3_lapg.zoo.wrappers.agent_learners
  learning_rate: 0.003
  baseline: true
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

coopnav-multiagent-M5-N10:
  # The paper's M = 5 multi-agent set-up literally: one world copy, N = 10 episodes per learner per iteration.
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 1
  n_timesteps: 150000             # K = 150 iterations (5 agent sub-envs x 200 steps)
  policy: MultiAgentPolicy
  policy_kwargs: "dict(net_arch=[50, 20], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))"
  env_kwargs: {N: 5, reward: lapg, max_cycles: 20, reward_coefs: [1.0, 0.5, 0.2, 0.1, 0.05]}
  vec_env_wrapper: sb3_lapg.zoo.wrappers.agent_learners
  learning_rate: 0.003
  baseline: true
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

# ------------------------------------------------------------------ the paper's set-ups with local critics
# The four set-ups as the paper states them (parallel M = 5 on 5-agent worlds, multi-agent M = 5 with one world copy,
# N = 10 episodes per learner per iteration), with every learner's own critic as the baseline (local, never
# uploaded) and Adam (stepsize 3e-3, the package default, calibrated in docs/reproduction.md). LAPG: eq. (15), D = 10, xi = 1/D,
# sigma2 = 0, the movement term 'gradient' (the derivation's ||alpha grad||^2, the form that keeps its scale under Adam).
coopnav-parallel-M2-critic:
  # Fig. 3: 2 learners, each its own 2-agent world.
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 2
  n_timesteps: 120000             # K = 300 iterations
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.Adam)"
  env_kwargs: {N: 2, reward: lapg, max_cycles: 20}
  vec_env_wrapper:
    - sb3_lapg.zoo.wrappers.learner_reward_scales:
        reward_scales: [1.0, 0.2]
  learning_rate: 0.003
  baseline: critic
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

coopnav-parallel-M5-homogeneous-critic:
  # Not in the paper: 5 equal learners (all reward scales 1), each its own 2-agent world, N = 10.
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 5
  n_timesteps: 200000             # K = 200 iterations
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.Adam)"
  env_kwargs: {N: 2, reward: lapg, max_cycles: 20}
  learning_rate: 0.003
  baseline: critic
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

coopnav-parallel-M16-critic:
  # Not in the paper (issue 24's sweep): 16 heterogeneous learners (reward scales 1 ... 0.05, geometric), each
  # its own 2-agent world, N = 10.
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 16
  n_timesteps: 480000             # K = 150 iterations
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.Adam)"
  env_kwargs: {N: 2, reward: lapg, max_cycles: 20}
  vec_env_wrapper:
    - sb3_lapg.zoo.wrappers.learner_reward_scales:
        reward_scales: [1.0, 0.819, 0.671, 0.549, 0.45, 0.368, 0.302, 0.247, 0.202, 0.166, 0.136, 0.111, 0.091,
                        0.075, 0.061, 0.05]
  learning_rate: 0.003
  baseline: critic
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

coopnav-parallel-M5-critic:
  # Fig. 4: 5 learners, each its own 5-agent world (the paper's).
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 5
  n_timesteps: 200000             # K = 200 iterations
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[50, 20], activation_fn=nn.ReLU, optimizer_class=th.optim.Adam)"
  env_kwargs: {N: 5, reward: lapg, max_cycles: 20}
  vec_env_wrapper:
    - sb3_lapg.zoo.wrappers.learner_reward_scales:
        reward_scales: [1.0, 0.5, 0.2, 0.1, 0.05]
  learning_rate: 0.003
  baseline: critic
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

coopnav-multiagent-M2-critic:
  # Fig. 5: the 2 agents of one world are the learners.
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 1
  n_timesteps: 64000              # K = 160 iterations
  policy: MultiAgentPolicy
  policy_kwargs: "dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.Adam)"
  env_kwargs: {N: 2, reward: lapg, max_cycles: 20, reward_coefs: [1.0, 0.2]}
  vec_env_wrapper: sb3_lapg.zoo.wrappers.agent_learners
  learning_rate: 0.003
  baseline: critic
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

coopnav-multiagent-M5-critic:
  # Fig. 6: the 5 agents of one world copy, N = 10 (the paper's).
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 1
  n_timesteps: 150000             # K = 150 iterations
  policy: MultiAgentPolicy
  policy_kwargs: "dict(net_arch=[50, 20], activation_fn=nn.ReLU, optimizer_class=th.optim.Adam)"
  env_kwargs: {N: 5, reward: lapg, max_cycles: 20, reward_coefs: [1.0, 0.5, 0.2, 0.1, 0.05]}
  vec_env_wrapper: sb3_lapg.zoo.wrappers.agent_learners
  learning_rate: 0.003            # 1e-3 here: -9.22 +- 0.09 after 150 iterations, at random (docs/reproduction.md)
  baseline: critic
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp

# ------------------------------------------------------------------------- the paper's literal settings
# stepsize 0.01, no baseline: kept so that the negative result can be re-run (it does not learn).
coopnav-parallel-M2-paper:
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 2
  n_timesteps: 60000              # K = 150
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))"
  env_kwargs: {N: 2, reward: lapg, max_cycles: 20}
  vec_env_wrapper:
    - sb3_lapg.zoo.wrappers.learner_reward_scales:
        reward_scales: [1.0, 0.2]
  learning_rate: 0.01
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp
  baseline: false                 # the paper's estimator (the package default is the critic)

coopnav-multiagent-M2-paper:
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 1
  n_timesteps: 60000              # K = 150
  policy: MultiAgentPolicy
  policy_kwargs: "dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))"
  env_kwargs: {N: 2, reward: lapg, max_cycles: 20, reward_coefs: [1.0, 0.2]}
  vec_env_wrapper: sb3_lapg.zoo.wrappers.agent_learners
  learning_rate: 0.01
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp
  baseline: false                 # the paper's estimator (the package default is the critic)

# ------------------------------------------------------------------------------------- Gymnasium classics
# M = 5 heterogeneous learners (reward scales), episodes cut at T = 100 (CartPole) / T = 200 (Pendulum).
CartPole-v1:
  n_envs: 5
  n_timesteps: 250000             # K = 50 iterations of 5 x 1000 steps
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[32, 32], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))"
  env_kwargs: {max_episode_steps: 100}
  vec_env_wrapper:
    - sb3_lapg.zoo.wrappers.learner_reward_scales:
        reward_scales: [1.0, 0.5, 0.2, 0.1, 0.05]
  learning_rate: 0.001
  baseline: true
  n_steps: 1000                   # N = 10 episodes of at most T = 100 steps
  gamma: 0.99
  estimator: gpomdp

Pendulum-v1:
  n_envs: 5
  n_timesteps: 1000000            # K = 100 iterations of 5 x 2000 steps (not tuned: a working example)
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.Tanh, log_std_init=-0.5, optimizer_class=th.optim.SGD, optimizer_kwargs=dict(momentum=0.6))"
  vec_env_wrapper:
    - sb3_lapg.zoo.wrappers.learner_reward_scales:
        reward_scales: [1.0, 0.5, 0.2, 0.1, 0.05]
  learning_rate: 0.0001
  baseline: true
  n_steps: 2000                   # N = 10 episodes of T = 200 steps (Pendulum's time limit)
  gamma: 0.99
  estimator: gpomdp

Acrobot-v1:                       # the package defaults, as measured in docs/benchmarks.md ("Defaults")
  n_envs: 5
  n_timesteps: 100000             # K = 40 iterations of 5 x 500 steps
  policy: MlpPolicy
