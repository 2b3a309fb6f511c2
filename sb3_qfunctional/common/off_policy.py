"""
The one training loop shared by the Q-functional algorithms.

``QFunctional`` and ``QFunctionalTD3`` differ only in ``_state_value``: how a table of sampled target
Q-values ``[n_critics, batch, n_bootstrap_samples]`` becomes the bootstrapped value of each next state.
"""

import math
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import get_parameters_by_name, polyak_update

from sb3_qfunctional.common.policies import (
    CnnPolicy,
    CoefficientNetwork,
    MlpPolicy,
    MultiInputPolicy,
    QFunctionalPolicy,
    check_policy_kwargs,
    check_positive_int,
)

SelfBaseQFunctional = TypeVar("SelfBaseQFunctional", bound="BaseQFunctional")


def check_action_space(action_space: spaces.Space) -> spaces.Box:
    """Return the space if it is a ``Box`` with finite bounds, else raise a ``ValueError`` naming it."""
    if not isinstance(action_space, spaces.Box):
        raise ValueError(
            f"Q-functionals act by sampling a continuous action space: they need a gymnasium.spaces.Box, got {action_space}"
        )
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(
            f"Q-functionals sample actions uniformly within the bounds, which must be finite; got {action_space} "
            f"(low={action_space.low}, high={action_space.high})"
        )
    return action_space


