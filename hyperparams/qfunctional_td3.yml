# The recommended settings of this package (what `python -m sb3_qfunctional.zoo train` and the compare tool use by
# default). Every entry is the paper's, as in hyperparams/paper/qfunctional_td3.yml, except these:
# - Hopper-v5, Walker2d-v5, HalfCheetah-v5 and Pendulum-v1 take the sample-efficiency study's choice,
#   `relu_layer_norm`: lr 1e-3, 5k random warm-up steps, and ReLU coefficient networks with LayerNorm after each
#   hidden linear layer. It passed issue 39's screen on HalfCheetah-v5 and its confirmation on Walker2d-v5 and
#   Hopper-v5, by rules written before their runs (the notes of benchmarks/results/ablations_HalfCheetah-v5_100k.md),
#   and Pendulum-v1's recheck found it no worse there (ablations_Pendulum-v1_20k.md). The five-seed study of
#   benchmarks/results/mujoco_100k.md ran with these entries.
# - LunarLanderContinuous-v3 keeps `lr1e-3_ls5k` (lr 1e-3 and 5k warm-up steps, QFunctionalTD3's class defaults)
#   because its recheck found `relu_layer_norm` worse there (IQM -249.0 over seeds 100-101, against lr1e-3_ls5k's
#   179.7 over seeds 100-102: ablations_LunarLanderContinuous-v3_100k.md); so the class defaults keep it too.
# - Ant-v5 takes its own choice by the study's per-task rule (written 2026-12-21, ablations_Hopper-v5_100k.md):
#   `multiscale_warmup_fourier`, that is lr1e-3_ls5k with the rank-3 Fourier basis, multiscale candidates and a
#   multiscale random warm-up (benchmarks/results/ablations_Ant-v5_100k.md); issue 39's amendment of 2026-12-24
#   04:50 UTC keeps it.
# - Humanoid-v5 takes `relu_layer_norm_order1` (relu_layer_norm with interaction_order=1), by the amendment of
#   2026-12-25 to its study's rule (benchmarks/results/humanoid_cost.md), after the rule's first configuration
#   (`order1`: lr1e-3_ls5k with interaction_order=1, tanh networks).
# The constrained tasks at the end keep the paper's settings.
# The paper's settings (QFunctionalTD3, the TD3 analogue: two critics, the target is the mean of the top 1 % = 10 of
# 1000 samples). Numbers: the paper's Table 2 (Q-functional benchmark settings) and the authors' configuration file:
# rank-3 Legendre basis, [256, 256] tanh coefficient network, 1000 samples to act and to bootstrap,
# lr 1e-4 (Adam), batch 512, tau 0.005, gamma 0.99, N(0, 0.05) exploration noise, buffer 500k,
# 10k uniformly random warm-up steps, one gradient step per env step; rewards clipped to +-20 (authors' file).
# n_timesteps: the paper's text gives no per-task budget (Figure 4 plots 10k-step iterations), so these are
# the budgets of RL Zoo's published benchmark (its `benchmark.md`, in the rl-baselines3-zoo repository).

Pendulum-v1:
  n_timesteps: 20000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 5000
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
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.ReLU, n_critics=2, normalization='layer_norm')"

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
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 5000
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
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 5000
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
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.ReLU, n_critics=2, normalization='layer_norm')"

Walker2d-v5:
  n_timesteps: 1000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 5000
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
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.ReLU, n_critics=2, normalization='layer_norm')"

Ant-v5:
  n_timesteps: 1000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 5000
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
  policy_kwargs: "dict(basis='fourier', rank=3, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2, sample_distribution='multiscale')"
  warmup_distribution: 'multiscale'

# Humanoid-v5 (d = 17): the rule of benchmarks/results/humanoid_cost.md, written before any Humanoid-v5 run: the
# class defaults (lr1e-3_ls5k) with the rank-3 Legendre basis cut to its additive terms (interaction_order=1, 52
# features against 1140), the largest order whose update at batch 512 is nearest SAC's; the rule's target, at most
# SAC's, is missed there (1.06x, measured under load: basis_cost.md). Its amendment of 2026-12-25 (same file, written
# before its runs) screened ReLU and LayerNorm after each hidden layer against it on seeds 100-101, and they passed
# its bar (at least 10 % above on the mean): ablations_Humanoid-v5_100k.md.
Humanoid-v5:
  n_timesteps: 2000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 5000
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
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.ReLU, n_critics=2, normalization='layer_norm', interaction_order=1)"

HalfCheetah-v5:
  n_timesteps: 1000000
  policy: 'QFPolicy'
  learning_rate: !!float 1e-3
  batch_size: 512
  buffer_size: 500000
  learning_starts: 5000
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
  policy_kwargs: "dict(basis='legendre', rank=3, net_arch=[256, 256], activation_fn=nn.ReLU, n_critics=2, normalization='layer_norm')"

# The constrained tasks (sb3_qfunctional.envs.restricted): the paper's settings of the unconstrained task they wrap,
# written out in full (no YAML anchors). Their benchmark (benchmarks/constrained.py) ran before the study chose, and
# adds `learning_rate:0.001 learning_starts:5000` on the command line; keeping these entries as they were keeps its
# finished runs valid (a run is reused only while its YAML entry is unchanged).

HopperRestricted-v5:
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

HalfCheetahRestricted-v5:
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

Walker2dRestricted-v5:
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

HalfCheetahPowerLimit-v5:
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
