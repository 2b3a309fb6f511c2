# SAC: the paper's SB3 baselines, Table 3: [256, 256] ReLU policy and Q networks, lr 1e-3 (Adam), batch 512,
# tau 0.005, gamma 0.99, buffer 500k, 10k random warm-up steps, one gradient step per env step; automatic entropy
# coefficient (SB3's default); the paper's Table 3 lists no SAC-specific settings.
# n_timesteps: the paper's text gives no per-task budget (Figure 4 plots 10k-step iterations), so these are
# the budgets of RL Zoo's published benchmark (its `benchmark.md`, in the rl-baselines3-zoo repository).

Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"

Reacher-v5:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"

LunarLanderContinuous-v3:
  n_timesteps: 300000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"

BipedalWalker-v3:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"

Hopper-v5:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"

Walker2d-v5:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"

Ant-v5:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"

Humanoid-v5:
  n_timesteps: 2000000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"

HalfCheetah-v5:
  n_timesteps: 1000000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"

