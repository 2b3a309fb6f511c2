"""Tiny environments for the tests."""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class QuadraticBandit(gym.Env):
    """
    One-step episodes, constant observation; reward ``-||a - target||^2`` with ``target`` inside the bounds.
    The action space can be asymmetric and multi-dimensional, or have infinite bounds to test validation.
    """

    def __init__(self, low: Any = -1.0, high: Any = 1.0, action_dim: int = 2, target: float = 0.5):
        super().__init__()
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Box(low, high, shape=(action_dim,), dtype=np.float32)
        self.target = target

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.full(3, 0.5, dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward = -float(np.sum((np.asarray(action) - self.target) ** 2))
        return np.full(3, 0.5, dtype=np.float32), reward, True, False, {}


class DictObservation(gym.ObservationWrapper):
    """An env's Box observation as ``{"state": observation, "bias": [1.5]}``: Dict observations with Box entries."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        box = env.observation_space
        assert isinstance(box, spaces.Box)
        self.observation_space = spaces.Dict({"state": box, "bias": spaces.Box(1.0, 2.0, shape=(1,), dtype=np.float32)})

    def observation(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        return {"state": observation, "bias": np.full(1, 1.5, dtype=np.float32)}
