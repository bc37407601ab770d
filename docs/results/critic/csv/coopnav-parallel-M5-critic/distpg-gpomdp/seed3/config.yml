algo: distpg
entry: coopnav-parallel-M5-critic
conf_file: /work/main/zoo_configs/distpg.yml
source: /work/main/zoo_configs/distpg.yml:149
seed: 3
n_timesteps: 200000
overrides: {}
estimator: gpomdp
entry_as_read:
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 5
  n_timesteps: 200000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[50, 20], activation_fn=nn.ReLU, optimizer_class=th.optim.Adam)
  env_kwargs:
    N: 5
    reward: lapg
    max_cycles: 20
  vec_env_wrapper:
  - sb3_lapg.zoo.wrappers.learner_reward_scales:
      reward_scales:
      - 1.0
      - 0.5
      - 0.2
      - 0.1
      - 0.05
  learning_rate: 0.003
  baseline: critic
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp
