"""
The Q-functional policy: observations -> features -> basis coefficients, and the one place where
coefficients meet basis features (paper Eqs. 3-5, Algorithm 1).

Shapes to keep in view::

    obs [B, ...] --features extractor--> [B, features_dim] --MLP per critic--> coefficients [n_critics, B, F]
    candidates [K, d] --basis--> features [K, F]          (or a row gather from the precomputed bank)
    Q = coefficients @ features.T                          -> [n_critics, B, K]   (one GEMM, K shared by the batch)
"""

from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_qfunctional.common.action_optimizers import ActionOptimizer, GradientAscentOptimizer, make_action_optimizer
from sb3_qfunctional.common.bases import ActionBasis, evaluate_paired, evaluate_per_state, evaluate_shared
from sb3_qfunctional.common.candidates import DEFAULT_BANK_MEMORY_MB, ActionBank, FixedCandidates, check_sample_distribution
from sb3_qfunctional.common.constraints.masking import ConstrainedCandidates
from sb3_qfunctional.common.constraints.protocol import ActionConstraint
from sb3_qfunctional.common.selection import boltzmann_index, check_acting_reduction, combine_critics_min, greedy_index
from sb3_qfunctional.common.settings import (
    DEFAULT_BASIS,
    DEFAULT_INTERACTION_ORDER,
    DEFAULT_RANK,
    bank_size_for,
    basis_interaction_order,
    build_basis,
    check_architecture,
    check_network,
    check_normalization,
)
from sb3_qfunctional.common.torch_layers import make_coefficient_mlp
from sb3_qfunctional.common.validation import check_bool, check_finite_number, check_positive_int


class CoefficientNetwork(BaseModel):
    """
    Maps observations to the basis coefficients of each critic: ``[n_critics, batch, n_features]``.

    Each critic is its own network (like TD3's twin critics), all evaluated as one ``EnsembleMLP`` (or
    ``EnsembleResidualMLP`` with ``architecture="residual"``); they share
    one features extractor only when ``share_features_extractor`` is set.

    :param observation_space: Observation space
    :param action_space: Action space
    :param n_features: number of basis features (coefficients per critic)
    :param net_arch: hidden layer sizes of each coefficient MLP
    :param activation_fn: activation function of the hidden layers
    :param n_critics: number of critics
    :param share_features_extractor: one features extractor for all critics instead of one each
    :param features_extractor_class: Features extractor to use
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to normalize images or not, dividing by 255.0
    :param normalization: ``None``, ``"layer_norm"`` or ``"batch_renorm"`` in the MLPs (see ``EnsembleMLP``)
    :param normalization_kwargs: settings of the normalisation layers
    :param architecture: ``"mlp"`` or ``"residual"`` (see ``make_coefficient_mlp``)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        n_features: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
        n_critics: int,
        share_features_extractor: bool,
        features_extractor_class: type[BaseFeaturesExtractor],
        features_extractor_kwargs: dict[str, Any] | None,
        normalize_images: bool,
        normalization: str | None = None,
        normalization_kwargs: dict[str, Any] | None = None,
        architecture: str = "mlp",
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images=normalize_images,
        )
        self.n_critics = n_critics
        self.share_features_extractor = share_features_extractor
        n_extractors = 1 if share_features_extractor else n_critics
        extractors = [self.make_features_extractor() for _ in range(n_extractors)]
        self.features_extractors = nn.ModuleList(extractors)
        features_dim = extractors[0].features_dim
        self.coefficient_net = make_coefficient_mlp(
            architecture, n_critics, features_dim, n_features, net_arch, activation_fn, normalization,
            normalization_kwargs,
        )  # fmt: skip

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: a batch of observations
        :return: coefficients ``[n_critics, batch, n_features]``
        """
        extractors = cast(list[BaseFeaturesExtractor], list(self.features_extractors))
        if self.share_features_extractor:
            features = self.extract_features(obs, extractors[0])  # [B, features_dim]
            stacked = features.unsqueeze(0).expand(self.n_critics, *features.shape)
        else:
            stacked = th.stack([self.extract_features(obs, extractor) for extractor in extractors])
        return self.coefficient_net(stacked)

    def critic_forward(self, obs: PyTorchObs, critic: int) -> th.Tensor:
        """
        The coefficients of one critic only (cheaper than ``forward`` when the others are not needed).

        :return: ``[batch, n_features]``
        """
        extractor = cast(BaseFeaturesExtractor, self.features_extractors[0 if self.share_features_extractor else critic])
        return self.coefficient_net.member_forward(self.extract_features(obs, extractor), critic)


