"""The NaN guard: non-finite env values and non-finite updates stop training with an error that says where."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_qfunctional import QFunctional, QFunctionalTD3
from sb3_qfunctional.common.finite_checks import (
    NonFiniteEnvError,
    NonFiniteTrainingError,
    UpdateChecks,
    check_env_values,
)

ALGOS = [QFunctional, QFunctionalTD3]
SMALL = dict(learning_starts=50, batch_size=16, n_action_samples=20, policy_kwargs=dict(net_arch=[16]), seed=0)


class RewardAt(gym.Env):
    """Observations in [-1, 1]; the reward is ``reward`` at the env's step ``bad_step`` (counted over episodes), else 0."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def __init__(self, reward: float, bad_step: int | None = None, observation: float = 0.5):
        self.reward, self.bad_step, self.observation, self.steps = reward, bad_step, observation, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.full(3, 0.5, dtype=np.float32), {}

    def step(self, action):
        self.steps += 1
        bad = self.bad_step is None or self.steps == self.bad_step
        reward = self.reward if bad else 0.0
        observation = np.full(3, self.observation if bad else 0.5, dtype=np.float32)
        return observation, reward, False, self.steps % 50 == 0, {}


@pytest.mark.parametrize("algo", ALGOS)
def test_a_nan_reward_from_the_env_is_reported_as_the_envs_with_its_step(algo):
    model = algo("MlpPolicy", RewardAt(float("nan"), bad_step=200), **SMALL)
    with pytest.raises(NonFiniteEnvError, match=r"environment returned a non-finite \(NaN or inf\) reward at env step 200"):
        model.learn(400)
    assert model.num_timesteps == 200
    assert not np.isnan(model.replay_buffer.rewards).any()  # it never reached the replay buffer


@pytest.mark.parametrize("algo", ALGOS)
def test_an_inf_observation_is_caught_before_vecnormalize_clips_it(algo):
    # Fixed statistics: VecNormalize clips the inf to a finite 10 (a check after it would see nothing wrong).
    env = VecNormalize(make_vec_env(lambda: RewardAt(0.0, bad_step=120, observation=float("inf")), n_envs=2), training=False)
    model = algo("MlpPolicy", env, **SMALL)
    with pytest.raises(NonFiniteEnvError, match=r"non-finite .*observation at env step 240"):  # 2 envs: 120 steps each
        model.learn(400)


@pytest.mark.parametrize("algo", ALGOS)
def test_rewards_that_overflow_the_squared_td_error_stop_at_the_first_update(algo):
    model = algo("MlpPolicy", RewardAt(1e30), **SMALL)  # finite rewards; (1e30)^2 overflows float32
    with pytest.raises(NonFiniteTrainingError) as error:
        model.learn(200)
    message = str(error.value)
    assert "the critic loss became non-finite (NaN or inf) at update 1 (env step 51)" in message
    assert "the largest |reward| in that batch was 1e+30" in message
    assert f"learning rate ({model.learning_rate:.3g})" in message
    assert model._n_updates == 1  # training stopped at the first train() call


def test_the_first_bad_update_of_several_gradient_steps_is_named():
    checks = UpdateChecks()
    import torch as th

    for step in range(4):
        loss = th.tensor(float("nan") if step >= 2 else 1.0)
        coefficients = th.full((2, 4, 3), float("inf") if step == 3 else 0.5)
        checks.add(loss, coefficients, th.tensor(0.1), th.tensor([[1.0], [-3.0]]))
    table = checks.table().numpy()
    with pytest.raises(NonFiniteTrainingError, match=r"the critic loss became non-finite .* at update 12 "):
        UpdateChecks.raise_if_any(table, first_update=10, step=500, learning_rate=1e-3)
    UpdateChecks.raise_if_any(table[:2], first_update=10, step=500, learning_rate=1e-3)  # the finite ones pass
    temperature = UpdateChecks()
    temperature.add(th.tensor(1.0), th.zeros(2, 4, 3), th.tensor(float("inf")), th.tensor([[float("nan")]]))
    with pytest.raises(NonFiniteTrainingError, match=r"the temperature became .* batch holds a non-finite reward"):
        UpdateChecks.raise_if_any(temperature.table().numpy(), first_update=1, step=60, learning_rate=1e-3)


def test_env_value_checks_cover_dicts_and_terminal_observations():
    check_env_values({"a": np.zeros(2), "b": np.ones(1)}, np.zeros(2), 5, [np.zeros(3)])
    with pytest.raises(NonFiniteEnvError, match="observation at env step 5"):
        check_env_values({"a": np.array([np.nan])}, np.zeros(1), 5, [])
    with pytest.raises(NonFiniteEnvError, match="terminal observation at env step 7"):
        check_env_values(np.zeros(3), np.zeros(1), 7, [np.array([np.inf])])
    check_env_values(np.array([1, 2], dtype=np.int64), np.zeros(1), 1, [])  # integer observations are never NaN


@pytest.mark.parametrize("algo", ALGOS)
def test_a_zero_dimensional_box_is_rejected_at_construction(algo):
    class Scalar(RewardAt):
        action_space = spaces.Box(np.array(-1.0, dtype=np.float32), np.array(1.0, dtype=np.float32))  # shape ()

    with pytest.raises(ValueError, match=r"0-d .*Box\(-1.0, 1.0, shape=\(1,\)\)"):
        algo("MlpPolicy", Scalar(0.0))
