algo: lapg
entry: coopnav-multiagent-M5-critic
conf_file: /work/main/zoo_configs/lapg.yml
source: /work/main/zoo_configs/lapg.yml:242
seed: 1
n_timesteps: 150000
overrides: {}
estimator: reinforce
entry_as_read:
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 1
  n_timesteps: 150000
  policy: MultiAgentPolicy
  policy_kwargs: dict(net_arch=[50, 20], activation_fn=nn.ReLU, optimizer_class=th.optim.Adam)
  env_kwargs:
    N: 5
    reward: lapg
    max_cycles: 20
    reward_coefs:
    - 1.0
    - 0.5
    - 0.2
    - 0.1
    - 0.05
  vec_env_wrapper: sb3_lapg.zoo.wrappers.agent_learners
  learning_rate: 0.003
  baseline: critic
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp
  D: 10
  sigma2: 0.0
  innovation: stale
  upload: fresh
