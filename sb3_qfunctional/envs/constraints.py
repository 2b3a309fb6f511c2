"""
Constrained action spaces: a wrapper that declares an env's feasible actions, and the constraints of the reference
tasks.

A constraint is a callable ``constraint(actions, observations) -> mask``:

- ``actions``: a float tensor ``[K, d]`` in the env's own action units (what ``env.step`` receives);
- ``observations``: a ``[B, ...]`` tensor in the env's own units (a dict of them for dict spaces);
- the mask: a bool tensor, ``[K]`` for a constraint that does not depend on the state, or ``[B, K]``.

``ActionConstraintWrapper`` puts the constraint on the env as its ``action_constraint`` attribute, where an
algorithm finds it (``get_wrapper_attr``, or ``get_attr`` on a vectorised env), and applies the env's own rule to the
infeasible actions that an algorithm ignoring the constraint sends. Constraints are plain classes (not closures), so
that SB3's cloudpickle saves them with a model.
"""

import math
from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch as th

from sb3_qfunctional.common.validation import check_choice

ActionConstraint = Callable[[th.Tensor, Any], th.Tensor]

#: What ``ActionConstraintWrapper`` does with an infeasible action.
ON_VIOLATION = ("zero", "raise", "none")


def as_tensor_observations(observation: Any) -> Any:
    """One observation as a batch of one, ``[1, ...]`` float tensors (a dict of them for dict observations)."""
    if isinstance(observation, dict):
        return {key: as_tensor_observations(value) for key, value in observation.items()}
    return th.as_tensor(np.asarray(observation, dtype=np.float32)).unsqueeze(0)


def check_mask(mask: Any, n_actions: int, batch_size: int) -> th.Tensor:
    """
    The constraint's output as a ``[batch_size, n_actions]`` bool tensor; a ``ValueError`` naming the shapes expected
    when it is not a bool tensor of shape ``[n_actions]`` or ``[batch_size, n_actions]``.
    """
    if not isinstance(mask, th.Tensor):
        raise ValueError(
            f"An action constraint must return a torch bool tensor of shape [K] = [{n_actions}] or [B, K] = "
            f"[{batch_size}, {n_actions}], got a {type(mask).__name__}"
        )
    if mask.dtype != th.bool:
        raise ValueError(
            f"An action constraint must return a bool tensor (the feasibility mask) of shape [K] = [{n_actions}] or "
            f"[B, K] = [{batch_size}, {n_actions}], got dtype {mask.dtype} and shape {list(mask.shape)} "
            "(a comparison such as `actions.norm(dim=1) <= 1` gives a bool tensor)"
        )
    if tuple(mask.shape) == (n_actions,):
        return mask.expand(batch_size, n_actions)
    if tuple(mask.shape) == (batch_size, n_actions):
        return mask
    raise ValueError(
        f"An action constraint must return a mask of shape [K] = [{n_actions}] (state-independent) or [B, K] = "
        f"[{batch_size}, {n_actions}] for {n_actions} actions and {batch_size} observations, got {list(mask.shape)}"
    )


class ActionConstraintWrapper(gym.Wrapper):
    """
    Declare an env's feasible actions, and apply the env's rule to the infeasible ones it receives.

    :param env: the env (its action space must be a ``Box``)
    :param constraint: ``constraint(actions [K, d], observations [B, ...]) -> bool mask [K] or [B, K]`` (module doc)
    :param on_violation: ``"zero"``: the env gets a zero action that step (zero torque; the action nearest zero when
        zero lies outside the bounds), and where the env has a
        ``control_cost(action)`` method (the MuJoCo tasks) the control cost is still charged on the commanded action;
        ``"raise"``: a ``ValueError``; ``"none"``: the action goes through unchanged. Every rule counts the
        violation in ``n_violations`` and reports ``info["action_feasible"]`` and ``info["episode_violations"]``
        (the violations so far in the episode: ``Monitor(info_keywords=("episode_violations",))`` logs each episode's).
    """

    def __init__(self, env: gym.Env, constraint: ActionConstraint, on_violation: str = "zero"):
        super().__init__(env)
        if not isinstance(env.action_space, gym.spaces.Box):
            raise ValueError(f"ActionConstraintWrapper needs a Box action space, got {env.action_space}")
        if not callable(constraint):
            raise ValueError(f"constraint must be callable(actions, observations) -> mask, got {constraint!r}")
        check_choice("on_violation", on_violation, ON_VIOLATION)
        self.action_constraint = constraint
        self.on_violation = on_violation
        self.n_violations = 0
        self.n_steps = 0
        self.episode_violations = 0
        self._observation: Any = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(**kwargs)
        self._observation = observation
        self.episode_violations = 0
        return observation, info

    def is_feasible(self, action: np.ndarray) -> bool:
        """Whether ``action`` (env units) is feasible at the current observation."""
        if self._observation is None:
            raise RuntimeError("ActionConstraintWrapper: call reset() before step()")
        actions = th.as_tensor(np.asarray(action, dtype=np.float32).reshape(1, -1))
        mask = check_mask(self.action_constraint(actions, as_tensor_observations(self._observation)), 1, 1)
        return bool(mask[0, 0])

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float32)
        feasible = self.is_feasible(action)
        self.n_steps += 1
        sent = action
        if not feasible:
            self.n_violations += 1
            self.episode_violations += 1
            if self.on_violation == "raise":
                raise ValueError(
                    f"Infeasible action {action.tolist()} at step {self.n_steps} of this env (on_violation='raise')"
                )
            if self.on_violation == "zero":  # (the action nearest zero when zero is outside the bounds)
                space = self.env.action_space
                assert isinstance(space, gym.spaces.Box)
                sent = np.clip(np.zeros_like(action), space.low, space.high)
        observation, reward, terminated, truncated, info = self.env.step(sent)
        if sent is not action:
            extra_cost = self._extra_control_cost(action, sent)
            reward = float(reward) - extra_cost
            if "reward_ctrl" in info:
                info["reward_ctrl"] = float(info["reward_ctrl"]) - extra_cost
        self._observation = observation
        info["action_feasible"] = feasible
        info["episode_violations"] = self.episode_violations
        return observation, reward, terminated, truncated, info

    def _extra_control_cost(self, commanded: np.ndarray, sent: np.ndarray) -> float:
        control_cost = getattr(self.env.unwrapped, "control_cost", None)
        if control_cost is None:
            return 0.0
        return float(control_cost(commanded)) - float(control_cost(sent))


