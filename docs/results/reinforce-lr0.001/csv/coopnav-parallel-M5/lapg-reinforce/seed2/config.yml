algo: lapg
entry: coopnav-parallel-M5
conf_file: zoo_configs/lapg.yml
source: zoo_configs/lapg.yml:42
seed: 2
n_timesteps: 250000
overrides:
  learning_rate: 0.001
estimator: reinforce
entry_as_read:
  env_id: sb3_lapg/CooperativeNavigation-v0
  n_envs: 5
  n_timesteps: 250000
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=[50, 20], activation_fn=nn.ReLU)
  env_kwargs:
    N: 2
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
  baseline: true
  n_steps: 200
  gamma: 0.99
  estimator: gpomdp
  D: 10
  sigma2: 0.0
