# The port's tests/test_config.yml of RL Zoo: a custom config that changes Pendulum's gravity (keys both lapg and
# distpg take; n_steps 100 so that --eval-freq/--save-freq 500 are 5 iterations of one learner)
Pendulum-v1:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  n_steps: 100
  learning_rate: 0.001
  # Change gravity
  env_kwargs:
    g: 0.0