def exact_dtype(device: th.device) -> th.dtype:
    """
    The dtype in which the reference constraints decide feasibility: float64 (float32 on MPS, which has none).

    The algorithms ask about thousands of actions at once and the env's wrapper about one, and a float32 matrix
    product rounds differently for different batch shapes: an action within about 1e-6 of the boundary could pass
    the algorithm's mask and then be refused by the env. Products of float32 values are exact in float64, so the two
    answers agree (tested on actions placed on the boundary).
    """
    return th.float32 if device.type == "mps" else th.float64


def unit_ball_volume(dim: int) -> float:
    """The volume of the unit ball in ``dim`` dimensions, ``pi^(d/2) / Gamma(d/2 + 1)``."""
    return math.pi ** (dim / 2) / math.gamma(dim / 2 + 1)


class HypersphereUnion:
    """
    Feasible actions: a union of hyperspheres in the action space normalised to ``[0, 1]^d``
    (``(a - low) / (high - low)``). State-independent: the mask is ``[K]``.

    :param low: the action space's lower bounds ``[d]``
    :param high: its upper bounds ``[d]``
    :param centers: ``[n_spheres, d]`` in ``[0, 1]^d``
    :param radius: the spheres' radius, in the normalised space
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, centers: np.ndarray, radius: float):
        self.low = np.asarray(low, dtype=np.float32)
        self.high = np.asarray(high, dtype=np.float32)
        self.centers = np.asarray(centers, dtype=np.float32)
        self.radius = float(radius)

    @classmethod
    def q3c(cls, action_space: gym.spaces.Box, volume_multiplier: float, seed: int = 123) -> "HypersphereUnion":
        """
        Q3C's restricted tasks: ``33 d`` spheres with centres uniform in ``[0, 1]^d`` from ``seed``, each of volume
        ``0.6 d / (33 d)`` times ``volume_multiplier`` (the radius of a d-ball of that volume).
        """
        dim = int(np.prod(action_space.shape))
        n_spheres = 33 * dim
        centers = np.random.RandomState(seed).random_sample(size=(n_spheres, dim))
        volume = 0.6 * dim / n_spheres * volume_multiplier
        radius = (volume / unit_ball_volume(dim)) ** (1.0 / dim)
        return cls(action_space.low, action_space.high, centers, radius)

    def __call__(self, actions: th.Tensor, observations: Any = None) -> th.Tensor:
        dtype = exact_dtype(actions.device)
        low = th.as_tensor(self.low, device=actions.device, dtype=dtype)
        high = th.as_tensor(self.high, device=actions.device, dtype=dtype)
        centers = th.as_tensor(self.centers, device=actions.device, dtype=dtype)
        normalised = (actions.to(dtype) - low) / (high - low)  # [K, d]
        # Pairwise differences, not cdist's matrix-product form, whose rounding depends on the batch's shape.
        distances = th.cdist(normalised, centers, compute_mode="donot_use_mm_for_euclid_dist")  # [K, n_spheres]
        return (distances < self.radius).any(dim=1)  # [K]


class PowerLimit:
    """
    Feasible actions: ``sum_i |w_i a_i| <= max_power``, with ``w_i`` the joint angular velocities read from the
    observation at ``velocity_indices`` (the action-constrained RL benchmark's HalfCheetah constraint). The mask is
    ``[B, K]``.
    """

    def __init__(self, velocity_indices: list[int], max_power: float = 20.0):
        self.velocity_indices = list(velocity_indices)
        self.max_power = float(max_power)

    def __call__(self, actions: th.Tensor, observations: th.Tensor) -> th.Tensor:
        dtype = exact_dtype(actions.device)
        velocities = observations[:, self.velocity_indices].to(dtype).abs()  # [B, d]
        return velocities @ actions.to(dtype).abs().T <= self.max_power  # [B, K]
