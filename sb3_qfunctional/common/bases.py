"""
Bases over the action space (paper Eqs. 3-5 and the appendix "Basis Representations").

Each basis maps actions in ``[-1, 1]^d`` (SB3's scaled action space) to a feature vector.
A Q-functional is the dot product of these features with state-dependent coefficients,
so evaluating many actions is one matrix product.

All three bases enumerate the same frequency vectors: every multi-index ``c`` in ``N^d`` of
total degree ``sum(c) <= rank`` (``C(rank + d, d)`` of them). Each feature is divided by
``||c||^p`` (``p = scale_power``, 2 by default; the constant term, whose norm is 0, is divided
by 1), as in the authors' code, so high-order terms start small.

``interaction_order = m`` keeps only the multi-indices with at most ``m`` non-zero entries: the terms that couple at
most ``m`` action dimensions (``m = 1``: additive; ``m = 2``: additive and pairwise). There are
``sum_{j <= m} C(d, j) C(rank, j)`` of them (``j`` dimensions, and ``C(rank, j)`` ways to give them positive degrees
of total at most ``rank``), which grows as ``d^m`` rather than ``d^rank``: at ``d = 17`` and rank 3, 460 terms for
``m = 2`` against 1140 for the whole basis. ``None`` (the paper's) keeps them all. ``"auto"`` (the policies' default,
``resolve_interaction_order``) keeps them all on action spaces of up to 9 dimensions, and on larger ones while there
are at most ``AUTO_MAX_TERMS`` (256) of them, else takes the largest order that stays within that: at rank 3, order 2
at ``d = 10-12`` and order 1 from ``d = 13`` (52 terms at Humanoid's ``d = 17``).
"""

import math
from collections.abc import Iterator

import torch as th
from torch import nn

from sb3_qfunctional.common.validation import check_finite_number, check_positive_int


def total_degree_multi_indices(action_dim: int, rank: int, interaction_order: int | None = None) -> list[tuple[int, ...]]:
    """
    All multi-indices of total degree at most ``rank``, ordered by degree, then lexicographically
    (highest power in the first dimension first), e.g. for d=2, rank=2:
    ``(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)`` as in the paper's appendix.

    :param action_dim: dimension ``d`` of the action space
    :param rank: maximal total degree
    :param interaction_order: keep only those with at most this many non-zero entries (``None``: all)
    :return: the ``C(rank + d, d)`` multi-indices (``n_terms(action_dim, rank, interaction_order)`` of them)
    """
    max_dims = action_dim if interaction_order is None else interaction_order
    indices = []
    for degree in range(rank + 1):
        for combo in _sorted_dimension_tuples(action_dim, degree, max_dims):
            exponents = [0] * action_dim
            for dim in combo:
                exponents[dim] += 1
            indices.append(tuple(exponents))
    return indices


def _sorted_dimension_tuples(action_dim: int, length: int, max_dims: int) -> Iterator[tuple[int, ...]]:
    """
    The non-decreasing ``length``-tuples over ``range(action_dim)`` with at most ``max_dims`` distinct entries, in
    lexicographic order: ``itertools.combinations_with_replacement``'s, less the tuples of more distinct entries,
    generated without visiting those (at ``d = 5000``, rank 3 and order 1 that is 15,000 tuples instead of ~2e10).
    """
    if length == 0:
        yield ()
        return
    prefix = [0] * length

    def extend(position: int, low: int, distinct: int) -> Iterator[tuple[int, ...]]:
        # the entry at ``position`` is at least ``low`` (the previous one); a value above it adds a distinct entry,
        # so once there are ``max_dims`` of them only ``low`` itself may follow
        for value in range(low, action_dim if distinct < max_dims else low + 1):
            prefix[position] = value
            count = distinct + (position == 0 or value != low)
            if position + 1 == length:
                yield tuple(prefix)
            else:
                yield from extend(position + 1, value, count)

    yield from extend(0, 0, 0)


def n_terms(action_dim: int, rank: int, interaction_order: int | None = None) -> int:
    """
    The number of multi-indices of ``total_degree_multi_indices``, in closed form: ``C(rank + d, d)``, or
    ``sum_{j <= m} C(d, j) C(rank, j)`` with ``interaction_order = m``.
    """
    if interaction_order is None:
        return math.comb(action_dim + rank, rank)
    return sum(math.comb(action_dim, j) * math.comb(rank, j) for j in range(min(interaction_order, rank, action_dim) + 1))


#: ``interaction_order="auto"`` keeps the whole basis on action spaces of up to this many dimensions, whatever the rank
#: (the rank-3 basis has 220 terms at d = 9 and 286 at d = 10)
AUTO_WHOLE_BASIS_MAX_DIM = 9
#: on larger ones, the whole basis while it has at most this many terms, else the largest order that stays within it.
#: 256 is the coefficient network's default hidden width: beyond it the network's output layer outgrows its hidden
#: layers, and the update's cost grows with the basis (``benchmarks/results/basis_cost.md``: at d = 17, batch 512, the
#: whole rank-3 basis costs 4.0x SAC's update, order 2 2.15x, order 1 1.06x; at d = 6 and 8 the whole basis, 84 and
#: 165 terms, costs at most 10 % and 30 % more than order 1)
AUTO_MAX_TERMS = 256


def resolve_interaction_order(action_dim: int, rank: int, interaction_order: object) -> int | None:
    """
    The interaction order of a named basis, with ``"auto"`` resolved: ``None`` (the whole basis) for at most
    ``AUTO_WHOLE_BASIS_MAX_DIM`` action dimensions or at most ``AUTO_MAX_TERMS`` terms; otherwise the largest order
    whose terms stay within ``AUTO_MAX_TERMS``, and 1 if none does. At rank 3: order 2 at d = 10-12, order 1 from
    d = 13 (52 terms at Humanoid's d = 17).

    :param action_dim: dimension of the action space
    :param rank: maximal total degree
    :param interaction_order: ``"auto"``, ``None`` (all terms) or a positive whole number
    :return: ``None`` or a positive whole number; a ``ValueError`` for anything else
    """
    if not isinstance(interaction_order, str):
        return check_interaction_order(interaction_order)
    if interaction_order != "auto":
        raise ValueError(
            f"interaction_order must be 'auto', None (every term) or a positive whole number, got {interaction_order!r}"
        )
    action_dim = check_positive_int("action_dim", action_dim)
    rank = check_positive_int("rank", rank)
    if action_dim <= AUTO_WHOLE_BASIS_MAX_DIM or n_terms(action_dim, rank) <= AUTO_MAX_TERMS:
        return None
    for order in range(min(rank, action_dim) - 1, 1, -1):
        if n_terms(action_dim, rank, order) <= AUTO_MAX_TERMS:
            return order
    return 1


def check_interaction_order(interaction_order: object) -> int | None:
    """``None`` or a positive whole number; a ``ValueError`` otherwise."""
    if interaction_order is None:
        return None
    return check_positive_int("interaction_order", interaction_order)


class ActionBasis(nn.Module):
    """
    Base class of the action bases: maps actions ``[..., d]`` in ``[-1, 1]`` to features ``[..., n_features]``.

    The multi-indices and the scaling are non-persistent buffers: they follow the module's
    device but are never written to a state dict (they are derived from ``action_dim`` and ``rank``).

    :param action_dim: dimension of the action space (``d >= 1``)
    :param rank: maximal total degree of the terms (``>= 1``)
    :param scale_power: each term is divided by ``||c||^scale_power`` (0 turns scaling off)
    :param interaction_order: keep only the terms of at most this many action dimensions (``None``: all)
    """

    name: str = ""
    #: features per frequency vector (2 for the Fourier basis's cosine and sine)
    features_per_term: int = 1
    #: the factor of every integer weight of ``_derivative_terms``
    derivative_factor: float = 1.0
    multi_indices: th.Tensor
    scale: th.Tensor

    def __init__(self, action_dim: int, rank: int = 3, scale_power: float = 2.0, interaction_order: int | None = None):
        super().__init__()
        self.action_dim = check_positive_int("action_dim", action_dim)
        self.rank = check_positive_int("rank", rank)
        self.scale_power = check_finite_number("scale_power", scale_power, minimum=0.0)
        self.interaction_order = check_interaction_order(interaction_order)
        multi_indices = total_degree_multi_indices(self.action_dim, self.rank, self.interaction_order)
        indices = th.tensor(multi_indices, dtype=th.long)  # [n_terms, d]
        norms = indices.double().norm(dim=1)
        norms[norms == 0] = 1.0  # the constant term is divided by 1
        scale = (1.0 / norms**self.scale_power).float()  # [n_terms]
        self.register_buffer("multi_indices", indices, persistent=False)
        self.register_buffer("scale", self._expand_scale(scale), persistent=False)
        # The derivative map, built on first use (gradient refinement only: at rank 8 in 17 dimensions it is millions
        # of Python calls): see ``derivative_table``.
        self._derivatives: tuple[th.Tensor, th.Tensor, th.Tensor] | None = None

    @classmethod
    def count_features(cls, action_dim: int, rank: int, interaction_order: int | None = None) -> int:
        """The number of features for ``action_dim`` and ``rank``, in closed form (``n_terms``), unbuilt."""
        return cls.features_per_term * n_terms(action_dim, rank, interaction_order)

    def derivative_table(self) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        The derivative map (``_derivative_terms``) as three aligned tensors on the basis's device: dimension ``k`` and
        target feature ``g`` as one column index ``k * F + g`` of a ``[d * F]`` row, source feature ``f``, weight ``w``
        (an integer, exact in float32, times ``derivative_factor`` in the coefficients' dtype). Built once.
        """
        if self._derivatives is None:
            terms = self._derivative_terms()
            if terms is None:
                raise NotImplementedError(
                    f"{type(self).__name__} does not define _derivative_terms, which gradient refinement needs "
                    "(action_optimizer='gradient'); CEM and the uniform choice work without it"
                )
            n_features = self.n_features
            columns = th.tensor([k * n_features + g for k, _, g, _ in terms], dtype=th.long)
            sources = th.tensor([f for _, f, _, _ in terms], dtype=th.long)
            weights = th.tensor([w for *_, w in terms], dtype=th.float32)
            self._derivatives = (columns, sources, weights)
        columns, sources, weights = self._derivatives
        if columns.device != self.scale.device:  # the module has moved since
            device = self.scale.device
            self._derivatives = (columns.to(device), sources.to(device), weights.to(device))
        return self._derivatives

    @property
    def n_terms(self) -> int:
        """Number of frequency vectors, ``C(rank + d, d)`` (fewer with an ``interaction_order``)."""
        return int(self.multi_indices.shape[0])

    @property
    def n_features(self) -> int:
        """Length of the feature vector (number of coefficients the network outputs per critic)."""
        return int(self.scale.shape[0])

    def feature_dimensions(self) -> th.Tensor:
        """``[n_features, d]``, bool: the action dimensions each feature depends on (none for the constant's)."""
        return self._expand_scale(self.multi_indices != 0)

    def _expand_scale(self, scale: th.Tensor) -> th.Tensor:
        """Per-feature scaling from the per-term scaling (identity unless a term has several features)."""
        return scale

    def _check_actions(self, actions: th.Tensor) -> None:
        if actions.shape[-1:] != (self.action_dim,):
            raise ValueError(
                f"{type(self).__name__} expects actions with last dimension {self.action_dim}, "
                f"got shape {tuple(actions.shape)}"
            )

    def forward(self, actions: th.Tensor) -> th.Tensor:
        """
        :param actions: ``[..., action_dim]`` in ``[-1, 1]``
        :return: features ``[..., n_features]`` (same dtype as the basis buffers: float32)
        """
        self._check_actions(actions)
        return self._unscaled_features(actions.to(self.scale.dtype)) * self.scale

    def value_and_gradient(self, coefficients: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        ``Q(s, a) = coefficients(s) . features(a)`` and its gradient with respect to the action, in closed form (no
        autograd, no pass through the network), for ``M`` actions per state: what an action optimizer climbs.

        :param coefficients: ``[B, n_features]``
        :param actions: ``[B, M, action_dim]`` in ``[-1, 1]``
        :return: ``Q`` ``[B, M]`` and ``dQ / da`` ``[B, M, action_dim]``
        """
        self._check_actions(actions)
        if actions.ndim != 3 or coefficients.shape != (actions.shape[0], self.n_features):
            raise ValueError(
                f"value_and_gradient expects coefficients [B, {self.n_features}] and actions [B, M, {self.action_dim}], "
                f"got {tuple(coefficients.shape)} and {tuple(actions.shape)}"
            )
        return self.value_and_gradient_from(self.gradient_coefficients(coefficients), actions)

    def gradient_coefficients(self, coefficients: th.Tensor) -> th.Tensor:
        """
        The coefficients of ``Q`` and of each ``dQ / da_k`` over the unscaled features: every partial derivative of a
        feature is a weighted sum of other features (``_derivative_terms``), so each ``dQ / da_k`` is a Q-functional
        too. Computed once per state, they make every later ``value_and_gradient_from`` one batched GEMM.

        :param coefficients: ``[B, n_features]``
        :return: ``[B, 1 + action_dim, n_features]``: ``Q``'s, then ``dQ / da_k``'s for each ``k``
        """
        columns, sources, integer_weights = self.derivative_table()
        scaled = coefficients * self.scale  # [B, F]: the scaling folded into the coefficients
        batch_size = scaled.shape[0]
        derivatives = scaled.new_zeros(batch_size, self.action_dim * self.n_features)  # [B, d * F]
        weights = integer_weights.to(scaled.dtype) * self.derivative_factor
        derivatives.index_add_(1, columns, scaled[:, sources] * weights)
        return th.cat([scaled.unsqueeze(1), derivatives.view(batch_size, self.action_dim, self.n_features)], dim=1)

    def value_and_gradient_from(self, gradient_coefficients: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        ``value_and_gradient`` from the states' ``gradient_coefficients`` ``[B, 1 + d, F]``: one GEMM per state.

        :param actions: ``[B, M, action_dim]`` in ``[-1, 1]``
        :return: ``Q`` ``[B, M]`` and ``dQ / da`` ``[B, M, action_dim]``
        """
        features = self._unscaled_features(actions.to(gradient_coefficients.dtype))  # [B, M, F], as the coefficients
        both = features @ gradient_coefficients.transpose(1, 2)  # [B, M, 1 + d]
        return both[..., 0], both[..., 1:]

    def _unscaled_features(self, actions: th.Tensor) -> th.Tensor:
        raise NotImplementedError

    def _derivative_terms(self) -> list[tuple[int, int, int, int]] | None:
        """
        The partial derivatives of the unscaled features, as features: ``(k, f, g, w)`` for each term
        ``w * derivative_factor * psi_g`` of ``d psi_f / d a_k`` (every term of every derivative; a feature constant
        in ``a_k`` has none), with ``w`` an integer. ``None`` (the default): not available, and gradient refinement
        raises ``NotImplementedError``.
        """
        return None

    def extra_repr(self) -> str:
        order = "" if self.interaction_order is None else f", interaction_order={self.interaction_order}"
        return (
            f"action_dim={self.action_dim}, rank={self.rank}, scale_power={self.scale_power}{order}, "
            f"n_features={self.n_features}"
        )


class ProductBasis(ActionBasis):
    """
    A basis of products of 1-D functions, ``prod_j p_{c_j}(a_j)`` with ``p_0 = 1`` (polynomial and Legendre).

    A term of total degree ``<= rank`` has at most ``rank`` non-constant factors, so each term is built from those
    factors alone ("slots"; a term with fewer is padded with a constant 1), not from a product over all ``d``
    dimensions: one row gather of ``[n_slots * n_terms, N]`` (``n_slots = min(rank, interaction_order)``) from a
    ``[d * (rank + 1), N]`` table of 1-D values, then a product over the slots, whatever ``d`` is (Humanoid: 3 factors
    per term instead of 17).
    """

    #: the table row of each term's factor in each slot, slot-major: ``[n_slots * n_terms]``
    factor_rows: th.Tensor

    def __init__(self, action_dim: int, rank: int = 3, scale_power: float = 2.0, interaction_order: int | None = None):
        super().__init__(action_dim, rank, scale_power, interaction_order)
        # a term has at most rank non-constant factors, and at most interaction_order
        self.n_slots = min(self.rank, self.interaction_order or self.rank)
        rows = th.zeros(self.n_terms, self.n_slots, dtype=th.long)  # row 0 is p_0(a_0) = 1: the padding
        for term, exponents in enumerate(self.multi_indices.tolist()):
            factors = [(dim, degree) for dim, degree in enumerate(exponents) if degree > 0]
            for slot, (dim, degree) in enumerate(factors):
                rows[term, slot] = dim * (self.rank + 1) + degree  # row of p_degree(a_dim) in the table
        # slot-major, so that one index_select gathers every slot's factors as rank whole blocks of rows
        self.register_buffer("factor_rows", rows.T.reshape(-1), persistent=False)  # [n_slots * n_terms]

    def _one_dimensional(self, actions: th.Tensor) -> th.Tensor:
        """
        ``p_n(a_j)`` for ``n = 0 .. rank``, laid out as the table the factors are gathered from: row
        ``j * (rank + 1) + n`` holds ``p_n(a_j)`` for every action.

        :param actions: ``[d, N]`` (one row per dimension)
        :return: ``[d * (rank + 1), N]``
        """
        raise NotImplementedError

    def _table(self, rows: list[th.Tensor]) -> th.Tensor:
        """``rank + 1`` tensors ``[d, N]`` (degree ``n`` in each) -> ``[d * (rank + 1), N]``"""
        stacked = th.stack(rows, dim=1)  # [d, rank + 1, N]
        return stacked.view(self.action_dim * (self.rank + 1), -1)

    def _unscaled_features(self, actions: th.Tensor) -> th.Tensor:
        leading = actions.shape[:-1]
        table = self._one_dimensional(actions.reshape(-1, self.action_dim).T)
        factors = table.index_select(0, self.factor_rows).view(self.n_slots, self.n_terms, -1)  # whole rows: a fast copy
        product = factors.prod(dim=0)  # [n_terms, N]: few ops, which is what a small batch (acting) pays for
        return product.T.reshape(*leading, self.n_terms)  # a transposed view for 2-D actions: the GEMM takes it as is

    def _derivative_terms(self) -> list[tuple[int, int, int, int]] | None:
        # d/da_k prod_j p_{c_j}(a_j) = p'_{c_k}(a_k) prod_{j != k} p_{c_j}(a_j), and p'_n = sum_m w_{n,m} p_m (m < n):
        # the term with c_k replaced by m, which has a lower total degree and no more non-constant factors, and so is
        # in the basis (with an interaction_order too)
        multi_indices = self.multi_indices.tolist()
        position = {tuple(exponents): term for term, exponents in enumerate(multi_indices)}  # multi-index -> feature
        terms = []
        for term, exponents in enumerate(multi_indices):
            for k, degree in enumerate(exponents):
                for lower, weight in self._one_dimensional_derivative(degree):
                    target = (*exponents[:k], lower, *exponents[k + 1 :])
                    terms.append((k, term, position[target], weight))
        return terms

    def _one_dimensional_derivative(self, degree: int) -> list[tuple[int, int]]:
        """``p'_degree`` as ``sum_m w_m p_m``: the pairs ``(m, w_m)``, with integer weights."""
        raise NotImplementedError


class PolynomialBasis(ProductBasis):
    """
    Polynomial basis (Eq. 4): the monomials ``prod_j a_j^{c_j}`` with ``sum(c) <= rank``.

    :param action_dim: dimension of the action space
    :param rank: maximal total degree
    :param scale_power: each term is divided by ``||c||^scale_power``
    """

    name = "polynomial"

    def _one_dimensional(self, actions: th.Tensor) -> th.Tensor:
        powers = [th.ones_like(actions), actions]
        for _ in range(2, self.rank + 1):
            powers.append(powers[-1] * actions)
        return self._table(powers)

    def _one_dimensional_derivative(self, degree: int) -> list[tuple[int, int]]:
        return [(degree - 1, degree)] if degree > 0 else []  # d/da a^n = n a^(n-1)


class LegendreBasis(ProductBasis):
    """
    Legendre basis (Eq. 5): products ``prod_j P_{c_j}(a_j)`` of the standard Legendre polynomials,
    orthogonal on ``[-1, 1]^d`` and bounded by 1 there (``P_n(1) = 1``), as in the paper's appendix.

    :param action_dim: dimension of the action space
    :param rank: maximal total degree
    :param scale_power: each term is divided by ``||c||^scale_power``
    """

    name = "legendre"

    def _one_dimensional(self, actions: th.Tensor) -> th.Tensor:
        # Bonnet's recursion: (n + 1) P_{n+1}(x) = (2n + 1) x P_n(x) - n P_{n-1}(x)
        legendre = [th.ones_like(actions), actions]
        for n in range(1, self.rank):
            legendre.append(((2 * n + 1) * actions * legendre[n] - n * legendre[n - 1]) / (n + 1))
        return self._table(legendre)

    def _one_dimensional_derivative(self, degree: int) -> list[tuple[int, int]]:
        # P'_n = sum of (2m + 1) P_m over m = n - 1, n - 3, ... >= 0
        return [(lower, 2 * lower + 1) for lower in range(degree - 1, -1, -2)]


class FourierBasis(ActionBasis):
    """
    Fourier basis (Eq. 3): ``cos(pi / L * c . a)`` and ``sin(pi / L * c . a)`` for each frequency vector ``c``,
    with ``L = 2`` the width of the scaled action space ``[-1, 1]``. Features are ordered
    ``[cos terms..., sin terms...]``, so there are ``2 * C(rank + d, d)`` of them (twice the kept terms with an
    ``interaction_order``; the constant
    term's sine is identically 0 and is kept, as in the paper, so the count matches Table 1's text).

    :param action_dim: dimension of the action space
    :param rank: maximal total degree of the frequency vectors
    :param scale_power: each term is divided by ``||c||^scale_power``
    """

    name = "fourier"
    features_per_term = 2
    action_range: float = 2.0
    derivative_factor = math.pi / action_range

    def _expand_scale(self, scale: th.Tensor) -> th.Tensor:
        return th.cat([scale, scale])

    def _frequencies(self, dtype: th.dtype) -> th.Tensor:
        """``pi / L * c`` for each multi-index, ``[n_terms, d]``."""
        return (math.pi / self.action_range) * self.multi_indices.to(dtype)

    def _unscaled_features(self, actions: th.Tensor) -> th.Tensor:
        phases = actions @ self._frequencies(actions.dtype).T  # [..., n_terms]
        return th.cat([th.cos(phases), th.sin(phases)], dim=-1)

    def _derivative_terms(self) -> list[tuple[int, int, int, int]] | None:
        # d cos(w . a) / da_k = -w_k sin(w . a) and d sin(w . a) / da_k = w_k cos(w . a), with w = pi / L * c: the
        # integer weights are -c_k and c_k, times derivative_factor = pi / L
        n_terms, terms = self.n_terms, []
        for term, exponents in enumerate(self.multi_indices.tolist()):
            for k, exponent in enumerate(exponents):
                if exponent:
                    terms += [(k, term, n_terms + term, -exponent), (k, n_terms + term, term, exponent)]
        return terms


# --- Eqs. 3-5: Q is the dot product of coefficients and basis features, in three layouts -------------------


def evaluate_shared(coefficients: th.Tensor, features: th.Tensor) -> th.Tensor:
    """
    Q for one candidate set shared by the whole batch: a single GEMM.

    :param coefficients: ``[..., B, F]``
    :param features: ``[K, F]``
    :return: ``[..., B, K]``
    """
    return coefficients @ features.T


def evaluate_paired(coefficients: th.Tensor, features: th.Tensor) -> th.Tensor:
    """
    Q for one action per state.

    :param coefficients: ``[..., B, F]``
    :param features: ``[B, F]``
    :return: ``[..., B]``
    """
    return (coefficients * features).sum(dim=-1)


def evaluate_per_state(coefficients: th.Tensor, features: th.Tensor) -> th.Tensor:
    """
    Q for a separate candidate set per state (a batched matrix-vector product).

    :param coefficients: ``[..., B, F]``
    :param features: ``[B, K, F]``
    :return: ``[..., B, K]``
    """
    return (features @ coefficients.unsqueeze(-1)).squeeze(-1)


BASES: dict[str, type[ActionBasis]] = {basis.name: basis for basis in (LegendreBasis, PolynomialBasis, FourierBasis)}


def basis_class(basis: str) -> type[ActionBasis]:
    """The class of a named basis; a ``ValueError`` listing the names otherwise."""
    if not isinstance(basis, str) or basis.lower() not in BASES:
        raise ValueError(f"Unknown basis {basis!r}: use one of {sorted(BASES)} or an ActionBasis instance")
    return BASES[basis.lower()]


def count_features(basis: str | ActionBasis, action_dim: int, rank: int, interaction_order: int | None = None) -> int:
    """
    The number of features of a basis, before it is built: in closed form for a name, its own for an instance.

    :param basis: a basis name or an ``ActionBasis`` instance
    :param action_dim: dimension of the action space
    :param rank: maximal total degree (for a named basis)
    :param interaction_order: at most this many action dimensions per term (for a named basis; ``None``: all)
    """
    if isinstance(basis, ActionBasis):
        return basis.n_features
    order = check_interaction_order(interaction_order)
    return basis_class(basis).count_features(action_dim, check_positive_int("rank", rank), order)


def make_basis(
    basis: str | ActionBasis,
    action_dim: int,
    rank: int = 3,
    scale_power: float = 2.0,
    interaction_order: int | None = None,
) -> ActionBasis:
    """
    Build a basis from its name, or check a given instance against the action space.

    :param basis: ``"legendre"``, ``"polynomial"``, ``"fourier"``, or an ``ActionBasis`` instance
        (then ``rank`` and ``scale_power`` come from the instance)
    :param action_dim: dimension of the action space
    :param rank: maximal total degree (for a named basis)
    :param scale_power: coefficient scaling exponent (for a named basis)
    :param interaction_order: at most this many action dimensions per term (for a named basis; ``None``: all)
    :return: the basis
    """
    if isinstance(basis, ActionBasis):
        if basis.action_dim != action_dim:
            raise ValueError(f"The basis was built for action_dim={basis.action_dim} but the action space has {action_dim}")
        return basis
    return basis_class(basis)(action_dim, rank, scale_power, interaction_order)
