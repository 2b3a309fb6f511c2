"""The bimodal bandit of the paper's Figure 5 (entropy-regularised RL)."""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: Centres of the two Gaussian bumps of the reward.
MODES = (-0.5, 0.5)
#: Standard deviation (width) of each bump.
MODE_WIDTH = 0.2
#: Height of each bump.
MODE_HEIGHT = 1.0


def bandit_reward(actions: np.ndarray) -> np.ndarray:
    """
    The reward of ``BimodalBandit-v0`` for any array of 1-D actions:
    ``sum_m MODE_HEIGHT * exp(-(a - m)^2 / (2 MODE_WIDTH^2))`` over the modes ``m = -0.5, +0.5``.
    """
    actions = np.asarray(actions, dtype=np.float64)
    bumps = [MODE_HEIGHT * np.exp(-((actions - mode) ** 2) / (2 * MODE_WIDTH**2)) for mode in MODES]
    return np.sum(bumps, axis=0)


def optimal_soft_policy(grid: np.ndarray, temperature: float) -> np.ndarray:
    """
    The optimal entropy-regularised policy ``pi(a) ∝ exp(r(a) / tau)`` on [-1, 1], as probabilities of the
    points of an even ``grid`` (they sum to 1).
    """
    logits = bandit_reward(grid) / temperature
    weights = np.exp(logits - logits.max())
    return weights / weights.sum()


class BimodalBandit(gym.Env):
    """
    One-step episodes with a constant observation (``[0.]``) and a 1-D action in [-1, 1]. The reward is the sum
    of two Gaussian bumps of height ``MODE_HEIGHT = 1`` and width (std) ``MODE_WIDTH = 0.2``, centred at -0.5 and
    +0.5 (``bandit_reward``): both modes are equally good, so the optimal soft policy is bimodal, which a
    squashed Gaussian (SAC) cannot represent and a Boltzmann policy over sampled actions can.
    """

    def __init__(self) -> None:
        super().__init__()
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(1), -1.0, 1.0)
        return np.zeros(1, dtype=np.float32), float(bandit_reward(action)[0]), True, False, {}
