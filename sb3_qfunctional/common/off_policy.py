"""
The one training loop shared by the Q-functional algorithms.

``QFunctional`` and ``QFunctionalTD3`` differ only in ``_hard_state_value``: how a table of sampled target
Q-values ``[batch, n_bootstrap_samples]`` (already reduced over the critics) becomes the bootstrapped value of each
next state. With an entropy coefficient (``ent_coef``), both use the soft value of Eq. 7 instead. The TD target reads
in one function, ``_critic_loss``, in the paper's order.
"""

import io
import math
import pathlib
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import get_parameters_by_name, polyak_update

from sb3_qfunctional.common.action_optimizers import with_refined_maximiser
from sb3_qfunctional.common.compiled_update import run_critic_loss
from sb3_qfunctional.common.constraints.exploration import FeasibleExploration
from sb3_qfunctional.common.constraints.masking import AUTO, ConstraintMask, resolve_action_constraint
from sb3_qfunctional.common.entropy import EntropyTuning
from sb3_qfunctional.common.finite_checks import FiniteTransitions, UpdateChecks
from sb3_qfunctional.common.policies import (
    CnnPolicy,
    CoefficientNetwork,
    MlpPolicy,
    MultiInputPolicy,
    QFunctionalPolicy,
)
from sb3_qfunctional.common.selection import combine_critics_min, selected_mean, soft_value
from sb3_qfunctional.common.settings import (
    ALGORITHM_POLICY_KWARGS,
    check_action_space,
    check_policy_kwargs,
    check_policy_kwargs_with_ent_coef,
    check_same_target_network,
    check_settings,
)
from sb3_qfunctional.common.validation import check_positive_int

SelfBaseQFunctional = TypeVar("SelfBaseQFunctional", bound="BaseQFunctional")


def concatenate_observations(first: PyTorchObs, second: PyTorchObs) -> PyTorchObs:
    """Two observation batches as one (along the batch dimension), for tensors or dicts of tensors."""
    if isinstance(first, dict):
        assert isinstance(second, dict)
        return {key: th.cat([first[key], second[key]]) for key in first}
    assert isinstance(second, th.Tensor)
    return th.cat([first, second])


