"""
Bases over the action space (paper Eqs. 3-5 and the appendix "Basis Representations").

Each basis maps actions in ``[-1, 1]^d`` (SB3's scaled action space) to a feature vector.
A Q-functional is the dot product of these features with state-dependent coefficients,
so evaluating many actions is one matrix product.

All three bases enumerate the same frequency vectors: every multi-index ``c`` in ``N^d`` of
total degree ``sum(c) <= rank`` (``C(rank + d, d)`` of them). Each feature is divided by
``||c||^p`` (``p = scale_power``, 2 by default; the constant term, whose norm is 0, is divided
by 1), as in the authors' code, so high-order terms start small.
"""

import itertools
import math

import torch as th
from torch import nn

from sb3_qfunctional.common.validation import check_finite_number, check_positive_int


def total_degree_multi_indices(action_dim: int, rank: int) -> list[tuple[int, ...]]:
    """
    All multi-indices of total degree at most ``rank``, ordered by degree, then lexicographically
    (highest power in the first dimension first), e.g. for d=2, rank=2:
    ``(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)`` as in the paper's appendix.

    :param action_dim: dimension ``d`` of the action space
    :param rank: maximal total degree
    :return: the ``C(rank + d, d)`` multi-indices
    """
    indices = []
    for degree in range(rank + 1):
        for combo in itertools.combinations_with_replacement(range(action_dim), degree):
            exponents = [0] * action_dim
            for dim in combo:
                exponents[dim] += 1
            indices.append(tuple(exponents))
    return indices


# Above this many gathered values, features are built one dimension at a time (see _product_over_dimensions).
_SINGLE_GATHER_LIMIT = 2**22


class ActionBasis(nn.Module):
    """
    Base class of the action bases: maps actions ``[..., d]`` in ``[-1, 1]`` to features ``[..., n_features]``.

    The multi-indices and the scaling are non-persistent buffers: they follow the module's
    device but are never written to a state dict (they are derived from ``action_dim`` and ``rank``).

    :param action_dim: dimension of the action space (``d >= 1``)
    :param rank: maximal total degree of the terms (``>= 1``)
    :param scale_power: each term is divided by ``||c||^scale_power`` (0 turns scaling off)
    """

    name: str = ""
    multi_indices: th.Tensor
    flat_indices: th.Tensor
    scale: th.Tensor

    def __init__(self, action_dim: int, rank: int = 3, scale_power: float = 2.0):
        super().__init__()
        self.action_dim = check_positive_int("action_dim", action_dim)
        self.rank = check_positive_int("rank", rank)
        self.scale_power = check_finite_number("scale_power", scale_power, minimum=0.0)
        indices = th.tensor(total_degree_multi_indices(self.action_dim, self.rank), dtype=th.long)  # [n_terms, d]
        norms = indices.double().norm(dim=1)
        norms[norms == 0] = 1.0  # the constant term is divided by 1
        scale = (1.0 / norms**self.scale_power).float()  # [n_terms]
        self.register_buffer("multi_indices", indices, persistent=False)
        # Position of (dimension j, degree c_j) in the flattened [d * (rank + 1)] table of 1-D values.
        flat_indices = (th.arange(self.action_dim) * (self.rank + 1) + indices).reshape(-1)  # [n_terms * d]
        self.register_buffer("flat_indices", flat_indices, persistent=False)
        self.register_buffer("scale", self._expand_scale(scale), persistent=False)

    @property
    def n_terms(self) -> int:
        """Number of frequency vectors, ``C(rank + d, d)``."""
        return int(self.multi_indices.shape[0])

    @property
    def n_features(self) -> int:
        """Length of the feature vector (number of coefficients the network outputs per critic)."""
        return int(self.scale.shape[0])

    def _expand_scale(self, scale: th.Tensor) -> th.Tensor:
        """Per-feature scaling from the per-term scaling (identity unless a term has several features)."""
        return scale

    def _unscaled_features(self, actions: th.Tensor) -> th.Tensor:
        raise NotImplementedError

    def forward(self, actions: th.Tensor) -> th.Tensor:
        """
        :param actions: ``[..., action_dim]`` in ``[-1, 1]``
        :return: features ``[..., n_features]`` (same dtype as the basis buffers: float32)
        """
        if actions.shape[-1:] != (self.action_dim,):
            raise ValueError(
                f"{type(self).__name__} expects actions with last dimension {self.action_dim}, "
                f"got shape {tuple(actions.shape)}"
            )
        return self._unscaled_features(actions.to(self.scale.dtype)) * self.scale

    def _product_over_dimensions(self, values: th.Tensor) -> th.Tensor:
        """
        Tensor-product features from 1-D values.

        :param values: ``[..., d, rank + 1]``: ``values[..., j, n]`` is the degree-``n`` 1-D function of ``a_j``
        :return: ``[..., n_terms]``: ``prod_j values[..., j, c_j]`` for each multi-index ``c``
        """
        leading = values.shape[:-2]
        if values[..., 0, 0].numel() * self.n_terms * self.action_dim <= _SINGLE_GATHER_LIMIT:
            # Small inputs (a training batch): one gather of [..., n_terms, d] and a product, the fastest way.
            table = values.reshape(*leading, self.action_dim * (self.rank + 1))
            gathered = table.index_select(-1, self.flat_indices).view(*leading, self.n_terms, self.action_dim)
            return gathered.prod(dim=-1)
        # Large inputs: one gather per dimension keeps memory at [..., n_terms] even for Humanoid (1140 terms, d=17).
        features = values[..., 0, self.multi_indices[:, 0]]
        for dim in range(1, self.action_dim):
            features = features * values[..., dim, self.multi_indices[:, dim]]
        return features

    def extra_repr(self) -> str:
        return f"action_dim={self.action_dim}, rank={self.rank}, scale_power={self.scale_power}, n_features={self.n_features}"


