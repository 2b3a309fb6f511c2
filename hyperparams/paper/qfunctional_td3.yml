# QFunctionalTD3 (the TD3 analogue: two critics, the target is the mean of the top 1 % = 10 of 1000 samples).
# Numbers: the paper's Table 2 (Q-functional benchmark settings) and the authors' configuration file:
# rank-3 Legendre basis, [256, 256] tanh coefficient network, 1000 samples to act and to bootstrap,
# lr 1e-4 (Adam), batch 512, tau 0.005, gamma 0.99, N(0, 0.05) exploration noise, buffer 500k,
# 10k uniformly random warm-up steps, one gradient step per env step; rewards clipped to +-20 (authors' file).
# n_timesteps: the paper's text gives no per-task budget (Figure 4 plots 10k-step iterations), so these are
# the budgets of RL Zoo's published benchmark (its `benchmark.md`, in the rl-baselines3-zoo repository).

Pendulum-v1:
  n_timesteps: 20000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-4
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  exploration_noise: 0.05
  n_action_samples: 1000
  n_bootstrap_samples: 1000
  top_n: 10
  env_wrapper:
    - gymnasium.wrappers.ClipReward:
        min_reward: -20
        max_reward: 20
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2)"

Reacher-v5:
  n_timesteps: 1000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-4
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  exploration_noise: 0.05
  n_action_samples: 1000
  n_bootstrap_samples: 1000
  top_n: 10
  env_wrapper:
    - gymnasium.wrappers.ClipReward:
        min_reward: -20
        max_reward: 20
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2)"

LunarLanderContinuous-v3:
  n_timesteps: 300000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-4
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  exploration_noise: 0.05
  n_action_samples: 1000
  n_bootstrap_samples: 1000
  top_n: 10
  env_wrapper:
    - gymnasium.wrappers.ClipReward:
        min_reward: -20
        max_reward: 20
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2)"

BipedalWalker-v3:
  n_timesteps: 1000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-4
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  exploration_noise: 0.05
  n_action_samples: 1000
  n_bootstrap_samples: 1000
  top_n: 10
  env_wrapper:
    - gymnasium.wrappers.ClipReward:
        min_reward: -20
        max_reward: 20
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2)"

Hopper-v5:
  n_timesteps: 1000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-4
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  exploration_noise: 0.05
  n_action_samples: 1000
  n_bootstrap_samples: 1000
  top_n: 10
  env_wrapper:
    - gymnasium.wrappers.ClipReward:
        min_reward: -20
        max_reward: 20
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2)"

Walker2d-v5:
  n_timesteps: 1000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-4
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  exploration_noise: 0.05
  n_action_samples: 1000
  n_bootstrap_samples: 1000
  top_n: 10
  env_wrapper:
    - gymnasium.wrappers.ClipReward:
        min_reward: -20
        max_reward: 20
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2)"

Ant-v5:
  n_timesteps: 1000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-4
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  exploration_noise: 0.05
  n_action_samples: 1000
  n_bootstrap_samples: 1000
  top_n: 10
  env_wrapper:
    - gymnasium.wrappers.ClipReward:
        min_reward: -20
        max_reward: 20
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2)"

Humanoid-v5:
  n_timesteps: 2000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-4
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  exploration_noise: 0.05
  n_action_samples: 1000
  n_bootstrap_samples: 1000
  top_n: 10
  env_wrapper:
    - gymnasium.wrappers.ClipReward:
        min_reward: -20
        max_reward: 20
  # interaction_order=None: the paper's whole basis (1140 terms at d = 17), which the class default ('auto') cuts to
  # its additive terms at this d
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2, interaction_order=None)"

HalfCheetah-v5:
  n_timesteps: 1000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-4
  batch_size: 512
  buffer_size: 500000
  learning_starts: 10000
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  exploration_noise: 0.05
  n_action_samples: 1000
  n_bootstrap_samples: 1000
  top_n: 10
  env_wrapper:
    - gymnasium.wrappers.ClipReward:
        min_reward: -20
        max_reward: 20
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2)"

