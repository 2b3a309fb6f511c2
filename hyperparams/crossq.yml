# sb3-contrib CrossQ with RL Zoo's own tuned settings (rl_zoo3 2.9.2, hyperparams/crossq.yml).
# MuJoCo: the zoo has entries only for the -v4 ids; its shared MuJoCo entry (lr 1e-3, 5k warm-up, policy_delay 3,
# a [2048, 2048] BatchRenorm critic, no target network) is applied here to the -v5 ids.

Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  policy_delay: 2
  policy_kwargs: "dict(net_arch=[256, 256])"

LunarLanderContinuous-v3:
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  buffer_size: 1000000
  learning_starts: 10000

HalfCheetah-v5: &mujoco-defaults
  n_timesteps: !!float 5e6
  policy: 'MlpPolicy'
  buffer_size: 1000000
  learning_rate: !!float 1e-3
  learning_starts: 5000
  policy_delay: 3
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], qf=[2048, 2048]))"

Ant-v5:
  <<: *mujoco-defaults

Hopper-v5:
  <<: *mujoco-defaults

Walker2d-v5:
  <<: *mujoco-defaults

Humanoid-v5:
  <<: *mujoco-defaults

# The constrained tasks (sb3_qfunctional.envs.restricted): the settings of the unconstrained task they wrap.

HopperRestricted-v5:
  <<: *mujoco-defaults

HalfCheetahRestricted-v5:
  <<: *mujoco-defaults

Walker2dRestricted-v5:
  <<: *mujoco-defaults

HalfCheetahPowerLimit-v5:
  <<: *mujoco-defaults
