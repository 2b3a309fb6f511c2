import math

import numpy as np
import pytest
import torch as th

from sb3_qfunctional import FourierBasis, LegendreBasis, PolynomialBasis
from sb3_qfunctional.common.bases import BASES, make_basis, total_degree_multi_indices

ALL_BASES = [LegendreBasis, PolynomialBasis, FourierBasis]


def numpy_terms(action_dim: int, rank: int) -> np.ndarray:
    """Multi-indices by brute force over {0..rank}^d, independent of the package's enumeration."""
    grid = np.array(np.meshgrid(*[np.arange(rank + 1)] * action_dim, indexing="ij")).reshape(action_dim, -1).T
    return grid[grid.sum(axis=1) <= rank]


def numpy_scale(terms: np.ndarray, power: float = 2.0) -> np.ndarray:
    norms = np.linalg.norm(terms, axis=1)
    norms[norms == 0] = 1.0
    return 1.0 / norms**power


def as_key(terms):
    return [tuple(int(x) for x in t) for t in terms]


@pytest.mark.parametrize("action_dim,rank", [(1, 1), (1, 3), (2, 2), (3, 3), (4, 3), (6, 3), (8, 3), (17, 3), (3, 4)])
def test_term_count_is_binomial_and_fourier_doubles_it(action_dim, rank):
    n_terms = math.comb(rank + action_dim, action_dim)
    assert LegendreBasis(action_dim, rank).n_features == n_terms
    assert PolynomialBasis(action_dim, rank).n_features == n_terms
    assert FourierBasis(action_dim, rank).n_features == 2 * n_terms
    indices = total_degree_multi_indices(action_dim, rank)
    assert len(set(indices)) == n_terms and all(sum(c) <= rank and min(c) >= 0 for c in indices)
    if (rank + 1) ** action_dim <= 10**6:  # brute force where it is affordable
        assert sorted(indices) == sorted(as_key(numpy_terms(action_dim, rank)))


def test_multi_indices_follow_the_papers_order_for_rank_two_in_two_dimensions():
    assert total_degree_multi_indices(2, 2) == [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)]


def test_reference_table_sizes_at_rank_three():
    sizes = {d: LegendreBasis(d, 3).n_features for d in (1, 2, 3, 4, 6, 8, 17)}
    assert sizes == {1: 4, 2: 10, 3: 20, 4: 35, 6: 84, 8: 165, 17: 1140}


@pytest.fixture
def actions():
    rng = np.random.default_rng(0)
    return rng.uniform(-1, 1, size=(64, 3))


def test_polynomial_values_match_numpy(actions):
    basis = PolynomialBasis(3, 3)
    terms = np.array(total_degree_multi_indices(3, 3))
    expected = np.prod(actions[:, None, :] ** terms[None], axis=-1) * numpy_scale(terms)
    np.testing.assert_allclose(basis(th.as_tensor(actions)).numpy(), expected, rtol=1e-5, atol=1e-6)


def test_legendre_values_match_numpy(actions):
    basis = LegendreBasis(3, 3)
    terms = np.array(total_degree_multi_indices(3, 3))
    legendre = np.polynomial.legendre
    one_d = np.stack([legendre.legval(actions, np.eye(4)[n]) for n in range(4)], axis=-1)  # [N, d, 4]
    expected = np.ones((len(actions), len(terms)))
    for j in range(3):
        expected *= one_d[:, j, terms[:, j]]
    np.testing.assert_allclose(basis(th.as_tensor(actions)).numpy(), expected * numpy_scale(terms), rtol=1e-5, atol=1e-6)


def test_legendre_first_polynomials_are_the_papers():
    x = th.linspace(-1, 1, 11, dtype=th.float64).unsqueeze(-1)
    features = LegendreBasis(1, 3, scale_power=0.0)(x)
    expected = th.cat([th.ones_like(x), x, 1.5 * x**2 - 0.5, 2.5 * x**3 - 1.5 * x], dim=1)
    th.testing.assert_close(features, expected.float())
    assert features.abs().max() <= 1.0 + 1e-6  # bounded by 1 on [-1, 1]


def test_legendre_features_are_orthogonal_on_the_cube():
    # Gauss-Legendre quadrature of degree 8 is exact for the products (degree <= 6 per dimension).
    nodes, weights = np.polynomial.legendre.leggauss(8)
    grid = np.array(np.meshgrid(nodes, nodes, indexing="ij")).reshape(2, -1).T
    grid_weights = np.outer(weights, weights).reshape(-1)
    features = LegendreBasis(2, 3, scale_power=0.0)(th.as_tensor(grid)).double().numpy()
    gram = features.T @ (features * grid_weights[:, None])
    off_diagonal = gram - np.diag(np.diag(gram))
    assert np.abs(off_diagonal).max() < 1e-5
    terms = np.array(total_degree_multi_indices(2, 3))
    # <P_m, P_m> = 2 / (2m + 1) in each dimension
    expected_norms = np.prod(2.0 / (2 * terms + 1), axis=1)
    np.testing.assert_allclose(np.diag(gram), expected_norms, rtol=1e-5)


def test_fourier_values_match_numpy(actions):
    basis = FourierBasis(3, 2)
    terms = np.array(total_degree_multi_indices(3, 2))
    phases = np.pi / 2 * actions @ terms.T
    scale = numpy_scale(terms)
    expected = np.concatenate([np.cos(phases) * scale, np.sin(phases) * scale], axis=1)
    np.testing.assert_allclose(basis(th.as_tensor(actions)).numpy(), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("basis_class", ALL_BASES)
def test_scaling_divides_each_term_by_its_norm_squared(basis_class):
    a = th.rand(10, 2) * 2 - 1
    scaled, unscaled = basis_class(2, 3)(a), basis_class(2, 3, scale_power=0.0)(a)
    terms = np.array(total_degree_multi_indices(2, 3))
    scale = numpy_scale(terms)
    if basis_class is FourierBasis:
        scale = np.concatenate([scale, scale])
    th.testing.assert_close(scaled, unscaled * th.as_tensor(scale, dtype=th.float32))
    cubed = basis_class(2, 3, scale_power=3.0)(a)
    th.testing.assert_close(cubed, unscaled * th.as_tensor(scale**1.5, dtype=th.float32))


@pytest.mark.parametrize("basis_class", ALL_BASES)
def test_features_keep_leading_dimensions_and_hold_no_state(basis_class):
    basis = basis_class(3, 3)
    assert basis(th.zeros(4, 5, 3)).shape == (4, 5, basis.n_features)
    assert basis(th.zeros(3)).shape == (basis.n_features,)
    assert basis.state_dict() == {}  # derived from (action_dim, rank), never saved


@pytest.mark.parametrize("basis_class", ALL_BASES)
def test_wrong_action_dimension_is_a_clear_error(basis_class):
    with pytest.raises(ValueError, match="last dimension 3"):
        basis_class(3, 2)(th.zeros(5, 2))


@pytest.mark.parametrize("rank", [0, -1, 1.5, True])
def test_rank_must_be_a_positive_integer(rank):
    with pytest.raises(ValueError, match="rank"):
        LegendreBasis(2, rank)


def test_action_dim_must_be_a_positive_integer():
    for bad in (0, True, 2.0):
        with pytest.raises(ValueError, match="action_dim"):
            LegendreBasis(bad, 2)


def test_negative_scale_power_is_rejected():
    with pytest.raises(ValueError, match="scale_power"):
        FourierBasis(2, 2, scale_power=-1.0)


def test_unknown_basis_name_lists_the_valid_ones():
    with pytest.raises(ValueError, match=r"fourier.*legendre.*polynomial"):
        make_basis("chebyshev", 2)


def test_make_basis_checks_an_instance_against_the_action_space():
    basis = PolynomialBasis(2, 2)
    assert make_basis(basis, 2) is basis
    with pytest.raises(ValueError, match="action_dim=2"):
        make_basis(basis, 3)


@pytest.mark.parametrize("basis_class", [LegendreBasis, PolynomialBasis])
@pytest.mark.parametrize(("action_dim", "rank"), [(1, 1), (1, 4), (4, 3), (6, 2), (17, 3)])
def test_product_features_from_the_non_constant_factors_match_the_product_over_all_dimensions(basis_class, action_dim, rank):
    basis = basis_class(action_dim, rank)
    actions = th.rand(6, 5, action_dim, dtype=th.float64) * 2 - 1
    one_dimensional = {  # p_n(a) for n = 0 .. rank, straight from the definitions
        LegendreBasis: lambda a, n: th.special.legendre_polynomial_p(a, n),
        PolynomialBasis: lambda a, n: a**n,
    }[basis_class]
    expected = th.ones(6, 5, basis.n_terms, dtype=th.float64)
    for term, exponents in enumerate(basis.multi_indices.tolist()):
        for dim, degree in enumerate(exponents):
            expected[..., term] *= one_dimensional(actions[..., dim], degree)
    th.testing.assert_close(basis(actions), (expected * basis.scale.double()).float())


def test_the_feature_count_in_closed_form_is_the_built_bases_own():
    for name, basis_class in BASES.items():
        for action_dim, rank in [(1, 1), (3, 2), (6, 3), (17, 3)]:
            assert basis_class.count_features(action_dim, rank) == basis_class(action_dim, rank).n_features, name


def test_the_derivative_table_is_built_only_when_gradient_refinement_asks_for_it():
    basis = LegendreBasis(3, 3)
    assert basis._derivatives is None  # not built with the basis
    basis.value_and_gradient(th.zeros(2, basis.n_features), th.zeros(2, 4, 3))
    assert basis._derivatives is not None


@pytest.mark.parametrize("name", sorted(BASES))
def test_feature_dimensions_name_the_coordinates_each_feature_changes_with(name):
    basis = BASES[name](3, 3)
    dimensions = basis.feature_dimensions()
    assert dimensions.shape == (basis.n_features, 3) and dimensions.dtype == th.bool
    generator = th.Generator().manual_seed(0)
    actions = th.rand(64, 3, generator=generator) * 2 - 1
    for dim in range(3):  # moving one coordinate changes exactly the features that name it
        moved = actions.clone()
        moved[:, dim] = th.rand(64, generator=generator) * 2 - 1
        changes = (basis(moved) - basis(actions)).abs().amax(dim=0) > 1e-6
        assert th.equal(changes & ~dimensions[:, dim], th.zeros_like(changes))  # never a feature that does not name it
        assert changes[dimensions[:, dim]].float().mean() > 0.5  # and (all but a sine of 0) the ones that do