class PolynomialBasis(ActionBasis):
    """
    Polynomial basis (Eq. 4): the monomials ``prod_j a_j^{c_j}`` with ``sum(c) <= rank``.

    :param action_dim: dimension of the action space
    :param rank: maximal total degree
    :param scale_power: each term is divided by ``||c||^scale_power``
    """

    name = "polynomial"

    def _unscaled_features(self, actions: th.Tensor) -> th.Tensor:
        powers = [th.ones_like(actions), actions]
        for _ in range(2, self.rank + 1):
            powers.append(powers[-1] * actions)
        return self._product_over_dimensions(th.stack(powers, dim=-1))  # [..., d, rank + 1] -> [..., n_terms]


class LegendreBasis(ActionBasis):
    """
    Legendre basis (Eq. 5): products ``prod_j P_{c_j}(a_j)`` of the standard Legendre polynomials,
    orthogonal on ``[-1, 1]^d`` and bounded by 1 there (``P_n(1) = 1``), as in the paper's appendix.

    :param action_dim: dimension of the action space
    :param rank: maximal total degree
    :param scale_power: each term is divided by ``||c||^scale_power``
    """

    name = "legendre"

    def _unscaled_features(self, actions: th.Tensor) -> th.Tensor:
        # Bonnet's recursion: (n + 1) P_{n+1}(x) = (2n + 1) x P_n(x) - n P_{n-1}(x)
        legendre = [th.ones_like(actions), actions]
        for n in range(1, self.rank):
            legendre.append(((2 * n + 1) * actions * legendre[n] - n * legendre[n - 1]) / (n + 1))
        return self._product_over_dimensions(th.stack(legendre, dim=-1))


class FourierBasis(ActionBasis):
    """
    Fourier basis (Eq. 3): ``cos(pi / L * c . a)`` and ``sin(pi / L * c . a)`` for each frequency vector ``c``,
    with ``L = 2`` the width of the scaled action space ``[-1, 1]``. Features are ordered
    ``[cos terms..., sin terms...]``, so there are ``2 * C(rank + d, d)`` of them (the constant
    term's sine is identically 0 and is kept, as in the paper, so the count matches Table 1's text).

    :param action_dim: dimension of the action space
    :param rank: maximal total degree of the frequency vectors
    :param scale_power: each term is divided by ``||c||^scale_power``
    """

    name = "fourier"
    action_range: float = 2.0

    def _expand_scale(self, scale: th.Tensor) -> th.Tensor:
        return th.cat([scale, scale])

    def _unscaled_features(self, actions: th.Tensor) -> th.Tensor:
        phases = (math.pi / self.action_range) * (actions @ self.multi_indices.to(actions.dtype).T)  # [..., n_terms]
        return th.cat([th.cos(phases), th.sin(phases)], dim=-1)


BASES: dict[str, type[ActionBasis]] = {basis.name: basis for basis in (LegendreBasis, PolynomialBasis, FourierBasis)}


def make_basis(basis: str | ActionBasis, action_dim: int, rank: int = 3, scale_power: float = 2.0) -> ActionBasis:
    """
    Build a basis from its name, or check a given instance against the action space.

    :param basis: ``"legendre"``, ``"polynomial"``, ``"fourier"``, or an ``ActionBasis`` instance
        (then ``rank`` and ``scale_power`` come from the instance)
    :param action_dim: dimension of the action space
    :param rank: maximal total degree (for a named basis)
    :param scale_power: coefficient scaling exponent (for a named basis)
    :return: the basis
    """
    if isinstance(basis, ActionBasis):
        if basis.action_dim != action_dim:
            raise ValueError(f"The basis was built for action_dim={basis.action_dim} but the action space has {action_dim}")
        return basis
    if not isinstance(basis, str) or basis.lower() not in BASES:
        raise ValueError(f"Unknown basis {basis!r}: use one of {sorted(BASES)} or an ActionBasis instance")
    return BASES[basis.lower()](action_dim, rank, scale_power)
