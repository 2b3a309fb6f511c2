"""Bases of bounded interaction order: only the terms that couple at most ``interaction_order`` action dimensions."""

import math

import numpy as np
import pytest
import torch as th

from sb3_qfunctional import FourierBasis, LegendreBasis, PolynomialBasis, QFunctional, QFunctionalTD3
from sb3_qfunctional.common.bases import AUTO_MAX_TERMS, BASES, count_features, n_terms, resolve_interaction_order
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


@pytest.mark.parametrize("order", [0, -1, 1.5, "2", "automatic", True])
def test_the_interaction_order_must_be_a_positive_whole_number_or_none(order):
    if order != "automatic":
        with pytest.raises(ValueError, match="interaction_order must be"):
            LegendreBasis(3, 3, interaction_order=order)  # (a basis instance takes no "auto")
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
    whole = QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(rank=4, bank_memory_mb=8, interaction_order=None), **FAST)
    bounded = QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(rank=4, bank_memory_mb=8, interaction_order=2), **FAST)
    assert whole.policy.basis.n_features == math.comb(21, 4) and bounded.policy.basis.n_features == 885
    assert whole.policy.bank is not None and bounded.policy.bank is not None
    assert bounded.policy.bank.size > 5 * whole.policy.bank.size  # the same memory holds more actions


def test_a_basis_too_large_for_the_bank_names_the_interaction_order_that_fits():
    env = QuadraticBandit(action_dim=17)
    # rank 8: C(25, 8) = 1081575 features, far beyond the bank's 256 MiB; the largest order that fits is 3, with
    # 1 + 8 * 17 + 28 * 136 + 56 * 680 = 42025 features
    with pytest.raises(ValueError, match=r"1081575 features per action.*interaction_order=3 \(42025 features"):
        QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(rank=8, interaction_order=None))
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


@pytest.mark.parametrize(
    ("action_dim", "rank", "expected_order", "expected_terms"),
    [
        (1, 3, None, 4),
        (6, 3, None, 84),  # HalfCheetah, Walker2d: the paper's whole basis
        (8, 3, None, 165),  # Ant
        (8, 4, None, 495),  # up to 9 dimensions the rank asked for is kept whole, however many terms it has
        (9, 3, None, 220),
        (10, 2, None, 66),  # a larger space whose whole basis is small
        (10, 3, 2, 166),  # the whole basis has 286 terms; order 2 fits in 256
        (12, 3, 2, 235),
        (13, 3, 1, 40),  # order 2 has 274 terms
        (17, 3, 1, 52),  # Humanoid: the configuration of the shipped Humanoid-v5 entry
        (17, 2, None, 171),
        (100, 3, 1, 301),  # no order fits in 256 terms: order 1, the smallest
    ],
)
def test_auto_keeps_the_whole_basis_on_small_action_spaces_and_bounds_it_on_large_ones(
    action_dim, rank, expected_order, expected_terms
):
    order = resolve_interaction_order(action_dim, rank, "auto")
    assert order == expected_order and n_terms(action_dim, rank, order) == expected_terms
    if order is not None and order > 1:  # the largest order within the budget: one more does not fit
        assert n_terms(action_dim, rank, order) <= AUTO_MAX_TERMS < n_terms(action_dim, rank, order + 1)


@pytest.mark.parametrize("algo", [QFunctional, QFunctionalTD3])
def test_a_new_users_default_basis_is_bounded_at_d_17_and_saved_resolved(algo, tmp_path):
    env = QuadraticBandit(action_dim=17)
    model = algo("QFPolicy", env, **FAST)
    assert model.policy.interaction_order == 1 and model.policy.basis.n_features == 52
    model.save(tmp_path / "model")
    # a model saves the policy_kwargs it was given, as SB3 does (none here): load resolves "auto" again
    assert algo.load(tmp_path / "model").policy_kwargs == {}
    loaded = algo.load(tmp_path / "model", env=model.get_env())
    assert loaded.policy.interaction_order == 1 and loaded.policy.basis.n_features == 52
    # the policy's own save records the resolved order, not "auto"
    model.policy.save(tmp_path / "policy")
    assert th.load(tmp_path / "policy", weights_only=False)["data"]["interaction_order"] == 1
    assert type(model.policy).load(tmp_path / "policy").basis.n_features == 52
    whole = algo("QFPolicy", env, policy_kwargs=dict(interaction_order=None, bank_size=2000), **FAST)
    assert whole.policy.interaction_order is None and whole.policy.basis.n_features == 1140
    small = algo("QFPolicy", QuadraticBandit(action_dim=6), **FAST)
    assert small.policy.interaction_order is None and small.policy.basis.n_features == 84


def test_auto_with_a_basis_instance_keeps_the_instances_terms():
    basis = LegendreBasis(17, 2)  # 171 terms
    model = QFunctionalTD3("QFPolicy", QuadraticBandit(action_dim=17), policy_kwargs=dict(basis=basis), **FAST)
    assert model.policy.basis is basis and model.policy.interaction_order is None


@pytest.mark.parametrize("algo", ["qfunctional", "qfunctional_td3"])
def test_every_paper_entry_takes_the_papers_whole_basis(algo):
    import gymnasium as gym
    import yaml
    from torch import nn

    import sb3_qfunctional.envs  # noqa: F401  (registers the constrained tasks)
    from sb3_qfunctional.common.settings import basis_interaction_order
    from sb3_qfunctional.zoo import hyperparams_file

    entries = yaml.safe_load(hyperparams_file(algo, "paper").read_text())
    assert "Humanoid-v5" in entries
    for env_id, settings in entries.items():
        kwargs = eval(settings["policy_kwargs"], {"nn": nn})
        env = gym.make(env_id)
        action_dim = int(np.prod(env.action_space.shape))
        env.close()
        order = basis_interaction_order(kwargs["basis"], action_dim, kwargs["rank"], kwargs.get("interaction_order", "auto"))
        assert order is None, env_id


@pytest.mark.parametrize(("action_dim", "rank", "order"), [(1, 3, 1), (4, 3, 1), (5, 4, 2), (6, 3, 3), (3, 5, 2), (7, 2, 1)])
def test_the_terms_come_in_the_order_of_the_filtered_combinations(action_dim, rank, order):
    import itertools

    from sb3_qfunctional.common.bases import total_degree_multi_indices

    expected = []
    for degree in range(rank + 1):
        for combo in itertools.combinations_with_replacement(range(action_dim), degree):
            if len(set(combo)) <= order:
                expected.append(tuple(combo.count(dim) for dim in range(action_dim)))
    assert total_degree_multi_indices(action_dim, rank, order) == expected


def test_a_large_action_space_gets_the_bounded_default_without_enumerating_the_whole_basis():
    # d = 1000: the whole rank-3 basis has C(1003, 3) = 167,668,501 terms; its enumeration alone took minutes
    model = QFunctionalTD3("QFPolicy", QuadraticBandit(action_dim=1000), **FAST)
    assert model.policy.interaction_order == 1 and model.policy.basis.n_features == 3001
