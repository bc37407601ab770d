algo: distpg
entry: coopnav-parallel-M2-paper
conf_file: zoo_configs/distpg.yml
source: zoo_configs/distpg.yml:96
seed: 1
n_timesteps: 60000
overrides: {}
estimator: gpomdp
entry_as_read:
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 2
  n_timesteps: 60000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[30, 10], activation_fn=nn.ReLU, optimizer_class=th.optim.SGD,
    optimizer_kwargs=dict(momentum=0.6))
  env_kwargs:
    N: 2
    reward: lapg
    max_cycles: 20
  vec_env_wrapper:
  - sb3_lapg.zoo.wrappers.learner_reward_scales:
      reward_scales:
      - 1.0
      - 0.2
  learning_rate: 0.01
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp
