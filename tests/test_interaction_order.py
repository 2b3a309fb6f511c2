"""Bases of bounded interaction order: only the terms that couple at most ``interaction_order`` action dimensions."""

import math

import numpy as np
import pytest
import torch as th

from sb3_qfunctional import FourierBasis, LegendreBasis, PolynomialBasis, QFunctional, QFunctionalTD3
from sb3_qfunctional.common.bases import BASES, count_features, n_terms
from tests.envs import QuadraticBandit

ALL_BASES = [LegendreBasis, PolynomialBasis, FourierBasis]
FAST = dict(learning_starts=20, batch_size=16, buffer_size=500, n_action_samples=64, n_bootstrap_samples=64, seed=0)


def brute_force_terms(action_dim: int, rank: int, order: int) -> set[tuple[int, ...]]:
    """Multi-indices over {0..rank}^d of total degree <= rank with at most ``order`` non-zero entries."""
    grid = np.array(np.meshgrid(*[np.arange(rank + 1)] * action_dim, indexing="ij")).reshape(action_dim, -1).T
    kept = grid[(grid.sum(axis=1) <= rank) & ((grid > 0).sum(axis=1) <= order)]
    return {tuple(int(x) for x in row) for row in kept}


@pytest.mark.parametrize(
    ("action_dim", "rank", "order", "expected"),
    [
        (17, 3, 2, 460),  # 1 + 3 * 17 + 3 * C(17, 2): Humanoid's, against C(20, 3) = 1140 for the whole basis
        (17, 3, 1, 52),  # additive: 1 + 3 * 17
        (17, 3, 3, 1140),  # an order of rank or more keeps every term
        (17, 3, 5, 1140),
        (6, 3, 2, 1 + 3 * 6 + 3 * 15),
        (8, 4, 2, 1 + 4 * 8 + 6 * 28),
        (3, 1, 1, 4),
    ],
)
def test_the_term_counts_of_a_bounded_interaction_order(action_dim, rank, order, expected):
    assert n_terms(action_dim, rank, order) == expected
    for name, basis_class in BASES.items():
        basis = basis_class(action_dim, rank, interaction_order=order)
        assert basis.n_terms == expected, name
        assert basis.n_features == basis_class.features_per_term * expected == count_features(name, action_dim, rank, order)


@pytest.mark.parametrize(("action_dim", "rank", "order"), [(1, 3, 1), (4, 3, 1), (4, 3, 2), (5, 4, 2), (3, 4, 3)])
def test_the_terms_are_those_of_the_whole_basis_with_at_most_order_dimensions(action_dim, rank, order):
    basis = LegendreBasis(action_dim, rank, interaction_order=order)
    terms = [tuple(row) for row in basis.multi_indices.tolist()]
    assert len(set(terms)) == len(terms) and set(terms) == brute_force_terms(action_dim, rank, order)
    whole = [tuple(row) for row in LegendreBasis(action_dim, rank).multi_indices.tolist()]
    assert terms == [term for term in whole if sum(x > 0 for x in term) <= order]  # the same order (by degree)


@pytest.mark.parametrize("basis_class", ALL_BASES)
@pytest.mark.parametrize(("action_dim", "order"), [(5, 1), (5, 2), (17, 2)])
def test_the_features_are_the_whole_basis_columns_of_the_kept_terms(basis_class, action_dim, order):
    bounded, whole = basis_class(action_dim, 3, interaction_order=order), basis_class(action_dim, 3)
    position = {tuple(row): index for index, row in enumerate(whole.multi_indices.tolist())}
    kept = [position[tuple(row)] for row in bounded.multi_indices.tolist()]
    if basis_class is FourierBasis:  # [cos terms..., sin terms...]
        kept = kept + [whole.n_terms + index for index in kept]
    actions = th.rand(7, 9, action_dim) * 2 - 1
    th.testing.assert_close(bounded(actions), whole(actions)[..., kept])
    th.testing.assert_close(bounded.scale, whole.scale[kept])


@pytest.mark.parametrize("basis_class", ALL_BASES)
def test_the_closed_form_gradient_of_a_bounded_basis_is_autograds(basis_class):
    basis = basis_class(6, 3, interaction_order=2)
    coefficients = th.randn(4, basis.n_features, dtype=th.float64)
    actions = (th.rand(4, 5, 6, dtype=th.float64) * 2 - 1).requires_grad_(True)
    q_values, gradient = basis.value_and_gradient(coefficients, actions.detach())
    expected = (basis(actions).double() * coefficients.unsqueeze(1)).sum(-1)
    (autograd,) = th.autograd.grad(expected.sum(), actions)
    th.testing.assert_close(q_values, expected.detach(), rtol=1e-5, atol=1e-5)
    th.testing.assert_close(gradient, autograd, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("order", [0, -1, 1.5, "2", True])
def test_the_interaction_order_must_be_a_positive_whole_number_or_none(order):
    with pytest.raises(ValueError, match="interaction_order must be"):
        LegendreBasis(3, 3, interaction_order=order)
    with pytest.raises(ValueError, match="interaction_order must be"):
        QFunctionalTD3("QFPolicy", QuadraticBandit(), policy_kwargs=dict(interaction_order=order), **FAST)


def test_an_interaction_order_with_a_basis_instance_is_a_clear_error():
    with pytest.raises(ValueError, match="interaction_order only applies to a basis given by name"):
        QFunctionalTD3(
            "QFPolicy", QuadraticBandit(), policy_kwargs=dict(basis=LegendreBasis(3, 2), interaction_order=2), **FAST
        )


@pytest.mark.parametrize("algo", [QFunctional, QFunctionalTD3])
def test_a_policy_with_a_bounded_basis_trains_acts_by_gradient_and_survives_save_load(algo, tmp_path):
    env = QuadraticBandit(action_dim=17)
    policy_kwargs = dict(interaction_order=2, bank_size=2000)
    model = algo("QFPolicy", env, policy_kwargs=policy_kwargs, action_optimizer="gradient", **FAST)
    assert model.policy.basis.n_features == 460 and model.policy.q_net(th.zeros(1, 3)).shape[-1] == 460
    model.learn(60)
    obs = np.random.default_rng(0).uniform(-1, 1, (4, 3)).astype(np.float32)
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model", env=model.get_env())
    assert loaded.policy.interaction_order == 2 and loaded.policy.basis.n_features == 460
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, rtol=1e-5, atol=1e-5)
    loaded.learn(10, reset_num_timesteps=False)


def test_the_bank_is_sized_from_the_bounded_count():
    # rank 4 in 17 dimensions: C(21, 4) = 5985 features for the whole basis, 1 + 4 * 17 + 6 * 136 = 885 at order 2
    env = QuadraticBandit(action_dim=17)
    whole = QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(rank=4, bank_memory_mb=8), **FAST)
    bounded = QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(rank=4, bank_memory_mb=8, interaction_order=2), **FAST)
    assert whole.policy.basis.n_features == math.comb(21, 4) and bounded.policy.basis.n_features == 885
    assert whole.policy.bank is not None and bounded.policy.bank is not None
    assert bounded.policy.bank.size > 5 * whole.policy.bank.size  # the same memory holds more actions


def test_a_basis_too_large_for_the_bank_names_the_interaction_order_that_fits():
    env = QuadraticBandit(action_dim=17)
    # rank 8: C(25, 8) = 1081575 features, far beyond the bank's 256 MiB; the largest order that fits is 3, with
    # 1 + 8 * 17 + 28 * 136 + 56 * 680 = 42025 features
    with pytest.raises(ValueError, match=r"1081575 features per action.*interaction_order=3 \(42025 features"):
        QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(rank=8))
    model = QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(rank=8, interaction_order=2, bank_size=2000), **FAST)
    assert model.policy.basis.n_features == 3945
    with pytest.raises(ValueError, match=r"interaction_order=1 \(137 features"):  # order 2 does not fit in 1 MiB
        QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(rank=8, interaction_order=2, bank_memory_mb=1))


def test_the_fewer_terms_hint_comes_only_where_the_basis_size_is_the_cause():
    env = QuadraticBandit(action_dim=6)  # rank 3: 84 features, 360 bytes per bank entry

    def message(**policy_kwargs: object) -> str:
        with pytest.raises(ValueError) as error:
            QFunctionalTD3("QFPolicy", env, policy_kwargs=policy_kwargs)
        return str(error.value)

    assert "fewer terms" not in message(bank_size=10)  # smaller than the samples drawn: no order fixes that
    assert "fewer terms" not in message(bank_size=-1)
    assert "fewer terms" not in message(bank_memory_mb=-1.0)
    # 10**8 entries fit at no order (even an order-1 basis needs 100 bytes an entry): no hint that would fail again
    assert "fewer terms" not in message(bank_size=10**8)
    # 3 MiB: 8738 whole-basis entries, so 20000 do not fit; order 1 (19 features, 100 bytes) holds 31457 of them
    assert "interaction_order=1 (19 features" in message(bank_size=20_000, bank_memory_mb=3)
    model = QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(bank_size=20_000, bank_memory_mb=3, interaction_order=1))
    assert model.policy.bank is not None and model.policy.bank.size == 20_000
