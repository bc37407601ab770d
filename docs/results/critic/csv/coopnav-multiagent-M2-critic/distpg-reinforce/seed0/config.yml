algo: distpg
entry: coopnav-multiagent-M2-critic
conf_file: /work/main/zoo_configs/distpg.yml
source: /work/main/zoo_configs/distpg.yml:166
seed: 0
n_timesteps: 64000
overrides: {}
estimator: reinforce
entry_as_read:
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 1
  n_timesteps: 64000
  policy: MultiAgentPolicy
  policy_kwargs: dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.Adam)
  env_kwargs:
    N: 2
    reward: lapg
    max_cycles: 20
    reward_coefs:
    - 1.0
    - 0.2
  vec_env_wrapper: sb3_lapg.zoo.wrappers.agent_learners
  learning_rate: 0.003
  baseline: critic
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp
