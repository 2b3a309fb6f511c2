"""
The one training loop shared by the Q-functional algorithms.

``QFunctional`` and ``QFunctionalTD3`` differ only in ``_hard_state_value``: how a table of sampled target
Q-values ``[batch, n_bootstrap_samples]`` (already reduced over the critics) becomes the bootstrapped value of each
next state. With an entropy coefficient (``ent_coef``), both use the soft value of Eq. 7 instead.
"""

import io
import math
import pathlib
import warnings
import zipfile
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import json_to_data, open_path
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import get_parameters_by_name, obs_as_tensor, polyak_update

from sb3_qfunctional.common.action_constraints import (
    AUTO,
    ConstraintMask,
    VecNormalizeObservations,
    feasible_noisy_actions,
    feasible_random_actions,
    resolve_action_constraint,
)
from sb3_qfunctional.common.action_optimizers import make_action_optimizer
from sb3_qfunctional.common.action_sampling import check_sample_distribution, draw_actions
from sb3_qfunctional.common.finite_checks import UpdateChecks, check_env_values
from sb3_qfunctional.common.policies import (
    CnnPolicy,
    CoefficientNetwork,
    MlpPolicy,
    MultiInputPolicy,
    QFunctionalPolicy,
    check_policy_kwargs,
)
from sb3_qfunctional.common.validation import check_bool, check_finite_number, check_positive_int
from sb3_qfunctional.common.selection import (
    boltzmann_entropy,
    check_acting_reduction,
    combine_critics_min,
    selected_mean,
    soft_value,
)

SelfBaseQFunctional = TypeVar("SelfBaseQFunctional", bound="BaseQFunctional")

#: Policy keyword arguments that the algorithm sets from its own keywords (policy key -> algorithm keyword).
ALGORITHM_POLICY_KWARGS = {
    "n_action_samples": "n_action_samples",
    "temperature": "ent_coef",
    "target_network": "target_network",
    "action_optimizer": "action_optimizer",
    "action_optimizer_kwargs": "action_optimizer_kwargs",
    "action_constraint": "action_constraint",
}


def concatenate_observations(first: PyTorchObs, second: PyTorchObs) -> PyTorchObs:
    """Two observation batches as one (along the batch dimension), for tensors or dicts of tensors."""
    if isinstance(first, dict):
        assert isinstance(second, dict)
        return {key: th.cat([first[key], second[key]]) for key in first}
    assert isinstance(second, th.Tensor)
    return th.cat([first, second])


def check_action_space(action_space: spaces.Space) -> spaces.Box:
    """Return the space if it is a ``Box`` with finite bounds, else raise a ``ValueError`` naming it."""
    if not isinstance(action_space, spaces.Box):
        raise ValueError(
            f"Q-functionals act by sampling a continuous action space: they need a gymnasium.spaces.Box, got {action_space}"
        )
    if action_space.shape == ():
        raise ValueError(
            f"Q-functionals need an action space with at least one dimension, got the 0-d {action_space} (shape (), as "
            "from Box(np.array(-1.0), np.array(1.0)) or shape=(): its actions are scalars); give it one dimension: "
            "Box(-1.0, 1.0, shape=(1,))"
        )
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(
            f"Q-functionals sample actions uniformly within the bounds, which must be finite; got {action_space} "
            f"(low={action_space.low}, high={action_space.high})"
        )
    return action_space


def parse_ent_coef(ent_coef: float | str | None) -> tuple[bool, float] | None:
    """
    Read an ``ent_coef`` argument: ``None`` (hard max / top-n), a fixed temperature ``> 0``, ``"auto"`` (learned,
    starting at 1) or ``"auto_<init>"`` (learned, starting at ``init > 0``).

    :return: ``None``, or whether the temperature is learned and its initial value
    """
    if ent_coef is None:
        return None
    if isinstance(ent_coef, str):
        if ent_coef == "auto":
            return True, 1.0
        prefix, _, init = ent_coef.partition("_")
        try:
            value = float(init) if prefix == "auto" else math.nan
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise ValueError(
                f"ent_coef={ent_coef!r}: use a number > 0, 'auto' or 'auto_<initial value > 0>' (e.g. 'auto_0.1')"
            )
        return True, value
    if isinstance(ent_coef, bool) or not isinstance(ent_coef, int | float) or not (math.isfinite(ent_coef) and ent_coef > 0):
        raise ValueError(f"ent_coef must be None, a number > 0, 'auto' or 'auto_<init>', got {ent_coef!r}")
    return False, float(ent_coef)


def check_target_entropy(target_entropy: float | str) -> None:
    """Raise a ``ValueError`` unless ``target_entropy`` is ``"auto"`` or a finite number."""
    if target_entropy == "auto":
        return
    if isinstance(target_entropy, bool) or not isinstance(target_entropy, int | float) or not math.isfinite(target_entropy):
        raise ValueError(f"target_entropy must be 'auto' or a finite number, got {target_entropy!r}")


def default_target_entropy(action_dim: int, n_action_samples: int) -> float:
    """
    ``target_entropy="auto"``: ``d log 2 - log(k) / 2``, the entropy of a softmax that spreads its mass evenly over
    ``sqrt(k)`` of the ``k`` candidates, halfway (in log scale) between the uniform policy on ``[-1, 1]^d``
    (``d log 2``) and a single candidate (``d log 2 - log k``), the range the candidate-based estimate can reach.
    (SAC's ``-d`` is below that range once ``d log 2 - log k > -d``, e.g. for ``d >= 5`` with ``k = 1000``.)
    """
    return action_dim * math.log(2.0) - 0.5 * math.log(n_action_samples)


#: ``torch.compile`` of each algorithm class's ``_critic_loss``, made on first use (``compiled_critic_loss``).
_COMPILED_CRITIC_LOSSES: dict[type, Callable[..., Any]] = {}


def compiled_critic_loss(algorithm_class: type["BaseQFunctional"]) -> Callable[..., Any]:
    """
    The class's ``_critic_loss`` compiled with ``torch.compile``, called as ``function(model, *args)``: one per class
    and process, shared by its models (the compiler guards on each model's settings and shapes, and reads each one's
    own parameters), and nothing held by a model, so that saving, pickling and ``copy.deepcopy`` see no compiled
    state.
    """
    if algorithm_class not in _COMPILED_CRITIC_LOSSES:
        _COMPILED_CRITIC_LOSSES[algorithm_class] = th.compile(algorithm_class._critic_loss)
    return _COMPILED_CRITIC_LOSSES[algorithm_class]