class QFunctionalPolicy(FixedCandidates, ConstrainedCandidates, BasePolicy):
    """
    Policy of the Q-functional algorithms: online and target coefficient networks, the action basis,
    the precomputed action bank and the optimizer. There is no actor: actions are the best of
    ``n_action_samples`` sampled candidates (Eq. 6).

    :param observation_space: Observation space
    :param action_space: Action space (a bounded ``Box``)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param basis: ``"legendre"`` (default), ``"fourier"``, ``"polynomial"``, or an ``ActionBasis`` instance
    :param rank: maximal total degree of the basis terms (named bases only)
    :param scale_power: each basis term is divided by ``||c||^scale_power`` (named bases only; default 2,
        as in the authors' code)
    :param interaction_order: keep only the basis terms that couple at most this many action dimensions (named
        bases only): ``None`` (the paper's) keeps every term of total degree ``<= rank``, ``C(rank + d, d)`` of them;
        ``2`` keeps the additive and pairwise ones, ``1 + rank d + C(rank, 2) C(d, 2)`` (460 instead of 1140 at
        rank 3 for Humanoid's 17 dimensions), a size that grows as ``d^2``; ``1`` the additive ones. ``"auto"``
        (default) is ``None`` on action spaces of up to 9 dimensions (the paper's basis on every task but Humanoid),
        and on larger ones the largest order within 256 terms (order 1 at rank 3 and ``d = 17``); the policy saves
        the order it resolved to (``common.bases.resolve_interaction_order``)
    :param net_arch: hidden layers of each coefficient network (default ``[256, 256]``, paper Table 2), or SB3's
        ``dict(pi=[...], qf=[...])``: ``qf`` is used, a ``pi`` is ignored with a warning (there is no actor)
    :param activation_fn: activation function (default ``nn.Tanh``, paper Table 2)
    :param normalization: ``None`` (default, the paper's networks), ``"layer_norm"`` (after each hidden linear
        layer, before its activation) or ``"batch_renorm"`` (sb3-contrib's ``BatchRenorm1d`` before every linear
        layer, as in CrossQ's critic; ``predict`` uses its running statistics)
    :param normalization_kwargs: settings of the normalisation layers: ``eps`` for ``"layer_norm"``; ``momentum``,
        ``eps`` and ``warmup_steps`` for ``"batch_renorm"`` (``BatchRenorm1d``'s defaults: 0.01, 0.001, 100,000)
    :param architecture: ``"mlp"`` (default, the paper's: ``net_arch`` are the hidden layers) or ``"residual"``
        (SimBa's residual blocks, ``common.torch_layers.EnsembleResidualMLP``: ``net_arch`` gives one width per
        block, all equal, each block's inner layer 4x as wide, with pre-activation LayerNorm; use it with
        ``activation_fn=nn.ReLU`` as SimBa does, and without ``normalization``)
    :param n_critics: number of coefficient networks (critics)
    :param n_action_samples: candidates evaluated to pick an action. ``predict(deterministic=True)`` uses a
        fixed set of this many candidates saved with the policy; otherwise a fresh draw (``sample_candidates``).
        Change it with ``set_n_action_samples``.
    :param sample_distribution: the candidates' distribution, for acting and for the targets: ``"uniform"``
        (default, the paper's) on ``[-1, 1]^d``; ``"multiscale"``, each uniform candidate scaled by its own
        factor from ``U(0, 1)``, so that some are small in every coordinate; ``"mixed"``, half of each; or
        ``"bang_off_bang"``, uniform but for a quarter of the candidates with every coordinate in ``{-1, 0, 1}``
        (``common.candidates``). The random warm-up stays uniform (the algorithm's ``warmup_distribution``).
        The soft algorithms (``ent_coef``) take ``"uniform"`` only.
    :param acting_reduction: how acting combines the critics: ``"mean"`` (default, the paper's) maximises their mean
        Q, the Q of their mean coefficients (one GEMM); ``"min"`` maximises their element-wise minimum, as SAC's actor
        does, so that actions where the critics disagree rank lower (one GEMM per critic). The targets are
        unchanged. ``"min"`` is a ``ValueError`` with an ``action_optimizer`` (which climbs the mean's Q) and with
        the soft algorithms (``ent_coef``).
    :param temperature: Boltzmann temperature of ``predict(deterministic=False)`` (Eq. 7): with ``tau > 0`` one
        candidate is drawn with probability ``softmax(Q / tau)``; 0 picks the best candidate. It is a buffer of the
        policy (saved with it); the soft algorithms keep it equal to their entropy coefficient.
    :param bank_size: actions in the precomputed bank; ``None`` for as many as ``bank_memory_mb`` allows,
        up to one million (the authors' size)
    :param bank_memory_mb: memory budget of the bank in MiB (a larger explicit ``bank_size`` is an error)
    :param use_action_bank: draw candidates from the precomputed bank (default, as in the paper's experiments);
        ``False`` draws fresh actions and computes their features on every draw (the paper's appendix
        "Precomputing Basis Representations" compares the two), and allocates no bank (``bank_memory_mb`` is then
        unused, and a ``bank_size`` is an error)
    :param share_features_extractor: whether the critics share one features extractor
    :param features_extractor_class: Features extractor to use
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to normalize images or not, dividing by 255.0
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer.
        For Adam and AdamW, ``fused=True`` is added unless ``fused``, ``foreach`` or ``differentiable`` is given
        (pass ``fused=False`` on a device without a fused Adam kernel).
    :param target_network: keep a target copy of the coefficient networks (``False``: none, as in CrossQ; set by
        the algorithm's ``target_network``)
    :param action_optimizer: ``None``, ``"cem"``, ``"gradient"`` or ``"coordinate"``: refine the best sampled
        candidates of each state when acting greedily (see ``action_optimizers``; set by the algorithm's keyword of
        the same name)
    :param action_optimizer_kwargs: the optimizer's settings
    :param action_constraint: ``None``, or ``constraint(actions, observations) -> mask`` (``common.constraints``,
        set by the algorithm's keyword of the same name): every action the policy returns is feasible. A
        state-independent constraint restricts the action bank and the deterministic candidates once, here; a
        state-dependent one masks each draw, at the observations in the env's own units (see ``predict``).
    """

    action_space: spaces.Box
    q_net: CoefficientNetwork
    q_net_target: CoefficientNetwork | None
    action_optimizer: ActionOptimizer | None
    deterministic_candidates: th.Tensor
    deterministic_features: th.Tensor
    temperature: th.Tensor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        basis: str | ActionBasis = DEFAULT_BASIS,
        rank: int = DEFAULT_RANK,
        scale_power: float | None = None,
        interaction_order: int | str | None = DEFAULT_INTERACTION_ORDER,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        normalization: str | None = None,
        normalization_kwargs: dict[str, Any] | None = None,
        architecture: str = "mlp",
        n_critics: int = 1,
        n_action_samples: int = 1000,
        sample_distribution: str = "uniform",
        acting_reduction: str = "mean",
        temperature: float = 0.0,
        bank_size: int | None = None,
        bank_memory_mb: float = DEFAULT_BANK_MEMORY_MB,
        use_action_bank: bool = True,
        share_features_extractor: bool = False,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        target_network: bool = True,
        action_optimizer: str | None = None,
        action_optimizer_kwargs: dict[str, Any] | None = None,
        action_constraint: ActionConstraint | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,  # actions live in [-1, 1]; predict() unscales them to the env bounds
            normalize_images=normalize_images,
        )
        if not isinstance(action_space, spaces.Box):
            raise ValueError(f"Q-functionals need a Box action space, got {action_space}")
        self.action_dim = int(np.prod(action_space.shape))
        self.basis_arg = basis
        self.rank = rank
        self.scale_power = scale_power
        #: the order the basis is built with (``"auto"`` resolved, once, here), which ``policy.save`` writes
        self.interaction_order = basis_interaction_order(basis, self.action_dim, rank, interaction_order)
        # The bank is sized from the basis's closed-form feature count before the basis is built: an oversized basis
        # is a clear error at once, not after seconds of building it.
        size = bank_size_for(
            basis,
            self.action_dim,
            rank,
            scale_power,
            use_action_bank,
            bank_size,
            bank_memory_mb,
            check_positive_int("n_action_samples", n_action_samples),
            self.interaction_order,
        )
        self.basis = build_basis(basis, self.action_dim, rank, scale_power, self.interaction_order)
        self.net_arch = check_network(net_arch, activation_fn)
        self.activation_fn = activation_fn
        check_normalization(normalization, normalization_kwargs)
        self.normalization = normalization
        self.normalization_kwargs = normalization_kwargs
        self.architecture = check_architecture(architecture, self.net_arch, normalization)
        self.target_network = check_bool("target_network", target_network)
        self.action_optimizer = make_action_optimizer(action_optimizer, action_optimizer_kwargs)
        self.n_critics = check_positive_int("n_critics", n_critics)
        self.n_action_samples = self._check_n_action_samples(n_action_samples)
        self.sample_distribution = check_sample_distribution(sample_distribution)
        self.acting_reduction = check_acting_reduction(acting_reduction)
        if self.acting_reduction != "mean" and self.action_optimizer is not None:
            raise ValueError(
                f"acting_reduction={self.acting_reduction!r} with action_optimizer={self.action_optimizer.name!r}: the "
                "optimizer refines the critics' mean Q; use acting_reduction='mean' with an action_optimizer"
            )
        self.bank_size = bank_size
        self.bank_memory_mb = bank_memory_mb
        self.share_features_extractor = share_features_extractor
        self.use_action_bank = size is not None
        self.bank = None if size is None else ActionBank(self.basis, size, self.sample_distribution)
        self._setup_action_constraint(action_constraint)

        # The fixed candidates of predict(deterministic=True) are saved with the policy; their features are
        # derived, so they are recomputed after loading instead of saved. Where they were drawn from is no tensor:
        # the algorithm saves it with its data, and hands it to ``saved_candidates_source`` before loading.
        self.register_buffer("deterministic_candidates", self._draw_deterministic_candidates(self.n_action_samples))
        self.register_buffer("deterministic_features", self.basis(self.deterministic_candidates), persistent=False)
        #: the ``candidate_source`` of the fixed candidates in the next state dict loaded (``None``: this policy's own)
        self.saved_candidates_source: dict[str, Any] | None = None
        self.register_load_state_dict_pre_hook(FixedCandidates._before_load_state_dict)
        self.register_load_state_dict_post_hook(FixedCandidates._after_load_state_dict)
        self.register_buffer("temperature", th.tensor(check_finite_number("temperature", temperature, minimum=0.0)))
        if isinstance(self.action_optimizer, GradientAscentOptimizer):
            self.basis.derivative_table()  # built here, not inside a compiled update
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.q_net = self.make_coefficient_network()
        self.q_net_target = None
        if self.target_network:
            self.q_net_target = self.make_coefficient_network()
            self.q_net_target.load_state_dict(self.q_net.state_dict())
            self.q_net_target.set_training_mode(False)
        optimizer_kwargs = dict(self.optimizer_kwargs)
        user_choice = {"fused", "foreach", "differentiable"} & set(optimizer_kwargs)
        if self.optimizer_class in (th.optim.Adam, th.optim.AdamW) and not user_choice:
            # The fused kernel does the same update as the default loop, ~3x faster on CPU for these networks.
            optimizer_kwargs["fused"] = True
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.q_net.parameters(),
            lr=lr_schedule(1),
            **optimizer_kwargs,
        )

    def make_coefficient_network(self) -> CoefficientNetwork:
        return CoefficientNetwork(
            self.observation_space,
            self.action_space,
            n_features=self.basis.n_features,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            n_critics=self.n_critics,
            share_features_extractor=self.share_features_extractor,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            normalize_images=self.normalize_images,
            normalization=self.normalization,
            normalization_kwargs=self.normalization_kwargs,
            architecture=self.architecture,
        ).to(self.device)

    # Eqs. 3-5, in the three layouts of bases.py: one candidate set shared by the batch (one GEMM), one action per
    # state, and one candidate set per state.
    evaluate_shared = staticmethod(evaluate_shared)
    evaluate_paired = staticmethod(evaluate_paired)
    evaluate_per_state = staticmethod(evaluate_per_state)

    def q_values(
        self, obs: PyTorchObs | np.ndarray | dict[str, np.ndarray], actions: th.Tensor | np.ndarray, critic: int = 0
    ) -> th.Tensor:
        """
        Q-values (float32) of ``actions`` given in the policy's scaled ``[-1, 1]`` action space:

        - ``[B, A]``: one action per state -> ``[B]``
        - ``[B, K, A]``: ``K`` actions per state -> ``[B, K]``
        - ``[K, A]`` with ``K != B``: one candidate set shared by the whole batch -> ``[B, K]``

        (``[B, A]`` is ambiguous when ``K == B``; it is read as one action per state.)

        Evaluated as ``predict`` evaluates them: in eval mode (batch renorm uses its running statistics, which stay
        unchanged) and without gradients; the policy's train/eval mode is restored afterwards. For gradients through
        Q, call the coefficient network and ``evaluate_*`` directly, as ``train`` does.

        :param obs: a batch of observations (tensors, or numpy arrays as given to ``predict``)
        :param actions: the actions to evaluate
        :param critic: which critic to use
        """
        if isinstance(critic, bool) or not isinstance(critic, int | np.integer) or not 0 <= critic < self.n_critics:
            raise ValueError(f"critic must be an integer in [0, {self.n_critics}), got {critic!r}")
        actions = th.as_tensor(actions, dtype=th.float32, device=self.device)
        if actions.ndim not in (2, 3) or actions.shape[-1] != self.action_dim:
            raise ValueError(
                f"actions must have shape [B, {self.action_dim}], [B, K, {self.action_dim}] or [K, {self.action_dim}], "
                f"got {tuple(actions.shape)}"
            )
        if not isinstance(obs, th.Tensor | dict) or (
            isinstance(obs, dict) and not all(isinstance(v, th.Tensor) for v in obs.values())
        ):
            obs, _ = self.obs_to_tensor(obs)  # type: ignore[arg-type]
        was_training = self.q_net.training
        self.set_training_mode(False)
        try:
            with th.no_grad():
                coefficients = self.q_net.critic_forward(cast(PyTorchObs, obs), critic)  # [B, F]
                features = self.basis(actions)
        finally:
            self.set_training_mode(was_training)
        batch_size = coefficients.shape[0]
        if actions.ndim == 3:
            if actions.shape[0] != batch_size:
                raise ValueError(
                    f"actions of shape [B, K, A] must have B={batch_size} (the observation batch), got {actions.shape[0]}"
                )
            return self.evaluate_per_state(coefficients, features)
        if actions.shape[0] == batch_size:
            return self.evaluate_paired(coefficients, features)
        return self.evaluate_shared(coefficients, features)

    # --- Acting (Eq. 6: the best of n_action_samples candidates) ---------------------------------------------

    def _check_n_action_samples(self, n_action_samples: int) -> int:
        """A positive number, and at least as many as the action optimizer refines."""
        n_action_samples = check_positive_int("n_action_samples", n_action_samples)
        if self.action_optimizer is not None and self.action_optimizer.n_candidates_needed > n_action_samples:
            raise ValueError(
                f"{self.action_optimizer} refines the best {self.action_optimizer.n_candidates_needed} sampled "
                f"candidates, more than n_action_samples={n_action_samples}"
            )
        return n_action_samples

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        constraint_observation: np.ndarray | dict[str, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        SB3's ``predict``. Under a state-dependent action constraint, ``constraint_observation`` is the observation
        in the env's own units when ``observation`` is not (normalised by ``VecNormalize``); without it, see
        ``constraint_observations``.
        """
        if constraint_observation is None or self.constraint is None or self.constraint.state_independent:
            return super().predict(observation, state, episode_start, deterministic)  # (no state to read)
        self._env_observation, _ = self.obs_to_tensor(constraint_observation)
        try:
            return super().predict(observation, state, episode_start, deterministic)
        finally:
            self._env_observation = None

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """
        The action for the mean of the critics (the mean of their Q is the Q of their mean coefficients, so this
        costs one GEMM whatever the number of critics), or for their minimum (``acting_reduction="min"``, one GEMM
        per critic): the best of the fixed candidates when ``deterministic``;
        otherwise the best of freshly drawn candidates (Eq. 6), or a Boltzmann draw among them when the
        ``temperature`` is positive (Eq. 7). An ``action_optimizer`` then refines the greedy choice; when
        ``deterministic``, its random draws come from a generator seeded afresh on each call, so an observation
        always gets the same action. Under an action constraint, only feasible candidates are chosen from, and a
        refined action that is infeasible gives way to the best feasible candidate.

        :return: actions ``[B, d]`` in ``[-1, 1]``
        """
        if deterministic:
            candidates, features = self.deterministic_candidates, self.deterministic_features
        else:
            candidates, features = self.sample_candidates(self.n_action_samples)
        coefficients = self.q_net(observation)  # [C, B, F]
        if self.acting_reduction == "mean":
            coefficients = coefficients.mean(dim=0)  # [B, F]
        q_values = self.evaluate_shared(coefficients, features)  # [B, K], or [C, B, K] for "min"
        generator = th.Generator(device=coefficients.device).manual_seed(0) if deterministic else None
        env_observations = self.constraint_observations(observation)
        if self.masks_candidates:
            masked = self.mask_infeasible(coefficients, candidates, q_values, env_observations, generator=generator)
            q_values, candidates = masked.q_values, masked.candidates
        if self.acting_reduction == "min":
            q_values = combine_critics_min(q_values)  # [B, K]
        if not deterministic and self.temperature.item() > 0:
            return candidates[boltzmann_index(q_values, self.temperature)]
        if self.action_optimizer is None:
            return candidates[greedy_index(q_values)]
        actions, _ = self.action_optimizer.refine(coefficients, self.basis, candidates, q_values, generator)
        if self.constraint is not None:
            feasible = self.constraint.paired(actions, env_observations)  # [B]
            actions = th.where(feasible.unsqueeze(1), actions, candidates[greedy_index(q_values)])
        return actions

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                lr_schedule=self._dummy_schedule,  # dummy lr schedule, not needed for loading policy alone
                basis=self.basis_arg,
                rank=self.rank,
                scale_power=self.scale_power,
                interaction_order=self.interaction_order,
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                normalization=self.normalization,
                normalization_kwargs=self.normalization_kwargs,
                architecture=self.architecture,
                n_critics=self.n_critics,
                n_action_samples=self.n_action_samples,
                sample_distribution=self.sample_distribution,
                acting_reduction=self.acting_reduction,
                temperature=float(self.temperature),
                bank_size=self.bank_size,
                bank_memory_mb=self.bank_memory_mb,
                use_action_bank=self.use_action_bank,
                share_features_extractor=self.share_features_extractor,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                target_network=self.target_network,
                action_optimizer=None if self.action_optimizer is None else self.action_optimizer.name,
                action_optimizer_kwargs=None if self.action_optimizer is None else self.action_optimizer.kwargs(),
                action_constraint=self.action_constraint,
            )
        )
        return data

    def save(self, path: str) -> None:
        """
        Save the policy alone, as SB3's ``BasePolicy.save`` does, but with cloudpickle, as SB3's ``model.save`` uses:
        an ``action_constraint`` given as a lambda or a closure is saved with it (plain pickle refuses those).
        ``QFunctionalPolicy.load`` reads the file back.
        """
        import cloudpickle

        th.save({"state_dict": self.state_dict(), "data": self._get_constructor_parameters()}, path, pickle_module=cloudpickle)

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the online network in training or evaluation mode (affects batch norm and dropout).
        SB3 calls this before every ``predict`` and every ``train``; the module walk is skipped when
        the mode does not change (e.g. over the many ``predict`` calls of an evaluation).
        """
        if self.q_net.training != mode:
            self.q_net.set_training_mode(mode)
        self.training = mode


MlpPolicy = QFunctionalPolicy


class CnnPolicy(QFunctionalPolicy):
    """
    Q-functional policy for image observations: ``QFunctionalPolicy`` with a ``NatureCNN`` features extractor.
    See ``QFunctionalPolicy`` for the parameters.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Box, lr_schedule: Schedule, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", NatureCNN)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)


class MultiInputPolicy(QFunctionalPolicy):
    """
    Q-functional policy for ``Dict`` observations: ``QFunctionalPolicy`` with a ``CombinedExtractor``.
    See ``QFunctionalPolicy`` for the parameters.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Box, lr_schedule: Schedule, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)