class BaseQFunctional(EntropyTuning, FeasibleExploration, FiniteTransitions, OffPolicyAlgorithm):
    """
    Base class of the Q-functional algorithms (He, Lobel et al., AAAI 2023): value-based continuous control
    with a network that outputs the coefficients of a basis over actions. There is no actor network: actions
    and state values come from evaluating many sampled actions at once (one matrix product).

    Defaults follow the paper's Table 2 (``QFunctionalTD3`` changes the learning rate and the warm-up: see its
    docstring).

    :param policy: The policy model to use (``"QFPolicy"``/``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``)
    :param env: The environment to learn from (if registered in Gym, can be str); its action space must be a bounded Box
    :param learning_rate: learning rate for Adam, or a schedule of the progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many random steps (see ``warmup_distribution``) to collect before learning starts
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
    :param ent_coef: entropy regularisation (Eq. 7). ``None`` (default): hard targets and greedy acting. A number
        ``tau > 0``: the target is the soft value ``tau * log mean exp(Q / tau)`` over the bootstrap samples (after the
        min over critics) and acting draws a candidate from ``softmax(Q / tau)``, without Gaussian noise unless
        ``action_noise`` is given. ``"auto"`` / ``"auto_<init>"``: the same, with ``log tau`` learned (like SAC) so
        that the policy's entropy tracks ``target_entropy``.
    :param target_entropy: entropy the learned temperature aims for; ``"auto"`` is ``d log 2 - log(n_action_samples) / 2``
        (see ``default_target_entropy``; plus the log of the feasible fraction of the box under a state-independent
        ``action_constraint``; a state-dependent one is not accounted for: set a number there), resolved when the model
        is built (it does not follow a later change of
        ``n_action_samples``). Entropies are differential, estimated from the candidates (see
        ``selection.boltzmann_entropy``).
    :param target_network: ``True`` (default): targets come from a Polyak-averaged copy of the coefficient networks.
        ``False``, as in CrossQ: no target network and no Polyak update (``tau`` is unused); the next states'
        coefficients come from the online networks, in the same forward pass as the current states (so that batch
        renormalisation, ``policy_kwargs=dict(normalization="batch_renorm")``, normalises both with the same batch
        statistics), and are not differentiated.
    :param warmup_distribution: the distribution of the random actions of the first ``learning_starts`` steps:
        ``"uniform"`` (default, SB3's) on the action space, ``"multiscale"`` (each uniform action scaled by its own
        factor from ``U(0, 1)``: calm actions too), ``"mixed"`` (half of each) or ``"bang_off_bang"`` (a quarter of
        the actions with every coordinate in ``{-1, 0, 1}``; ``common.candidates``).
        Exploration noise is added as in SB3. Under an ``action_constraint`` the warm-up draws from the distribution
        restricted to the feasible set.
    :param double_q: ``False`` (default, the paper's): each next state's value is the max (or top-n mean) of the target
        networks' sampled Q. ``True``, as in double Q-learning: the online networks choose the candidates (the max or
        top-n of their mean Q) and the target networks value them (the minimum over the critics at those candidates),
        so that the noise that picks an action is not the noise that values it. The online networks see the current
        and next states in one forward pass (batch renorm normalises both with the same statistics), not
        differentiated at the next states. Needs ``target_network=True``; not with ``ent_coef`` (the soft value
        chooses nothing) nor with ``refine_targets``.
    :param action_optimizer: ``None`` (default): act with the best of the ``n_action_samples`` samples.
        ``"cem"``, ``"gradient"`` or ``"coordinate"``: refine the best few samples of each state (see
        ``common.action_optimizers``); the shared-sample GEMM stays the first stage. Not available with
        ``ent_coef``, whose policy is a Boltzmann draw rather than a maximum.
    :param action_optimizer_kwargs: the optimizer's settings: ``n_samples``, ``n_elites``, ``n_iterations``,
        ``min_std`` (``"cem"``); ``n_starts``, ``n_iterations``, ``step_size`` (``"gradient"``); ``n_starts``,
        ``n_grid``, ``n_sweeps`` (``"coordinate"``); and, for all, ``refine_targets`` (default ``False``): also
        refine the maximiser of each next state's target Q, whose value then joins the sampled ones before the max
        or top-n mean
    :param action_constraint: a constrained action space (``common.constraints``). ``"auto"`` (default): the
        constraint the env declares (``sb3_qfunctional.envs.ActionConstraintWrapper``), if any; ``None``: none, even
        where the env declares one; or a callable ``constraint(actions [K, d], observations [B, ...]) -> bool mask``
        of shape ``[K]`` (state-independent) or ``[B, K]``, with actions and observations in the env's own units
        (un-normalised where ``VecNormalize`` is used). Every action sent to the env is then feasible: the random
        warm-up (rejection sampling), greedy and Boltzmann acting, the exploration noise (redrawn up to
        ``MAX_NOISE_REDRAWS`` times, then left out), the action optimizer (an infeasible refinement is rejected) and
        ``predict``; the targets bootstrap from the next states' feasible candidates only. Saved with the model
        (SB3 saves callables with cloudpickle).
    :param compile_update: ``False`` (default) or ``True``: compile the TD loss of an update (both coefficient
        networks' forward passes, the target GEMM and its reduction, the loss, and through AOTAutograd its backward)
        with ``torch.compile``. The first update then takes several seconds to compile; a new batch size, or another
        model with other shapes or settings in the same process, recompiles, and after
        ``torch._dynamo.config.recompile_limit`` (8) variants torch runs the rest eagerly, with a warning. Batch
        renorm (which branches on a tensor) and a state-dependent constraint split the compiled graph into pieces.
        So it can pay off only in long runs (what it saves is measured in ``benchmarks/results/throughput.md``). On
        the CPU, torch's compiler needs a C++ compiler.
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
    q_net_target: CoefficientNetwork | None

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
        ent_coef: float | str | None = None,
        target_entropy: float | str = "auto",
        target_network: bool = True,
        warmup_distribution: str = "uniform",
        double_q: bool = False,
        action_optimizer: str | None = None,
        action_optimizer_kwargs: dict[str, Any] | None = None,
        action_constraint: Any = AUTO,
        compile_update: bool = False,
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
        self.n_bootstrap_samples = n_bootstrap_samples
        self.exploration_noise = exploration_noise
        self.ent_coef = ent_coef
        self.target_entropy = target_entropy
        self.target_network = target_network
        self.double_q = double_q
        self.compile_update = compile_update
        self.action_optimizer = action_optimizer
        self.action_optimizer_kwargs = action_optimizer_kwargs
        self.warmup_distribution = warmup_distribution
        policy_kwargs = {} if policy_kwargs is None else dict(policy_kwargs)
        self._check_settings()
        for key, owner in ALGORITHM_POLICY_KWARGS.items():
            if key in policy_kwargs:
                raise ValueError(f"{key} is set by the algorithm ({owner}), not in policy_kwargs")
        check_policy_kwargs_with_ent_coef(policy_kwargs, self.ent_coef)
        if env is not None:
            env = maybe_make_env(env, verbose)
            action_space = check_action_space(env.action_space)
            if _init_setup_model:  # (load() builds with default arguments first, then restores the saved ones)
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
        self._n_action_samples = n_action_samples
        self.log_ent_coef: th.Tensor | None = None
        self.ent_coef_tensor: th.Tensor | None = None
        self.ent_coef_optimizer: th.optim.Adam | None = None
        self.action_constraint = resolve_action_constraint(action_constraint, self.env)
        #: whether the model has been given a ``VecNormalize`` env (saved: a loaded model then warns without one)
        self.observations_normalized = False
        self._warned_normalized_constraint = False
        if self.action_constraint is not None and _init_setup_model:
            # Probed here, before the replay buffer is allocated: a wrong output is a clear error at once.
            ConstraintMask(self.action_constraint, cast(spaces.Box, self.action_space), self.observation_space)
        if _init_setup_model:
            self._setup_model()

    def _check_settings(self) -> None:
        """The algorithm's settings and how they combine (``settings.check_settings``), in ``__init__`` and on load."""
        check_settings(self)

    @property
    def n_action_samples(self) -> int:
        """
        Number of sampled candidates evaluated to act (the policy's, once it exists); setting it to a new value
        updates the policy and redraws its fixed deterministic candidate set. ``load(path, n_action_samples=k)``
        sets it after loading.
        """
        policy = getattr(self, "policy", None)
        return self._n_action_samples if policy is None else policy.n_action_samples

    @n_action_samples.setter
    def n_action_samples(self, value: int) -> None:
        self._n_action_samples = check_positive_int("n_action_samples", value)
        policy = getattr(self, "policy", None)
        # The same value keeps the fixed deterministic candidates (load(path, n_action_samples=k) with the saved k,
        # as RL Zoo's continue-training path passes the YAML's settings, must not change the saved policy).
        if policy is not None and policy.n_action_samples != self._n_action_samples:
            policy.set_n_action_samples(self._n_action_samples)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfBaseQFunctional],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfBaseQFunctional:
        """
        SB3's ``load``. Keywords replace the saved attributes before the model is rebuilt (SB3 refuses a new
        ``policy_kwargs``), and the algorithm's own settings among them are checked as in ``__init__``: for example
        ``action_optimizer="gradient"`` lets an agent trained on uniform samples act through refinement, with the same
        networks. ``n_action_samples`` is applied after the saved policy is restored (so the same value keeps the
        fixed deterministic candidates). ``target_network`` can only repeat the saved setting, as it changes the saved
        parameters; another value is a ``ValueError``.
        """
        n_action_samples = kwargs.pop("n_action_samples", None)
        if "target_network" in kwargs:
            check_same_target_network(path, kwargs["target_network"], custom_objects)
        model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        if n_action_samples is not None:
            model.n_action_samples = n_action_samples
        return model

    def _setup_model(self) -> None:
        # load(): where the saved fixed candidates were drawn from (saved data, not the state dict; None: a new model,
        # or one saved by version 0.1.0, whose state dict says it), for the policy to compare with its own
        saved_candidates_source = getattr(self, "candidates_source", None)
        # load() sets these attributes directly, from the saved data and a load(path, key=value) override, without
        # __init__'s checks: "auto" is resolved against the env given to load(), and a bad value is a clear error.
        self._check_settings()
        self.action_constraint = resolve_action_constraint(self.action_constraint, self.env)
        # The policy is built from the user's policy_kwargs plus what the algorithm owns; the user's
        # dict itself is stored (and saved) unchanged.
        user_policy_kwargs = self.policy_kwargs
        self.policy_kwargs = {
            "n_critics": self.default_n_critics,
            **user_policy_kwargs,
            "n_action_samples": self.n_action_samples,
            "target_network": self.target_network,
            "action_optimizer": self.action_optimizer,
            "action_optimizer_kwargs": self.action_optimizer_kwargs,
            "action_constraint": self.action_constraint,
        }
        net_arch = user_policy_kwargs.get("net_arch")
        if isinstance(net_arch, dict) and "pi" in net_arch:
            # __init__'s check has warned once, at the user's line, about an ignored net_arch['pi']: the policy that
            # SB3 builds here (and that load() rebuilds) gets the rest of the dict, which its own check validates
            self.policy_kwargs["net_arch"] = {key: value for key, value in net_arch.items() if key != "pi"}
        try:
            super()._setup_model()
        finally:
            self.policy_kwargs = user_policy_kwargs
        self.policy.saved_candidates_source = saved_candidates_source
        #: where the policy draws its fixed candidates from (saved with the model's data; see ``common.candidates``)
        self.candidates_source = self.policy.candidates_source
        self._set_observation_unnormalizer()
        self._setup_ent_coef()
        if self.action_noise is None and self.exploration_noise > 0 and self.ent_coef is None:
            # Paper Table 2: N(0, 0.05) around the greedy action, in the scaled [-1, 1] space, where SB3 adds it.
            shape = cast(tuple[int, ...], self.action_space.shape)
            self.action_noise = NormalActionNoise(mean=np.zeros(shape), sigma=np.full(shape, self.exploration_noise))
        self._create_aliases()
        # Listed once, instead of walking the modules for .parameters() on every update (empty: no target network).
        self._polyak_params, self._polyak_target_params = [], []
        self.batch_norm_stats, self.batch_norm_stats_target = [], []
        if self.q_net_target is not None:
            self._polyak_params = list(self.q_net.parameters())
            self._polyak_target_params = list(self.q_net_target.parameters())
            # Running statistics of BatchNorm ("running_") and of sb3-contrib's BatchRenorm ("ra_"), copied each update
            self.batch_norm_stats = get_parameters_by_name(self.q_net, ["running_", "ra_mean", "ra_var"])
            self.batch_norm_stats_target = get_parameters_by_name(self.q_net_target, ["running_", "ra_mean", "ra_var"])

    def _create_aliases(self) -> None:
        self.q_net = self.policy.q_net
        self.q_net_target = self.policy.q_net_target

    def _hard_state_value(self, q_values: th.Tensor) -> th.Tensor:
        """
        :param q_values: ``[batch, n_bootstrap_samples]``, already reduced over the critics
        :return: ``[batch]``
        """
        raise NotImplementedError

    def _n_selected(self) -> int:
        """How many candidates the hard state value takes (1 for the max, ``top_n`` for the top-n mean), for ``double_q``."""
        raise NotImplementedError

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.policy.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)

        losses, q_means, target_means = [], [], []
        feasible_counts: list[th.Tensor] = []
        entropies, ent_coefs, ent_coef_losses = [], [], []
        checks, first_update = UpdateChecks(), self._n_updates + 1
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # For n-step replay, the discount factor is gamma**n_steps (when no early termination)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            temperature = self._current_temperature()

            # Drawn here, outside the (optionally compiled) loss: the draw reads a random offset on the host.
            candidates = self.policy.sample_candidates(self.n_bootstrap_samples)  # [K, d], [K, F]
            next_observations = self.policy.constraint_observations(replay_data.next_observations)
            loss, coefficients, current_q_values, target_q_values, counts = run_critic_loss(
                self, replay_data, discounts, temperature, candidates, next_observations
            )
            feasible_counts.extend(counts)

            self.policy.optimizer.zero_grad()
            loss.backward()
            self.policy.optimizer.step()

            if self.q_net_target is not None:
                polyak_update(self._polyak_params, self._polyak_target_params, self.tau)
                # Copy running stats, see SB3 GH issue #996
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

            losses.append(loss.detach())
            q_means.append(current_q_values.detach().mean())
            target_means.append(target_q_values.mean())
            if temperature is not None:
                observations = self.policy.constraint_observations(replay_data.observations)
                entropy = self._policy_entropy(coefficients.detach(), temperature, observations)  # [B]
                entropies.append(entropy.mean())
                ent_coefs.append(temperature)
                ent_coef_loss = self._tune_temperature(entropy.mean())  # (None: a fixed temperature)
                if ent_coef_loss is not None:
                    ent_coef_losses.append(ent_coef_loss)
            checks.add(loss, coefficients, self._current_temperature(), replay_data.rewards)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if losses:
            # One read from the device for the logged means and the finiteness checks of every update.
            means = th.stack([th.stack(losses).mean(), th.stack(q_means).mean(), th.stack(target_means).mean()])
            table = checks.table()
            host = th.cat([means.to(table.dtype), table.flatten()]).cpu().numpy()
            learning_rate = self.policy.optimizer.param_groups[0]["lr"]
            UpdateChecks.raise_if_any(host[3:].reshape(table.shape), first_update, self.num_timesteps, learning_rate)
            self.logger.record("train/critic_loss", float(host[0]))
            self.logger.record("train/q_mean", float(host[1]))
            self.logger.record("train/target_q_mean", float(host[2]))
        if self.policy.bank_feasible_fraction is not None:
            self.logger.record("train/bank_feasible_fraction", self.policy.bank_feasible_fraction)
        if feasible_counts:  # of the first draw and any extra ones, over the batches' non-terminal next states
            feasible_fraction = (th.cat(feasible_counts).nanmean() / self.n_bootstrap_samples).item()
            if not math.isnan(feasible_fraction):  # NaN: every next state was terminal
                self.logger.record("train/feasible_fraction", feasible_fraction)
        if entropies:
            self.logger.record("train/entropy", th.stack(entropies).mean().item())
            self.logger.record("train/ent_coef", th.stack(ent_coefs).mean().item())
        if ent_coef_losses:
            self.logger.record("train/ent_coef_loss", th.stack(ent_coef_losses).mean().item())

    def _critic_loss(
        self,
        replay_data: ReplayBufferSamples,
        discounts: th.Tensor | float,
        temperature: th.Tensor | None,
        candidates: tuple[th.Tensor, th.Tensor],
        next_observations: PyTorchObs | None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, list[th.Tensor]]:
        """
        The TD loss of one batch, in the paper's order (Algorithm 1). With ``compile_update=True`` this is the
        function ``torch.compile`` compiles (``compiled_update``).

        :param discounts: ``gamma``, or ``[B, 1]`` for n-step returns
        :param candidates: the shared bootstrap candidates and their features, ``[K, d]`` and ``[K, F]`` (drawn by
            the caller: the draw reads a random offset on the host)
        :param next_observations: the next states in the env's units, for a state-dependent constraint
        :return: the loss, the coefficients ``[n_critics, B, F]`` (differentiable), the current Q-values
            ``[n_critics, B]``, the targets ``[B, 1]``, and each next state's number of feasible candidates ``[B]``
            (float, NaN for a terminal next state; a list of one tensor for masked draws, empty otherwise). The
            counts are returned, not appended to a list passed in: the compiler would guard on that list's length and
            recompile at every update.
        """
        policy, feasible_counts = self.policy, []
        # Eqs. 3-5: the coefficients at s (differentiable) and at s' (not); with double_q, the online ones at s' too
        coefficients, next_coefficients, selection_coefficients = self._coefficients(
            replay_data.observations, replay_data.next_observations
        )  # [n_critics, B, F] each (the third is None without double_q)
        with th.no_grad():
            # k candidates shared by the whole batch: the target Q of every critic and state is one GEMM
            actions, features = candidates  # [K, d], [K, F]
            next_q_values = policy.evaluate_shared(next_coefficients, features)  # [n_critics, B, K]
            n_feasible = None
            if policy.masks_candidates:  # -inf where infeasible, with extra draws for a state left with none
                terminal = replay_data.dones.squeeze(1) > 0  # [B]: their value is unused, so no action is needed
                masked = policy.mask_infeasible(
                    next_coefficients, actions, next_q_values, next_observations, "n_bootstrap_samples", exempt=terminal
                )
                next_q_values, actions, n_feasible = masked.q_values, masked.candidates, masked.n_feasible  # K -> K'
                feasible_counts.append(n_feasible.float().masked_fill(terminal, th.nan))  # (for the log)
            optimizer, constraint = policy.action_optimizer, policy.constraint
            if optimizer is not None and optimizer.refine_targets:  # each state's refined maximiser: one more column
                feasible = None if constraint is None else (lambda refined: constraint.paired(refined, next_observations))
                next_q_values, n_feasible = with_refined_maximiser(
                    optimizer, policy.basis, next_coefficients, actions, next_q_values, feasible, n_feasible
                )  # [n_critics, B, K' + 1]
            q_values = combine_critics_min(next_q_values)  # [B, K']: clipped double-Q (one critic: its own values)
            if selection_coefficients is not None:  # double Q: the online networks choose, the target ones value
                choosing = self._selection_q_values(selection_coefficients, actions, features, next_q_values)
                next_values = selected_mean(choosing, q_values, self._n_selected())
            elif temperature is not None:  # Eq. 7: the soft value
                next_values = soft_value(q_values, temperature, n_feasible)
            else:  # the algorithm's strategy: Eq. 6 (the max) or Eq. 8 (the top-n mean)
                next_values = self._hard_state_value(q_values)  # [B]
            target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_values.unsqueeze(1)
        current_q_values = policy.evaluate_paired(coefficients, policy.basis(replay_data.actions))  # [n_critics, B]
        # the sum over critics of each critic's mean squared error (as SB3's TD3); the targets are [B, 1]
        loss = ((current_q_values - target_q_values.T) ** 2).mean(dim=1).sum()
        return loss, coefficients, current_q_values, target_q_values, feasible_counts

    def _coefficients(
        self, observations: PyTorchObs, next_observations: PyTorchObs
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """
        The coefficients at the batch's states (differentiable) and at its next states (not), and, with ``double_q``,
        the online networks' coefficients at the next states, which choose the candidates (not differentiated).

        With a target network, the next states go through it. Without one (CrossQ), both batches go through the
        online network in one forward pass, so that batch renormalisation normalises them with the same statistics;
        the next-state half is detached. ``double_q`` passes both batches through the online network in the same way.

        :return: ``[n_critics, B, F]`` each, and ``None`` for the third without ``double_q``
        """
        online_next_coefficients = None
        if self.q_net_target is None or self.double_q:
            joint = self.q_net(concatenate_observations(observations, next_observations))  # [n_critics, 2B, F]
            coefficients, online_next_coefficients = joint.chunk(2, dim=1)
            online_next_coefficients = online_next_coefficients.detach()
        else:
            coefficients = self.q_net(observations)
        if self.q_net_target is None:
            assert online_next_coefficients is not None  # (from the joint pass)
            return coefficients, online_next_coefficients, None
        with th.no_grad():
            next_coefficients = self.q_net_target(next_observations)
        return coefficients, next_coefficients, online_next_coefficients  # (the third is None without double_q)

    def _selection_q_values(
        self, selection_coefficients: th.Tensor, actions: th.Tensor, features: th.Tensor, next_q_values: th.Tensor
    ) -> th.Tensor:
        """
        ``double_q``: the Q that chooses the candidates, the online networks' mean, ``-inf`` where the target table is.

        :param selection_coefficients: ``[n_critics, B, F]``, the online networks' at the next states
        :param actions: ``[K', d]``: the shared candidates, and any extra ones that masked draws appended after them
        :param features: ``[K, F]``, the features of the first ``K``
        :param next_q_values: ``[n_critics, B, K']``, the target table
        :return: ``[B, K']``
        """
        if actions.shape[0] > features.shape[0]:  # the extra draws' features are the only ones not known
            features = th.cat([features, self.policy.basis(actions[features.shape[0] :])])
        selection_q_values = self.policy.evaluate_shared(selection_coefficients.mean(dim=0), features)  # [B, K']
        return selection_q_values.masked_fill(next_q_values[0] == -th.inf, -th.inf)

    def learn(
        self: SelfBaseQFunctional,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBaseQFunctional:
        """SB3's ``learn``; the tensorboard run is named after the algorithm unless ``tb_log_name`` says (as TD3's)."""
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=type(self).__name__ if tb_log_name is None else tb_log_name,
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
            "_warned_normalized_constraint",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer"]
        if self.ent_coef_optimizer is not None:
            return [*state_dicts, "ent_coef_optimizer"], ["log_ent_coef"]
        if self.ent_coef_tensor is not None:
            return state_dicts, ["ent_coef_tensor"]
        return state_dicts, []