class BaseQFunctional(OffPolicyAlgorithm):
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
        ``"uniform"`` (SB3's) on the action space, ``"multiscale"`` (each uniform action scaled by its own
        factor from ``U(0, 1)``: calm actions too) or ``"mixed"`` (half of each; ``common.action_sampling``).
        ``None`` (default): the class's ``default_warmup_distribution`` where its ``default_policy_kwargs`` apply
        (``policy_kwargs`` names no ``basis`` and ``ent_coef`` is ``None``), else ``"uniform"``.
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
        ``"cem"`` or ``"gradient"``: refine the best few samples of each state (see ``common.action_optimizers``);
        the shared-sample GEMM stays the first stage. Not available with ``ent_coef``, whose policy is a Boltzmann
        draw rather than a maximum.
    :param action_optimizer_kwargs: the optimizer's settings: ``n_samples``, ``n_elites``, ``n_iterations``,
        ``min_std`` (``"cem"``); ``n_starts``, ``n_iterations``, ``step_size`` (``"gradient"``); and, for both,
        ``refine_targets`` (default ``False``): also refine the maximiser of each next state's target Q, whose value
        then joins the sampled ones before the max or top-n mean
    :param action_constraint: a constrained action space (``common.action_constraints``). ``"auto"`` (default): the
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
    :param policy_kwargs: additional arguments to be passed to the policy on creation (see ``QFunctionalPolicy``).
        Where it names no ``basis`` and ``ent_coef`` is ``None``, the class's ``default_policy_kwargs`` are added (a
        user's key wins), and stored and saved with it.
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
    #: the study's choice of policy settings (a basis and its candidates), which ``policy_kwargs`` takes when it names
    #: no ``basis`` and ``ent_coef`` is ``None`` (see ``_with_default_choices``); empty: the policy's own defaults
    default_policy_kwargs: ClassVar[dict[str, Any]] = {}
    #: ``warmup_distribution`` when it is ``None`` and ``default_policy_kwargs`` applies (otherwise ``"uniform"``)
    default_warmup_distribution: ClassVar[str] = "uniform"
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
        warmup_distribution: str | None = None,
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
        policy_kwargs, self.warmup_distribution = self._with_default_choices(
            {} if policy_kwargs is None else dict(policy_kwargs), warmup_distribution
        )
        self._check_settings()
        for key, owner in ALGORITHM_POLICY_KWARGS.items():
            if key in policy_kwargs:
                raise ValueError(f"{key} is set by the algorithm ({owner}), not in policy_kwargs")
        self._check_policy_kwargs_with_ent_coef(policy_kwargs)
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

    def _with_default_choices(
        self, policy_kwargs: dict[str, Any], warmup_distribution: str | None
    ) -> tuple[dict[str, Any], str]:
        """
        ``policy_kwargs`` and ``warmup_distribution`` with the class's study defaults filled in.

        ``default_policy_kwargs`` and ``default_warmup_distribution`` are one choice, made together (multiscale
        candidates paid off only with the Fourier basis), so they apply together: only where ``policy_kwargs`` names
        no ``basis`` and ``ent_coef`` is ``None`` (the soft value was not part of the study). A user's own key always
        wins. Naming a basis keeps the paper's uniform candidates and warm-up, which is what every YAML entry of this
        package that names one has always meant.

        The filled-in keys are written into the stored (and saved) ``policy_kwargs``, so that a saved model keeps its
        basis if these defaults change; a model saved without them is rebuilt with the policy's own defaults.
        """
        applies = "basis" not in policy_kwargs and self.ent_coef is None
        if applies:
            policy_kwargs = {**self.default_policy_kwargs, **policy_kwargs}
        if warmup_distribution is None:
            warmup_distribution = self.default_warmup_distribution if applies else "uniform"
        return policy_kwargs, warmup_distribution

    def _check_policy_kwargs_with_ent_coef(self, policy_kwargs: dict[str, Any]) -> None:
        """
        The soft variant's estimates assume uniform candidates (``common.action_sampling``), and its Boltzmann
        policy the critics' mean Q (whose entropy it measures).
        """
        sample_distribution = check_sample_distribution(policy_kwargs.get("sample_distribution", "uniform"))
        if sample_distribution != "uniform" and self.ent_coef is not None:
            raise ValueError(
                f"sample_distribution={sample_distribution!r} with ent_coef={self.ent_coef!r}: the soft value and the "
                "Boltzmann policy's entropy are estimated over uniform samples; use sample_distribution='uniform' "
                "with ent_coef, or ent_coef=None"
            )
        acting_reduction = check_acting_reduction(policy_kwargs.get("acting_reduction", "mean"))
        if acting_reduction != "mean" and self.ent_coef is not None:
            raise ValueError(
                f"acting_reduction={acting_reduction!r} with ent_coef={self.ent_coef!r}: the Boltzmann policy and its "
                "entropy are those of the critics' mean Q; use acting_reduction='mean' with ent_coef, or ent_coef=None"
            )

    def _check_settings(self) -> None:
        """
        Check the algorithm's own settings, and how they combine, with clear errors: in ``__init__`` before SB3 builds
        anything, and again in ``_setup_model``, where ``load(path, key=value)`` has set them directly.
        """
        self.n_bootstrap_samples = check_positive_int("n_bootstrap_samples", self.n_bootstrap_samples)
        self.exploration_noise = check_finite_number("exploration_noise", self.exploration_noise, minimum=0.0)
        parse_ent_coef(self.ent_coef)
        check_target_entropy(self.target_entropy)
        self.target_network = check_bool("target_network", self.target_network)
        self.double_q = check_bool("double_q", self.double_q)
        self.warmup_distribution = check_sample_distribution(self.warmup_distribution, "warmup_distribution")
        if self.double_q and not self.target_network:
            raise ValueError(
                "double_q=True chooses with the online networks and values with the target ones: it needs target_network=True"
            )
        if self.double_q and self.ent_coef is not None:
            raise ValueError(f"double_q=True chooses actions, but with ent_coef={self.ent_coef!r} the target is a soft value")
        self.compile_update = check_bool("compile_update", self.compile_update)
        optimizer = make_action_optimizer(self.action_optimizer, self.action_optimizer_kwargs)
        if optimizer is not None and self.ent_coef is not None:
            raise ValueError(
                f"action_optimizer={self.action_optimizer!r} refines a maximum, but with ent_coef={self.ent_coef!r} the "
                "policy is a Boltzmann draw and the target a soft value: use one or the other"
            )
        self._check_policy_kwargs_with_ent_coef(getattr(self, "policy_kwargs", None) or {})
        if optimizer is not None and optimizer.refine_targets and self.double_q:
            raise ValueError("double_q=True with refine_targets=True: the refined maximiser is the target networks' own")
        if optimizer is not None and optimizer.refine_targets and optimizer.n_candidates_needed > self.n_bootstrap_samples:
            raise ValueError(
                f"{optimizer} refines the best {optimizer.n_candidates_needed} bootstrap samples, more than "
                f"n_bootstrap_samples={self.n_bootstrap_samples}"
            )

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
            cls._check_same_target_network(path, kwargs["target_network"], custom_objects)
        model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        if n_action_samples is not None:
            model.n_action_samples = n_action_samples
        return model

    @staticmethod
    def _check_same_target_network(
        path: str | pathlib.Path | io.BufferedIOBase, target_network: Any, custom_objects: dict[str, Any] | None
    ) -> None:
        """
        ``load(path, target_network=...)`` can only repeat the saved choice: a target network is a second set of saved
        parameters, which a model saved without one lacks (and one saved with one would leave unused).
        """
        target_network = check_bool("target_network", target_network)
        # Only the archive's small "data" entry is read (not the parameters, which SB3's load reads next).
        file = open_path(path, "r", verbose=0, suffix="zip")
        start = file.tell()
        try:
            with zipfile.ZipFile(file) as archive:
                names = archive.namelist()
                data = json_to_data(archive.read("data").decode(), custom_objects) if "data" in names else {}
        except zipfile.BadZipFile:
            return  # not a saved model: SB3's load raises its own error next
        finally:
            if file is path:
                file.seek(start)  # SB3's load reads the same file object next
            else:
                file.close()
        saved = bool(data.get("target_network", True))
        if target_network != saved:
            raise ValueError(
                f"load(..., target_network={target_network!r}): the model was saved with target_network={saved!r}, and "
                "this setting changes the saved parameters (a target network is a second copy of the coefficient "
                "networks). Load it as saved, or train a new model with the other setting."
            )

    def _setup_model(self) -> None:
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

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        super().set_env(env, force_reset)
        self._set_observation_unnormalizer()

    def _set_observation_unnormalizer(self) -> None:
        """Let a state-dependent constraint read the observations in the env's units, through ``VecNormalize``."""
        vec_normalize = self._vec_normalize_env
        self.policy.observation_unnormalizer = None if vec_normalize is None else VecNormalizeObservations(vec_normalize)
        self.observations_normalized = self.observations_normalized or vec_normalize is not None  # (saved)

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        constraint_observation: np.ndarray | dict[str, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        SB3's ``predict``. Under a state-dependent action constraint, ``constraint_observation`` is the observation in
        the env's own units when ``observation`` is normalised and the model has no ``VecNormalize`` env to
        un-normalise it with (a model trained under ``VecNormalize`` and loaded without its env warns then).
        """
        constraint = self.policy.constraint
        if (
            constraint is not None
            and not constraint.state_independent
            and self.observations_normalized
            and self._vec_normalize_env is None
            and constraint_observation is None
            and not self._warned_normalized_constraint
        ):
            self._warned_normalized_constraint = True
            warnings.warn(
                "This model was trained under VecNormalize and has no VecNormalize env now: its state-dependent action "
                "constraint reads the observations given to predict as they are, in the env's units only if they are "
                "not normalised. Load it with its VecNormalize env (load(path, env=...)), or pass the raw observations "
                "as predict(..., constraint_observation=)",
                UserWarning,
                stacklevel=2,
            )
        return self.policy.predict(observation, state, episode_start, deterministic, constraint_observation)

    def _setup_ent_coef(self) -> None:
        """The temperature of the soft variant: a fixed tensor, or a learned ``log tau`` with its optimizer (as SAC)."""
        parsed = parse_ent_coef(self.ent_coef)
        if parsed is None:
            return
        learned, initial = parsed
        if self.target_entropy == "auto":
            self.target_entropy = default_target_entropy(self.policy.action_dim, self.n_action_samples)
            if self.policy.feasible_fraction is not None:  # the same place in the range of a smaller set
                self.target_entropy += math.log(self.policy.feasible_fraction)
        self.target_entropy = float(self.target_entropy)
        if learned:
            self.log_ent_coef = th.log(th.full((1,), initial, device=self.device)).requires_grad_(True)
            self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.lr_schedule(1))
        else:
            self.ent_coef_tensor = th.tensor(initial, device=self.device)
        self.policy.temperature.fill_(initial)

    def _current_temperature(self) -> th.Tensor | None:
        """The entropy coefficient to use now (detached), or ``None`` for the hard variant."""
        if self.log_ent_coef is not None:
            return self.log_ent_coef.detach().exp().squeeze()
        return self.ent_coef_tensor

    def _create_aliases(self) -> None:
        self.q_net = self.policy.q_net
        self.q_net_target = self.policy.q_net_target

    def _state_value(
        self, next_q_values: th.Tensor, temperature: th.Tensor | None = None, n_feasible: th.Tensor | None = None
    ) -> th.Tensor:
        """
        The bootstrapped value of each next state from its sampled target Q-values: the minimum over the critics
        (for one critic, its values), then the soft value of Eq. 7 at ``temperature``, or the hard reduction of
        the algorithm when ``temperature`` is ``None``. Infeasible candidates are ``-inf`` and left out.

        :param next_q_values: ``[n_critics, batch, n_bootstrap_samples]``
        :param temperature: the entropy coefficient, or ``None``
        :param n_feasible: ``[batch]``, each state's number of feasible candidates (``None``: all are)
        :return: ``[batch]``
        """
        q_values = combine_critics_min(next_q_values)
        if temperature is None:
            return self._hard_state_value(q_values)
        return soft_value(q_values, temperature, n_feasible)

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
            loss, coefficients, current_q_values, target_q_values, counts = self._run_critic_loss(
                replay_data, discounts, temperature, candidates, next_observations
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
                if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                    assert isinstance(self.target_entropy, float)
                    # As SAC: d loss / d log(tau) = H - H_target, so tau falls while the entropy is above its target.
                    ent_coef_loss = (self.log_ent_coef * (entropy.mean() - self.target_entropy)).sum()
                    self.ent_coef_optimizer.zero_grad()
                    ent_coef_loss.backward()
                    self.ent_coef_optimizer.step()
                    ent_coef_losses.append(ent_coef_loss.detach())
                    self.policy.temperature.copy_(self.log_ent_coef.detach().exp().squeeze())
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
        The TD loss of one batch: the coefficients at its states and next states, the bootstrapped targets from the
        shared candidates, and the sum over critics of each critic's mean squared error (as SB3's TD3). With
        ``compile_update=True`` this is the function ``torch.compile`` compiles (see ``compiled_critic_loss``).

        :param discounts: ``gamma``, or ``[B, 1]`` for n-step returns
        :param candidates: the shared bootstrap candidates and their features, ``[K, d]`` and ``[K, F]``
        :param next_observations: the next states in the env's units, for a state-dependent constraint
        :return: the loss, the coefficients ``[n_critics, B, F]`` (differentiable), the current Q-values
            ``[n_critics, B]``, the targets ``[B, 1]``, and each next state's number of feasible candidates ``[B]``
            (float, NaN for a terminal next state; a list of one tensor for masked draws, empty otherwise). The
            counts are returned, not appended to a list passed in: the compiler would guard on that list's length and
            recompile at every update.
        """
        feasible_counts: list[th.Tensor] = []
        coefficients, next_coefficients, selection = self._coefficients(
            replay_data.observations, replay_data.next_observations
        )
        with th.no_grad():
            terminal = replay_data.dones.squeeze(1) > 0
            next_values = self._next_state_values(
                next_coefficients, temperature, next_observations, feasible_counts, terminal, candidates, selection
            )  # [B]
            next_values = next_values.unsqueeze(1)  # [B, 1]
            target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_values  # [B, 1]

        action_features = self.policy.basis(replay_data.actions)  # [B, F]
        current_q_values = self.policy.evaluate_paired(coefficients, action_features)  # [n_critics, B]
        loss = ((current_q_values - target_q_values.T) ** 2).mean(dim=1).sum()
        return loss, coefficients, current_q_values, target_q_values, feasible_counts

    def _run_critic_loss(self, *args: Any) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, list[th.Tensor]]:
        """``_critic_loss``, compiled with ``compile_update=True``; a compiler failure names the option."""
        if not self.compile_update:
            return self._critic_loss(*args)
        try:
            return compiled_critic_loss(type(self))(self, *args)
        except th._dynamo.exc.BackendCompilerFailed as error:
            raise RuntimeError(
                f"compile_update=True: torch.compile could not compile the update ({type(error).__name__}: "
                f"{str(error).splitlines()[0] if str(error) else ''}). On the CPU it needs a working C++ compiler "
                "(see torch._inductor.config.cpp.cxx); set compile_update=False to train without it."
            ) from error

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

    def _next_state_values(
        self,
        next_coefficients: th.Tensor,
        temperature: th.Tensor | None,
        next_observations: PyTorchObs | None = None,
        feasible_counts: list[th.Tensor] | None = None,
        terminal: th.Tensor | None = None,
        candidates: tuple[th.Tensor, th.Tensor] | None = None,
        selection_coefficients: th.Tensor | None = None,
    ) -> th.Tensor:
        """
        The bootstrapped value of each next state from ``n_bootstrap_samples`` shared candidates, and, when the action
        optimizer refines targets, the refined maximiser of each state as one more candidate. Under an action
        constraint, from the feasible candidates only. With ``selection_coefficients`` (``double_q``), the candidates
        are chosen by their Q (the critics' mean) and valued by ``next_coefficients``.

        :param next_coefficients: ``[n_critics, B, F]``
        :param next_observations: the next states in the env's units, for a state-dependent constraint
        :param feasible_counts: a list that receives each state's number of feasible sampled candidates ``[B]``
            (masked draws only; float, NaN for a terminal next state), for the log
        :param terminal: ``[B]`` bool, the terminal next states: their value is not used, and a constraint that admits
            no action there is no error
        :param candidates: the shared candidates and their features (``None``: ``n_bootstrap_samples`` drawn here)
        :param selection_coefficients: ``[n_critics, B, F]``, the online networks' at the next states (``double_q``)
        :return: ``[B]``
        """
        # One candidate set shared by the whole batch: target Q is one GEMM [n_critics, B, F] @ [F, K].
        drawn = self.policy.sample_candidates(self.n_bootstrap_samples) if candidates is None else candidates
        actions, candidate_features = drawn  # [K, d], [K, F]
        next_q_values = self.policy.evaluate_shared(next_coefficients, candidate_features)  # [n_critics, B, K]
        n_feasible = None
        if self.policy.masks_candidates:
            masked = self.policy.mask_infeasible(
                next_coefficients, actions, next_q_values, next_observations, "n_bootstrap_samples", exempt=terminal
            )  # -inf where infeasible: [n_critics, B, K'], [K', d], [B]
            next_q_values, actions, n_feasible = masked.q_values, masked.candidates, masked.n_feasible
            if feasible_counts is not None:  # terminal next states count every candidate: not in the log
                counts = n_feasible.float()
                feasible_counts.append(counts if terminal is None else counts.masked_fill(terminal, th.nan))
        optimizer = self.policy.action_optimizer
        if optimizer is not None and optimizer.refine_targets:
            # Refined for the mean of the critics (the Q of their mean coefficients), as acting is
            mean_coefficients = next_coefficients.mean(dim=0)  # [B, F]
            mean_q_values = next_q_values.mean(dim=0)  # [B, K'], the Q of the mean coefficients
            refined, _ = optimizer.refine(mean_coefficients, self.policy.basis, actions, mean_q_values)  # [B, d]
            refined_q_values = self.policy.evaluate_paired(next_coefficients, self.policy.basis(refined))  # [n_critics, B]
            if self.policy.constraint is not None:  # an infeasible refinement does not count
                feasible = self.policy.constraint.paired(refined, next_observations)  # [B]
                refined_q_values = refined_q_values.masked_fill(~feasible, -th.inf)
                n_feasible = None if n_feasible is None else n_feasible + feasible
            next_q_values = th.cat([next_q_values, refined_q_values.unsqueeze(-1)], dim=-1)  # [n_critics, B, K' + 1]
        if selection_coefficients is not None:
            # Masked draws append extra candidates after the first K, whose features are the only ones not known
            features = candidate_features
            if actions.shape[0] > features.shape[0]:
                features = th.cat([features, self.policy.basis(actions[features.shape[0] :])])
            selection_q_values = self.policy.evaluate_shared(selection_coefficients.mean(dim=0), features)  # [B, K']
            selection_q_values = selection_q_values.masked_fill(next_q_values[0] == -th.inf, -th.inf)
            return selected_mean(selection_q_values, combine_critics_min(next_q_values), self._n_selected())
        return self._state_value(next_q_values, temperature, n_feasible)

    def _policy_entropy(
        self, coefficients: th.Tensor, temperature: th.Tensor, observations: PyTorchObs | None = None
    ) -> th.Tensor:
        """
        Entropy of the acting policy (Boltzmann over ``n_action_samples`` fresh candidates, for the mean of the
        critics, feasible ones only under a constraint) at the batch's states.

        :param coefficients: ``[n_critics, B, F]`` (detached)
        :param observations: the states in the env's units, for a state-dependent constraint
        :return: ``[B]``
        """
        mean_coefficients = coefficients.mean(dim=0)  # [B, F]
        candidates, features = self.policy.sample_candidates(self.n_action_samples)
        q_values = self.policy.evaluate_shared(mean_coefficients, features)  # [B, K]
        n_drawn = None
        if self.policy.masks_candidates:
            masked = self.policy.mask_infeasible(mean_coefficients, candidates, q_values, observations)
            q_values, n_drawn = masked.q_values, masked.n_drawn
        entropy = boltzmann_entropy(q_values, temperature, self.policy.action_dim, n_drawn)
        if self.policy.bank_feasible_fraction is not None:  # the candidates are uniform on the feasible set alone
            entropy = entropy + math.log(self.policy.bank_feasible_fraction)
        return entropy

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """
        SB3's exploration, with feasible actions only under an action constraint: the random warm-up samples the
        feasible set (by rejection, from ``warmup_distribution``), the policy acts among feasible candidates, and
        infeasible noise is redrawn.

        :return: the action for the env and the scaled action for the replay buffer
        """
        constraint = self.policy.constraint
        if constraint is None and self.num_timesteps < learning_starts and self.warmup_distribution != "uniform":
            scaled_action = draw_actions(self.warmup_distribution, n_envs, self.policy.action_dim, self.device)
            buffer_action = scaled_action.cpu().numpy()
            if action_noise is not None:  # as SB3 does
                buffer_action = np.clip(buffer_action + action_noise(), -1, 1)
            return self.policy.unscale_action(buffer_action), buffer_action
        if constraint is None:
            return super()._sample_action(learning_starts, action_noise, n_envs)
        assert self._last_obs is not None, "self._last_obs was not set"
        # The observations in the env's own units: the replay buffer's un-normalised copy under VecNormalize
        raw_obs = self._last_original_obs if self._vec_normalize_env is not None else self._last_obs
        assert raw_obs is not None
        observations = obs_as_tensor(raw_obs, self.device)
        if self.num_timesteps < learning_starts:
            scaled = feasible_random_actions(
                constraint, n_envs, observations, self.n_action_samples, self.device, self.warmup_distribution
            )
        else:
            unscaled, _ = self.policy.predict(self._last_obs, deterministic=False, constraint_observation=raw_obs)
            scaled = th.as_tensor(self.policy.scale_action(unscaled), dtype=th.float32, device=self.device)
        if action_noise is not None:
            scaled = feasible_noisy_actions(constraint, scaled, action_noise, observations)
        buffer_action = scaled.cpu().numpy()
        return self.policy.unscale_action(buffer_action), buffer_action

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

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # The env's own values (before VecNormalize, which would clip an inf to a finite value): a NaN or inf stops
        # training here, with the env step, rather than reaching the replay buffer. (The final observation of an
        # episode is only seen normalised: VecNormalize keeps no raw copy of it.)
        if self._vec_normalize_env is not None:
            raw_obs, raw_reward = self._vec_normalize_env.get_original_obs(), self._vec_normalize_env.get_original_reward()
        else:
            raw_obs, raw_reward = new_obs, reward
        terminal = [info["terminal_observation"] for info in infos if info.get("terminal_observation") is not None]
        check_env_values(raw_obs, raw_reward, self.num_timesteps, terminal)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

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