class BaseQFunctional(OffPolicyAlgorithm):
    """
    Base class of the Q-functional algorithms (He, Lobel et al., AAAI 2023): value-based continuous control
    with a network that outputs the coefficients of a basis over actions. There is no actor network: actions
    and state values come from evaluating many sampled actions at once (one matrix product).

    Defaults follow the paper's Table 2.

    :param policy: The policy model to use (``"QFPolicy"``/``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``)
    :param env: The environment to learn from (if registered in Gym, can be str); its action space must be a bounded Box
    :param learning_rate: learning rate for Adam, or a schedule of the progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many uniformly random steps to collect before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1)
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (see ``train_freq``)
        Set to ``-1`` means to do as many gradient steps as steps done in the environment during the rollout.
    :param exploration_noise: standard deviation of the Gaussian noise added to the greedy action, in the scaled
        ``[-1, 1]`` action space, while collecting experience (0 turns it off). Ignored when ``action_noise`` is given.
    :param action_noise: an SB3 ``ActionNoise`` that replaces the default Gaussian ``exploration_noise``
    :param n_action_samples: number of sampled candidate actions evaluated to act (Eq. 6)
    :param n_bootstrap_samples: number of sampled candidate actions evaluated for each target value
    :param replay_buffer_class: Replay buffer class to use (for instance ``HerReplayBuffer``).
        If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
    :param n_steps: When ``n_steps > 1``, uses n-step returns (with the ``NStepReplayBuffer``)
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation (see ``QFunctionalPolicy``)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "QFPolicy": MlpPolicy,
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    #: number of critics when ``policy_kwargs`` does not say
    default_n_critics: ClassVar[int] = 1
    policy: QFunctionalPolicy
    q_net: CoefficientNetwork
    q_net_target: CoefficientNetwork

    def __init__(
        self,
        policy: str | type[QFunctionalPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 500_000,
        learning_starts: int = 10_000,
        batch_size: int = 512,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        exploration_noise: float = 0.05,
        action_noise: ActionNoise | None = None,
        n_action_samples: int = 1000,
        n_bootstrap_samples: int = 1000,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        # Validate before SB3 builds anything (its own action-space check is an assert, and the replay
        # buffer would be allocated before the policy could complain about the basis).
        n_action_samples = check_positive_int("n_action_samples", n_action_samples)
        self.n_bootstrap_samples = check_positive_int("n_bootstrap_samples", n_bootstrap_samples)
        if (
            isinstance(exploration_noise, bool)
            or not isinstance(exploration_noise, int | float)
            or not (math.isfinite(exploration_noise) and exploration_noise >= 0)
        ):
            raise ValueError(f"exploration_noise must be a finite number >= 0, got {exploration_noise!r}")
        policy_kwargs = {} if policy_kwargs is None else dict(policy_kwargs)
        if "n_action_samples" in policy_kwargs:
            raise ValueError("Pass n_action_samples to the algorithm, not in policy_kwargs")
        if env is not None:
            env = maybe_make_env(env, verbose)
            action_space = check_action_space(env.action_space)
            check_policy_kwargs(action_space, policy_kwargs, max(n_action_samples, self.n_bootstrap_samples))

        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=(spaces.Box,),
            support_multi_env=True,
        )
        self.exploration_noise = float(exploration_noise)
        self._n_action_samples = n_action_samples
        if _init_setup_model:
            self._setup_model()

    @property
    def n_action_samples(self) -> int:
        """Number of sampled candidates evaluated to act; setting it also updates the policy."""
        return self._n_action_samples

    @n_action_samples.setter
    def n_action_samples(self, value: int) -> None:
        self._n_action_samples = check_positive_int("n_action_samples", value)
        if getattr(self, "policy", None) is not None:
            self.policy.set_n_action_samples(self._n_action_samples)

    def _setup_model(self) -> None:
        # The policy is built from the user's policy_kwargs plus what the algorithm owns; the user's
        # dict itself is stored (and saved) unchanged.
        user_policy_kwargs = self.policy_kwargs
        self.policy_kwargs = {
            "n_critics": self.default_n_critics,
            **user_policy_kwargs,
            "n_action_samples": self.n_action_samples,
        }
        try:
            super()._setup_model()
        finally:
            self.policy_kwargs = user_policy_kwargs
        if self.action_noise is None and self.exploration_noise > 0:
            # Paper Table 2: N(0, 0.05) around the greedy action, in the scaled [-1, 1] space, where SB3 adds it.
            shape = cast(tuple[int, ...], self.action_space.shape)
            self.action_noise = NormalActionNoise(mean=np.zeros(shape), sigma=np.full(shape, self.exploration_noise))
        self._create_aliases()
        # Listed once, instead of walking the modules for .parameters() on every update.
        self._polyak_params = list(self.q_net.parameters())
        self._polyak_target_params = list(self.q_net_target.parameters())
        self.batch_norm_stats = get_parameters_by_name(self.q_net, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.q_net_target, ["running_"])

    def _create_aliases(self) -> None:
        self.q_net = self.policy.q_net
        self.q_net_target = self.policy.q_net_target

    def _state_value(self, next_q_values: th.Tensor) -> th.Tensor:
        """
        The bootstrapped value of each next state from its sampled target Q-values.

        :param next_q_values: ``[n_critics, batch, n_bootstrap_samples]``
        :return: ``[batch]``
        """
        raise NotImplementedError

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)

        losses, q_means, target_means = [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # For n-step replay, the discount factor is gamma**n_steps (when no early termination)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma

            with th.no_grad():
                # One candidate set shared by the whole batch: target Q is one GEMM [n_critics, B, F] @ [F, K].
                _, candidate_features = self.policy.sample_candidates(self.n_bootstrap_samples)  # [K, F]
                next_coefficients = self.q_net_target(replay_data.next_observations)  # [n_critics, B, F]
                next_q_values = self.policy.evaluate_shared(next_coefficients, candidate_features)  # [n_critics, B, K]
                next_values = self._state_value(next_q_values).unsqueeze(1)  # [B, 1]
                target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_values  # [B, 1]

            action_features = self.policy.basis(replay_data.actions)  # [B, F]
            current_q_values = self.policy.evaluate_paired(
                self.q_net(replay_data.observations), action_features
            )  # [n_critics, B]
            # Sum over critics of each critic's MSE, as SB3's TD3 does.
            loss = ((current_q_values - target_q_values.T) ** 2).mean(dim=1).sum()

            self.policy.optimizer.zero_grad()
            loss.backward()
            self.policy.optimizer.step()

            polyak_update(self._polyak_params, self._polyak_target_params, self.tau)
            # Copy running stats, see SB3 GH issue #996
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

            losses.append(loss.detach())
            q_means.append(current_q_values.detach().mean())
            target_means.append(target_q_values.mean())

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if losses:
            self.logger.record("train/critic_loss", th.stack(losses).mean().item())
            self.logger.record("train/q_mean", th.stack(q_means).mean().item())
            self.logger.record("train/target_q_mean", th.stack(target_means).mean().item())

    def learn(
        self: SelfBaseQFunctional,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "run",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBaseQFunctional:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "q_net",
            "q_net_target",
            "_polyak_params",
            "_polyak_target_params",
            "batch_norm_stats",
            "batch_norm_stats_target",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
