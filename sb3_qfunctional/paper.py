"""
The paper's exact settings (Table 2 and the authors' configuration file) in Python, one step away whatever the class
defaults become::

    from sb3_qfunctional import QFunctionalTD3, paper

    model = QFunctionalTD3("QFPolicy", paper.clip_reward(env), **paper.hyperparams("qfunctional_td3"))

``hyperparams/paper/{algo}.yml`` holds the same numbers for RL Zoo's ``--conf-file``.
"""

from typing import Any

import gymnasium as gym
from gymnasium.wrappers import ClipReward
from torch import nn

#: The authors clip rewards to +-20 (an environment-side choice: a wrapper, not an algorithm setting).
REWARD_CLIP = 20.0


def hyperparams(algo: str = "qfunctional_td3") -> dict[str, Any]:
    """
    The keyword arguments of ``QFunctional`` (``algo="qfunctional"``) or ``QFunctionalTD3`` (``"qfunctional_td3"``)
    with the paper's settings: the whole rank-3 Legendre basis, [256, 256] tanh coefficient networks, 1000 samples to
    act and to bootstrap (top 10 for the TD3 analogue), lr 1e-4, batch 512, tau 0.005, gamma 0.99, N(0, 0.05)
    exploration noise, a 500k buffer, 10k random warm-up steps, one gradient step per env step, a target network, no
    normalisation and no action optimizer. A new dict on every call.
    """
    if algo not in ("qfunctional", "qfunctional_td3"):
        raise ValueError(f"Unknown algo {algo!r}: use 'qfunctional' or 'qfunctional_td3'")
    settings: dict[str, Any] = dict(
        learning_rate=1e-4,
        buffer_size=500_000,
        learning_starts=10_000,
        batch_size=512,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        exploration_noise=0.05,
        n_action_samples=1000,
        n_bootstrap_samples=1000,
        target_network=True,
        action_optimizer=None,
        policy_kwargs=dict(
            basis="legendre",
            rank=3,
            interaction_order=None,  # the whole basis, also at d > 9 (the class default, "auto", bounds it there)
            net_arch=[256, 256],
            activation_fn=nn.Tanh,
            normalization=None,
            n_critics=2 if algo == "qfunctional_td3" else 1,
        ),
    )
    if algo == "qfunctional_td3":
        settings["top_n"] = 10
    return settings


def clip_reward(env: gym.Env) -> gym.Env:
    """``env`` with the authors' reward clipping to ``[-20, 20]``."""
    return ClipReward(env, -REWARD_CLIP, REWARD_CLIP)
