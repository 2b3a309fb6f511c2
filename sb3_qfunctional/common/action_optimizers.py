"""
Action optimizers: refine the best of the sampled candidates of each state.

Uniform sampling thins out with the action dimension (1000 samples are about 10 per dimension at d = 3, 3.2 at
d = 6 and 1.5 at d = 17), so the best sample can be far from the maximiser of Q(s, .). The shared-sample GEMM stays
the first stage: ``Q = coefficients @ features.T`` over ``K`` candidates shared by the batch. An optimizer then
refines only a few of the best candidates of each state:

- ``"cem"``: the cross-entropy method, as in QT-Opt: fit a Gaussian per state to the elite candidates, draw from it,
  refit to the new elites, a few times.
- ``"gradient"``: projected gradient ascent on ``Q(s, .)``, from the best few candidates. The basis gives
  ``d features / d a`` in closed form (``ActionBasis.value_and_gradient``): each partial derivative of Q is itself
  a Q-functional, so a step costs one small GEMM per state and no pass through the network.
- ``"coordinate"``: coordinate ascent over a grid of values per action dimension, the others held. With an additive
  basis (``interaction_order=1``) one sweep is the exact maximiser on the grid, at a cost linear in ``d``.

Each returns, per state, the best action it has evaluated, the starting candidate included: a refined action is
never worse than the best sampled one, and it stays in ``[-1, 1]``.
"""

from collections.abc import Callable
from typing import Any, ClassVar

import torch as th

from sb3_qfunctional.common.bases import ActionBasis, evaluate_paired, evaluate_per_state
from sb3_qfunctional.common.validation import check_bool, check_finite_number, check_positive_int


def best_per_state(actions: th.Tensor, values: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    The best of ``M`` actions of each state.

    :param actions: ``[B, M, d]``
    :param values: ``[B, M]``
    :return: actions ``[B, d]`` and their values ``[B]``
    """
    values, index = values.max(dim=1)
    return actions[th.arange(actions.shape[0], device=actions.device), index], values


def top_candidates(candidates: th.Tensor, q_values: th.Tensor, n_best: int) -> tuple[th.Tensor, th.Tensor]:
    """
    The ``n_best`` best shared candidates of each state, best first.

    :param candidates: ``[K, d]``
    :param q_values: ``[B, K]``
    :return: actions ``[B, n_best, d]`` and their values ``[B, n_best]``
    """
    values, index = q_values.topk(n_best, dim=1)
    return candidates[index], values


class ActionOptimizer:
    """
    Base class: refine the best sampled candidates of each state, for one set of coefficients per state.

    :param refine_targets: also refine the next-state actions that the bootstrapped targets are computed from (the
        refined action's Q joins the sampled ones before the max / top-n); ``False`` refines only the actions taken
    """

    name: ClassVar[str] = ""
    #: the keyword arguments of the optimizer (``action_optimizer_kwargs``), with their defaults
    defaults: ClassVar[dict[str, Any]] = {}

    def __init__(self, refine_targets: bool = False):
        self.refine_targets = check_bool("refine_targets", refine_targets)

    @property
    def n_candidates_needed(self) -> int:
        """How many sampled candidates the first stage must provide (its top few are refined)."""
        raise NotImplementedError

    def refine(
        self,
        coefficients: th.Tensor,
        basis: ActionBasis,
        candidates: th.Tensor,
        q_values: th.Tensor,
        generator: th.Generator | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        :param coefficients: ``[B, F]``, the Q-functional of each state
        :param basis: the action basis the coefficients belong to
        :param candidates: ``[K, d]``, the shared sampled candidates in ``[-1, 1]``
        :param q_values: ``[B, K]``, their Q-values (``coefficients @ features.T``)
        :param generator: random generator for the optimizers that draw samples (``None``: torch's global one)
        :return: refined actions ``[B, d]`` in ``[-1, 1]`` and their Q-values ``[B]``, each at least the best
            candidate's
        """
        starts, start_values = top_candidates(candidates, q_values, self.n_candidates_needed)  # [B, M, d], [B, M]
        return self._refine(coefficients, basis, starts, start_values, generator)

    def _refine(
        self,
        coefficients: th.Tensor,
        basis: ActionBasis,
        starts: th.Tensor,
        start_values: th.Tensor,
        generator: th.Generator | None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """From the best ``M`` candidates of each state (``[B, M, d]``, best first) and their values ``[B, M]``."""
        raise NotImplementedError

    def kwargs(self) -> dict[str, Any]:
        """The settings, as given to ``make_action_optimizer``."""
        return {key: getattr(self, key) for key in self.defaults}

    def __repr__(self) -> str:
        settings = ", ".join(f"{key}={value!r}" for key, value in self.kwargs().items())
        return f"{type(self).__name__}({settings})"


class CEMOptimizer(ActionOptimizer):
    """
    The cross-entropy method (QT-Opt's defaults: 64 samples, 6 elites, 2 iterations). The first Gaussian of each state
    is fitted to its ``n_elites`` best shared candidates; each iteration draws ``n_samples`` actions from it (clipped
    to ``[-1, 1]``), and refits it to the ``n_elites`` best of them.

    :param n_samples: actions drawn per state and iteration
    :param n_elites: how many of the best actions each Gaussian is fitted to (at most ``n_samples``)
    :param n_iterations: refits
    :param min_std: floor of the Gaussian's standard deviation in each dimension (so that it never collapses)
    :param refine_targets: see ``ActionOptimizer``
    """

    name = "cem"
    defaults: ClassVar[dict[str, Any]] = dict(n_samples=64, n_elites=6, n_iterations=2, min_std=0.01, refine_targets=False)

    def __init__(
        self,
        n_samples: int = 64,
        n_elites: int = 6,
        n_iterations: int = 2,
        min_std: float = 0.01,
        refine_targets: bool = False,
    ):
        super().__init__(refine_targets)
        self.n_samples = check_positive_int("n_samples", n_samples)
        self.n_elites = check_positive_int("n_elites", n_elites)
        self.n_iterations = check_positive_int("n_iterations", n_iterations)
        self.min_std = check_finite_number("min_std", min_std, minimum=0.0, strictly=True)
        if self.n_elites > self.n_samples:
            raise ValueError(f"n_elites={n_elites} cannot exceed n_samples={n_samples} (the elites are the best samples)")

    @property
    def n_candidates_needed(self) -> int:
        return self.n_elites

    def _refine(
        self,
        coefficients: th.Tensor,
        basis: ActionBasis,
        starts: th.Tensor,
        start_values: th.Tensor,
        generator: th.Generator | None,
    ) -> tuple[th.Tensor, th.Tensor]:
        elites, elite_values = starts, start_values  # [B, E, d], [B, E]
        best_action, best_value = elites[:, 0], elite_values[:, 0]  # [B, d], [B]
        batch_size, action_dim = best_action.shape
        for _ in range(self.n_iterations):
            mean = elites.mean(dim=1, keepdim=True)  # [B, 1, d]
            std = elites.std(dim=1, keepdim=True, correction=0).clamp(min=self.min_std)  # [B, 1, d]
            noise = th.randn(batch_size, self.n_samples, action_dim, generator=generator, device=mean.device, dtype=mean.dtype)
            samples = (mean + std * noise).clamp(-1.0, 1.0)  # [B, M, d]
            values = evaluate_per_state(coefficients, basis(samples))  # [B, M]
            elite_values, index = values.topk(self.n_elites, dim=1)
            elites = samples.gather(1, index.unsqueeze(-1).expand(-1, -1, action_dim))
            better = elite_values[:, 0] > best_value
            best_action = th.where(better.unsqueeze(-1), elites[:, 0], best_action)
            best_value = th.where(better, elite_values[:, 0], best_value)
        return best_action, best_value


class GradientAscentOptimizer(ActionOptimizer):
    """
    Projected gradient ascent on ``Q(s, .)`` from the ``n_starts`` best shared candidates of each state. Each step
    moves ``step_size`` (in the ``[-1, 1]`` action units) along the normalised gradient, so the step does not depend
    on the scale of Q, then clips to ``[-1, 1]``; a step that does not raise Q is not taken, and that start's step
    size is halved (backtracking), so Q never falls along the way.

    :param n_starts: candidates refined per state
    :param n_iterations: gradient steps
    :param step_size: length of the first step, in ``(0, 2]``
    :param refine_targets: see ``ActionOptimizer``
    """

    name = "gradient"
    defaults: ClassVar[dict[str, Any]] = dict(n_starts=4, n_iterations=10, step_size=0.1, refine_targets=False)

    def __init__(self, n_starts: int = 4, n_iterations: int = 10, step_size: float = 0.1, refine_targets: bool = False):
        super().__init__(refine_targets)
        self.n_starts = check_positive_int("n_starts", n_starts)
        self.n_iterations = check_positive_int("n_iterations", n_iterations)
        self.step_size = check_finite_number("step_size", step_size, minimum=0.0, strictly=True)
        if self.step_size > 2.0:
            raise ValueError(f"step_size must be in (0, 2] (the width of the [-1, 1] action space), got {step_size!r}")

    @property
    def n_candidates_needed(self) -> int:
        return self.n_starts

    def _refine(
        self,
        coefficients: th.Tensor,
        basis: ActionBasis,
        starts: th.Tensor,
        start_values: th.Tensor,
        generator: th.Generator | None,
    ) -> tuple[th.Tensor, th.Tensor]:
        actions, values = starts, start_values  # [B, M, d], [B, M]
        step = th.full_like(values, self.step_size)  # [B, M]
        # Q and its d partial derivatives are Q-functionals of the action: their coefficients once, then one GEMM a step
        gradient_coefficients = basis.gradient_coefficients(coefficients)  # [B, 1 + d, F]
        _, gradient = basis.value_and_gradient_from(gradient_coefficients, actions)  # [B, M, d]
        for _ in range(self.n_iterations):
            direction = gradient / gradient.norm(dim=-1, keepdim=True).clamp(min=1e-12)
            proposal = (actions + step.unsqueeze(-1) * direction).clamp(-1.0, 1.0)
            proposal_values, proposal_gradient = basis.value_and_gradient_from(gradient_coefficients, proposal)
            better = proposal_values > values
            actions = th.where(better.unsqueeze(-1), proposal, actions)
            values = th.where(better, proposal_values, values)
            gradient = th.where(better.unsqueeze(-1), proposal_gradient, gradient)
            step = th.where(better, step, step / 2)
        return best_per_state(actions, values)


class CoordinateAscentOptimizer(ActionOptimizer):
    """
    Coordinate ascent on ``Q(s, .)`` from the ``n_starts`` best shared candidates of each state: one action dimension
    at a time, the others held, that coordinate moves to the best of ``n_grid`` values if one of them raises Q. A sweep
    visits every dimension once. The first sweep's values are evenly spaced over ``[-1, 1]``, both ends included;
    each later sweep's span one step of the previous grid on either side of the current value (clipped to the box),
    so the resolution is ``2 / (n_grid - 1)`` after one sweep and shrinks by ``(n_grid - 1) / 2`` with each further
    one. A sweep costs ``d * n_grid`` evaluations per start.

    For an additive basis (``interaction_order=1``, or rank 1, or d = 1: ``Q(s, a) = c_0(s) + sum_i g_i(s, a_i)``)
    each coordinate's best value does not depend on the others, so every coordinate moves at once, from ``n_grid``
    evaluations per start and sweep (``is_additive``), and the first sweep finds the maximiser over the whole first
    grid, ``n_grid ** d`` actions, whatever the start; the later sweeps refine it. For coupled bases it is a local
    search, like gradient ascent, that needs no derivatives and reaches the box's faces and corners, where bang-bang
    actions lie.

    :param n_starts: candidates refined per state
    :param n_grid: values tried per coordinate and sweep (at least 3: the two ends and the middle)
    :param n_sweeps: sweeps over the dimensions
    :param refine_targets: see ``ActionOptimizer``
    """

    name = "coordinate"
    defaults: ClassVar[dict[str, Any]] = dict(n_starts=1, n_grid=33, n_sweeps=2, refine_targets=False)

    def __init__(self, n_starts: int = 1, n_grid: int = 33, n_sweeps: int = 2, refine_targets: bool = False):
        super().__init__(refine_targets)
        self.n_starts = check_positive_int("n_starts", n_starts)
        self.n_grid = check_positive_int("n_grid", n_grid)
        self.n_sweeps = check_positive_int("n_sweeps", n_sweeps)
        if self.n_grid < 3:
            raise ValueError(f"n_grid must be at least 3 (the grid holds both ends of [-1, 1] and 0), got {n_grid!r}")

    @property
    def n_candidates_needed(self) -> int:
        return self.n_starts

    def _refine(
        self,
        coefficients: th.Tensor,
        basis: ActionBasis,
        starts: th.Tensor,
        start_values: th.Tensor,
        generator: th.Generator | None,
    ) -> tuple[th.Tensor, th.Tensor]:
        actions, values = starts.clone(), start_values  # [B, M, d], [B, M]
        unit_grid = th.linspace(-1.0, 1.0, self.n_grid, device=actions.device, dtype=actions.dtype)  # [G]
        half_width = 1.0
        step = self._all_coordinates if is_additive(basis) else self._one_coordinate_at_a_time
        for sweep in range(self.n_sweeps):
            centre = actions if sweep > 0 else th.zeros_like(actions)
            values_tried = (centre.unsqueeze(-1) + half_width * unit_grid).clamp(-1.0, 1.0)  # [B, M, d, G]
            actions, values = step(coefficients, basis, actions, values, values_tried)
            half_width *= 2.0 / (self.n_grid - 1)  # one step of this sweep's grid on either side
        return best_per_state(actions, values)

    def _one_coordinate_at_a_time(
        self, coefficients: th.Tensor, basis: ActionBasis, actions: th.Tensor, values: th.Tensor, values_tried: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """One sweep, each coordinate in turn from the actions the previous ones left (``values_tried``: ``[B, M, d, G]``)."""
        batch_size, n_starts, action_dim = actions.shape
        for dim in range(action_dim):  # a loop over the action's coordinates, each step batched over the states
            proposals = actions.unsqueeze(2).repeat(1, 1, self.n_grid, 1)  # [B, M, G, d]
            proposals[..., dim] = values_tried[:, :, dim]
            proposal_values = evaluate_per_state(
                coefficients, basis(proposals.reshape(batch_size, n_starts * self.n_grid, action_dim))
            ).reshape(batch_size, n_starts, self.n_grid)
            best_values, index = proposal_values.max(dim=2)  # [B, M]
            better = best_values > values
            chosen = values_tried[:, :, dim].gather(2, index.unsqueeze(-1)).squeeze(-1)  # [B, M]
            actions[..., dim] = th.where(better, chosen, actions[..., dim])
            values = th.where(better, best_values, values)
        return actions, values

    def _all_coordinates(
        self, coefficients: th.Tensor, basis: ActionBasis, actions: th.Tensor, values: th.Tensor, values_tried: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        One sweep of an additive basis, every coordinate at once: Q is a constant plus one term per coordinate, so each
        coordinate's best value does not depend on the others. Probe ``g`` sets every coordinate to its ``g``-th tried
        value, and each coordinate's own terms are read off its features: ``G`` evaluations per start, not ``d * G``.
        """
        batch_size, n_starts, action_dim = actions.shape
        term_dims = basis.feature_dimensions().to(coefficients.dtype)  # [F, d]: the dimension of each feature
        weights = coefficients[:, None, None, :]  # [B, 1, 1, F]
        probes = values_tried.permute(0, 1, 3, 2).reshape(batch_size, n_starts * self.n_grid, action_dim)
        features = basis(probes).reshape(batch_size, n_starts, self.n_grid, -1)  # [B, M, G, F]
        per_coordinate = (features * weights) @ term_dims  # [B, M, G, d]: coordinate i's part of Q at its g-th value
        best, index = per_coordinate.max(dim=2)  # [B, M, d]
        current = (basis(actions) * weights[:, 0]) @ term_dims  # [B, M, d]: its part at the current action
        chosen = values_tried.gather(3, index.unsqueeze(-1)).squeeze(-1)  # [B, M, d]
        moved = th.where(best > current, chosen, actions)
        moved_values = evaluate_per_state(coefficients, basis(moved))  # [B, M]
        raised = moved_values > values  # (rounding aside, wherever a coordinate moved)
        return th.where(raised.unsqueeze(-1), moved, actions), th.where(raised, moved_values, values)


def is_additive(basis: ActionBasis) -> bool:
    """Whether every term of the basis depends on one action dimension at most (Q is a sum over the dimensions)."""
    return basis.action_dim == 1 or basis.rank == 1 or basis.interaction_order == 1


ACTION_OPTIMIZERS: dict[str, type[ActionOptimizer]] = {
    optimizer.name: optimizer for optimizer in (CEMOptimizer, GradientAscentOptimizer, CoordinateAscentOptimizer)
}


def make_action_optimizer(name: str | None, kwargs: dict[str, Any] | None = None) -> ActionOptimizer | None:
    """
    Build an action optimizer from the algorithm keywords ``action_optimizer`` and ``action_optimizer_kwargs``.

    :param name: ``None`` (the best of the uniform samples, as in the paper), ``"cem"``, ``"gradient"`` or
        ``"coordinate"``
    :param kwargs: the optimizer's settings (see ``CEMOptimizer``, ``GradientAscentOptimizer`` and
        ``CoordinateAscentOptimizer``)
    :return: the optimizer, or ``None``
    """
    kwargs = {} if kwargs is None else kwargs
    if not isinstance(kwargs, dict):
        raise ValueError(f"action_optimizer_kwargs must be a dict or None, got {kwargs!r}")
    if name is None:
        if kwargs:
            raise ValueError(f"action_optimizer_kwargs={kwargs} were given without an action_optimizer")
        return None
    if not isinstance(name, str) or name not in ACTION_OPTIMIZERS:
        raise ValueError(f"Unknown action_optimizer {name!r}: use None or one of {sorted(ACTION_OPTIMIZERS)}")
    optimizer_class = ACTION_OPTIMIZERS[name]
    unknown = sorted(set(kwargs) - set(optimizer_class.defaults))
    if unknown:
        raise ValueError(
            f"Unknown action_optimizer_kwargs {unknown} for action_optimizer={name!r}: "
            f"it takes {sorted(optimizer_class.defaults)}"
        )
    return optimizer_class(**kwargs)


def with_refined_maximiser(
    optimizer: ActionOptimizer,
    basis: ActionBasis,
    coefficients: th.Tensor,
    candidates: th.Tensor,
    q_values: th.Tensor,
    paired_feasible: Callable[[th.Tensor], th.Tensor] | None = None,
    n_feasible: th.Tensor | None = None,
) -> tuple[th.Tensor, th.Tensor | None]:
    """
    A table of sampled target Q-values with one more column: the Q of each state's refined maximiser
    (``refine_targets``), refined for the mean of the critics (the Q of their mean coefficients), as acting is.

    :param coefficients: ``[n_critics, B, F]``
    :param candidates: ``[K, d]``
    :param q_values: ``[n_critics, B, K]`` (``-inf`` where infeasible)
    :param paired_feasible: refined actions ``[B, d]`` -> feasible ``[B]`` under a constraint: an infeasible
        refinement does not count (``-inf``)
    :param n_feasible: ``[B]``, each state's number of feasible candidates, which a feasible refinement adds to
    :return: ``[n_critics, B, K + 1]``, and the new ``n_feasible``
    """
    mean_coefficients = coefficients.mean(dim=0)  # [B, F]
    mean_q_values = q_values.mean(dim=0)  # [B, K], the Q of the mean coefficients
    refined, _ = optimizer.refine(mean_coefficients, basis, candidates, mean_q_values)  # [B, d]
    refined_q_values = evaluate_paired(coefficients, basis(refined))  # [n_critics, B]
    if paired_feasible is not None:
        feasible = paired_feasible(refined)  # [B]
        refined_q_values = refined_q_values.masked_fill(~feasible, -th.inf)
        n_feasible = None if n_feasible is None else n_feasible + feasible
    return th.cat([q_values, refined_q_values.unsqueeze(-1)], dim=-1), n_feasible
