"""Action optimizers: the basis's closed-form gradient, refinement that never loses, and the algorithm keywords."""

import pytest
import torch as th

from sb3_qfunctional import QFunctional, QFunctionalTD3
from sb3_qfunctional.common import action_optimizers
from sb3_qfunctional.common.action_optimizers import (
    ACTION_OPTIMIZERS,
    CEMOptimizer,
    CoordinateAscentOptimizer,
    GradientAscentOptimizer,
    is_additive,
    make_action_optimizer,
)
from sb3_qfunctional.common.bases import BASES, LegendreBasis, PolynomialBasis
from tests.envs import QuadraticBandit, bootstrapped_values

FAST = dict(learning_starts=50, batch_size=32, buffer_size=2000, n_action_samples=200, n_bootstrap_samples=200)
POLICY = dict(net_arch=[32, 32], bank_size=5000)


@pytest.mark.parametrize("name", sorted(BASES))
@pytest.mark.parametrize(("action_dim", "rank", "scale_power"), [(1, 1, 2.0), (1, 4, 2.0), (3, 3, 2.0), (6, 2, 2.0),
                                                                 (17, 3, 2.0), (3, 3, 0.0)])  # fmt: skip
def test_closed_form_gradient_matches_autograd(name, action_dim, rank, scale_power):
    basis = BASES[name](action_dim, rank, scale_power).double()
    basis.scale = basis.scale.double()
    coefficients = th.randn(4, basis.n_features, dtype=th.float64)
    actions = (th.rand(4, 6, action_dim, dtype=th.float64) * 2 - 1).requires_grad_(True)
    q_autograd = (basis(actions) * coefficients.unsqueeze(1)).sum(dim=-1)  # [4, 6]
    (gradient_autograd,) = th.autograd.grad(q_autograd.sum(), actions)
    q_values, gradient = basis.value_and_gradient(coefficients, actions.detach())
    th.testing.assert_close(q_values, q_autograd.detach())
    th.testing.assert_close(gradient, gradient_autograd)


def test_value_and_gradient_takes_float64_coefficients_with_a_float32_basis():
    basis = BASES["legendre"](3, 3)
    coefficients = th.randn(4, basis.n_features, dtype=th.float64)
    actions = th.rand(4, 5, 3, dtype=th.float64) * 2 - 1
    q_values, gradient = basis.value_and_gradient(coefficients, actions)
    assert q_values.dtype == gradient.dtype == th.float64
    expected = (basis.double()(actions) * coefficients.unsqueeze(1)).sum(dim=-1)
    th.testing.assert_close(q_values, expected, rtol=1e-6, atol=1e-6)


def test_a_basis_without_derivatives_builds_and_only_gradient_refinement_refuses_it():
    from sb3_qfunctional.common.bases import ActionBasis

    class SquareBasis(ActionBasis):  # a user's basis that declares no derivatives
        name = "square"

        def _unscaled_features(self, actions):  # type: ignore[no-untyped-def]
            return th.cat([th.ones_like(actions[..., :1]), actions, actions**2], dim=-1)[..., : self.n_features]

    basis = SquareBasis(1, 2)
    assert basis(th.zeros(2, 1)).shape == (2, basis.n_features)
    with pytest.raises(
        NotImplementedError, match=r"SquareBasis does not define _derivative_terms.*action_optimizer='gradient'"
    ):
        basis.value_and_gradient(th.zeros(2, basis.n_features), th.zeros(2, 3, 1))


def test_value_and_gradient_names_the_shapes_it_expects():
    basis = PolynomialBasis(3, 2)
    with pytest.raises(ValueError, match=r"coefficients \[B, 10\] and actions \[B, M, 3\]"):
        basis.value_and_gradient(th.zeros(4, 10), th.zeros(5, 2, 3))


def random_problem(action_dim: int, seed: int, basis_name: str = "legendre"):  # type: ignore[no-untyped-def]
    """Random coefficients (a random Q-functional per state) and a shared uniform candidate set."""
    generator = th.Generator().manual_seed(seed)
    basis = BASES[basis_name](action_dim, 3)
    coefficients = th.randn(64, basis.n_features, generator=generator)
    candidates = th.rand(200, action_dim, generator=generator) * 2 - 1
    return basis, coefficients, candidates, coefficients @ basis(candidates).T


@pytest.mark.parametrize("name", sorted(ACTION_OPTIMIZERS))
@pytest.mark.parametrize("action_dim", [1, 3, 6])
@pytest.mark.parametrize("basis_name", sorted(BASES))
def test_refinement_never_returns_a_worse_action_and_stays_in_bounds(name, action_dim, basis_name):
    basis, coefficients, candidates, q_values = random_problem(action_dim, seed=action_dim, basis_name=basis_name)
    actions, values = make_action_optimizer(name).refine(coefficients, basis, candidates, q_values)  # type: ignore[union-attr]
    assert actions.shape == (64, action_dim) and values.shape == (64,)
    assert actions.min() >= -1 and actions.max() <= 1
    recomputed = (basis(actions) * coefficients).sum(dim=-1)  # the returned values are the actions' own Q
    th.testing.assert_close(values, recomputed, rtol=1e-5, atol=1e-5)
    best_sampled = q_values.max(dim=1).values
    assert (recomputed >= best_sampled - 1e-5).all()
    assert (recomputed > best_sampled + 1e-4).float().mean() > 0.5  # and it usually improves on the samples


@pytest.mark.parametrize(
    "optimizer",
    [
        GradientAscentOptimizer(step_size=2.0, n_iterations=5),  # every first step leaves the box: clipping matters
        GradientAscentOptimizer(n_starts=1, n_iterations=1),
        CEMOptimizer(n_samples=8, n_elites=2, n_iterations=4, min_std=1.0),  # wide Gaussians: most draws are clipped
        CEMOptimizer(n_samples=2, n_elites=1, n_iterations=1),
        CoordinateAscentOptimizer(n_grid=3, n_sweeps=1),  # the ends and 0 only
        CoordinateAscentOptimizer(n_starts=4, n_grid=5, n_sweeps=4),  # zoomed grids clipped at the faces
    ],
)
@pytest.mark.parametrize("masked", [False, True])
def test_refinement_is_never_worse_and_in_bounds_at_extreme_settings_and_from_masked_candidates(optimizer, masked):
    basis, coefficients, candidates, q_values = random_problem(6, seed=7)
    if masked:  # as under an action constraint: infeasible candidates carry -inf, at least one feasible per state
        generator = th.Generator().manual_seed(0)
        infeasible = th.rand(q_values.shape, generator=generator) < 0.9
        infeasible[:, 0] = False
        q_values = q_values.masked_fill(infeasible, -th.inf)
    actions, values = optimizer.refine(coefficients, basis, candidates, q_values)
    assert th.isfinite(actions).all() and actions.min() >= -1 and actions.max() <= 1
    recomputed = (basis(actions) * coefficients).sum(dim=-1)
    th.testing.assert_close(values, recomputed, rtol=1e-5, atol=1e-5)
    assert (recomputed >= q_values.max(dim=1).values - 1e-5).all()


@pytest.mark.parametrize(
    "optimizer", [GradientAscentOptimizer(n_iterations=30), CEMOptimizer(n_iterations=6), CoordinateAscentOptimizer()]
)
def test_refinement_finds_the_maximiser_of_a_concave_q(optimizer):
    # Q(a) = -||a - target||^2 is a rank-2 polynomial: 1 term, 3 linear terms, 3 squares (the cross terms are 0)
    basis = PolynomialBasis(3, 2)
    target = th.tensor([0.3, -0.55, 0.8])
    unscaled = th.zeros(basis.n_features)
    for term, exponents in enumerate(basis.multi_indices.tolist()):
        if sum(exponents) == 0:
            unscaled[term] = -(target**2).sum()
        elif sum(exponents) == 1:
            unscaled[term] = 2 * target[exponents.index(1)]
        elif max(exponents) == 2:
            unscaled[term] = -1.0
    coefficients = (unscaled / basis.scale).expand(8, -1)  # the features are scaled: undo it
    th.manual_seed(0)
    candidates = th.rand(100, 3) * 2 - 1
    q_values = coefficients @ basis(candidates).T
    actions, values = optimizer.refine(coefficients, basis, candidates, q_values)
    sampled_error = (candidates[q_values[0].argmax()] - target).norm()
    assert (actions - target).norm(dim=1).max() < min(0.03, sampled_error / 3)
    th.testing.assert_close(values, -((actions - target) ** 2).sum(dim=1), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("basis_name", sorted(BASES))
def test_one_coordinate_sweep_is_the_grid_maximiser_of_an_additive_q(basis_name):
    # interaction_order=1: Q is a sum of one function per coordinate, so the best of all n_grid ** d grid actions
    # (brute force, 7 ** 4 = 2401 of them) is found by one sweep, from any start
    basis = BASES[basis_name](4, 3, interaction_order=1)
    generator = th.Generator().manual_seed(3)
    coefficients = th.randn(16, basis.n_features, generator=generator)
    candidates = th.rand(50, 4, generator=generator) * 2 - 1
    q_values = coefficients @ basis(candidates).T
    grid = th.linspace(-1, 1, 7)
    every_grid_action = th.cartesian_prod(*[grid] * 4)  # [2401, 4]
    brute_force = (coefficients @ basis(every_grid_action).T).max(dim=1).values
    _, values = CoordinateAscentOptimizer(n_grid=7, n_sweeps=1).refine(coefficients, basis, candidates, q_values)
    assert (values >= brute_force - 1e-5).all()
    # a coupled basis is only searched locally: one sweep falls short of the brute-force grid maximum somewhere
    coupled = BASES[basis_name](4, 3)
    coefficients = th.randn(64, coupled.n_features, generator=generator)
    q_values = coefficients @ coupled(candidates).T
    brute_force = (coefficients @ coupled(every_grid_action).T).max(dim=1).values
    _, values = CoordinateAscentOptimizer(n_grid=7, n_sweeps=1).refine(coefficients, coupled, candidates, q_values)
    assert (values < brute_force - 1e-3).any()


@pytest.mark.parametrize(("action_dim", "rank", "order"), [(5, 3, 1), (4, 1, None), (1, 4, None)])
def test_an_additive_basis_moves_every_coordinate_at_once_to_the_same_actions(action_dim, rank, order, monkeypatch):
    basis = LegendreBasis(action_dim, rank, interaction_order=order)
    assert is_additive(basis) and not is_additive(LegendreBasis(3, 2))
    generator = th.Generator().manual_seed(5)
    coefficients = th.randn(32, basis.n_features, generator=generator)
    candidates = th.rand(40, action_dim, generator=generator) * 2 - 1
    q_values = coefficients @ basis(candidates).T
    optimizer = CoordinateAscentOptimizer(n_starts=2, n_grid=9, n_sweeps=3)
    at_once = optimizer.refine(coefficients, basis, candidates, q_values)
    monkeypatch.setattr(action_optimizers, "is_additive", lambda basis: False)  # the general path, one at a time
    in_turn = optimizer.refine(coefficients, basis, candidates, q_values)
    th.testing.assert_close(at_once, in_turn, rtol=1e-5, atol=1e-5)


def test_later_coordinate_sweeps_refine_below_the_first_grid_step():
    # Q(a) = -(a - 0.3)^2 in one dimension, n_grid=9: the first grid's step is 0.25 and each later sweep's step is a
    # quarter of the one before, so the error is at most half a step: 0.125, 0.03125, ...
    basis = LegendreBasis(1, 2)
    target = 0.3
    grid = th.linspace(-1, 1, 201).unsqueeze(-1)
    coefficients = th.linalg.lstsq(basis(grid), -((grid[:, 0] - target) ** 2)).solution.unsqueeze(0)  # exact: degree 2
    candidates = th.tensor([[-0.9]])
    q_values = coefficients @ basis(candidates).T
    errors = []
    for n_sweeps in (1, 2, 3, 4):
        optimizer = CoordinateAscentOptimizer(n_grid=9, n_sweeps=n_sweeps)
        actions, _ = optimizer.refine(coefficients, basis, candidates, q_values)
        errors.append(abs(actions.item() - target))
    assert errors[0] == pytest.approx(0.05, abs=1e-5)  # 0.25, the best of -1, -0.75, ..., 1
    assert all(error <= 0.125 * 4.0**-sweep + 1e-5 for sweep, error in enumerate(errors))
    assert errors[3] < errors[2] < errors[1] < errors[0]


def test_cem_with_a_generator_repeats_itself():
    basis, coefficients, candidates, q_values = random_problem(3, seed=1)
    cem = CEMOptimizer()
    first = cem.refine(coefficients, basis, candidates, q_values, th.Generator().manual_seed(5))
    second = cem.refine(coefficients, basis, candidates, q_values, th.Generator().manual_seed(5))
    th.testing.assert_close(first, second)


@pytest.mark.parametrize(
    ("name", "kwargs", "message"),
    [
        ("newton", {}, r"Unknown action_optimizer 'newton': use None or one of \['cem', 'coordinate', 'gradient'\]"),
        (None, dict(n_iterations=3), r"without an action_optimizer"),
        ("cem", dict(n_starts=4), r"Unknown action_optimizer_kwargs \['n_starts'\].*takes \['min_std', 'n_elites'"),
        ("cem", dict(n_elites=10, n_samples=8), r"n_elites=10 cannot exceed n_samples=8"),
        ("cem", dict(n_iterations=0), r"n_iterations must be a positive integer"),
        ("cem", dict(min_std=0.0), r"min_std must be a finite number > 0"),
        ("gradient", dict(step_size=0.0), r"step_size must be a finite number > 0"),
        ("gradient", dict(step_size=3.0), r"step_size must be in \(0, 2\]"),
        ("gradient", dict(n_starts=1.5), r"n_starts must be a positive integer"),
        ("gradient", dict(refine_targets="yes"), r"refine_targets must be True or False"),
        ("gradient", [1], r"action_optimizer_kwargs must be a dict or None"),
        ("coordinate", dict(n_grid=2), r"n_grid must be at least 3"),
        ("coordinate", dict(n_sweeps=0), r"n_sweeps must be a positive integer"),
        ("coordinate", dict(step_size=0.1), r"Unknown action_optimizer_kwargs \['step_size'\].*takes \['n_grid'"),
    ],
)
def test_bad_action_optimizer_settings_are_clear_errors(name, kwargs, message):
    with pytest.raises(ValueError, match=message):
        QFunctionalTD3(
            "QFPolicy", QuadraticBandit(), action_optimizer=name, action_optimizer_kwargs=kwargs, policy_kwargs=POLICY, **FAST
        )


def test_an_optimizer_needs_enough_samples_and_no_entropy_coefficient():
    with pytest.raises(ValueError, match=r"refines the best 300 sampled candidates, more than n_action_samples=200"):
        QFunctional("QFPolicy", QuadraticBandit(), action_optimizer="gradient",
                    action_optimizer_kwargs=dict(n_starts=300), policy_kwargs=POLICY, **FAST)  # fmt: skip
    with pytest.raises(ValueError, match=r"more than n_bootstrap_samples=200"):
        QFunctional("QFPolicy", QuadraticBandit(), action_optimizer="cem", policy_kwargs=POLICY,
                    action_optimizer_kwargs=dict(n_samples=400, n_elites=300, refine_targets=True),
                    **{**FAST, "n_action_samples": 400})  # fmt: skip
    with pytest.raises(ValueError, match=r"with ent_coef=0.1 the policy is a Boltzmann draw"):
        QFunctional("QFPolicy", QuadraticBandit(), action_optimizer="cem", ent_coef=0.1, policy_kwargs=POLICY, **FAST)


@pytest.mark.parametrize("algo", [QFunctional, QFunctionalTD3])
@pytest.mark.parametrize("name", sorted(ACTION_OPTIMIZERS))
def test_refined_acting_survives_save_load_and_is_deterministic(algo, name, tmp_path):
    count = "n_sweeps" if name == "coordinate" else "n_iterations"  # a setting each optimizer has, not its default
    kwargs = {"refine_targets": True, count: 3}
    model = algo("QFPolicy", QuadraticBandit(action_dim=3), seed=0, action_optimizer=name, action_optimizer_kwargs=kwargs,
                 policy_kwargs=POLICY, **FAST)  # fmt: skip
    model.learn(120)
    obs = th.rand(6, 3).numpy()
    action, _ = model.predict(obs, deterministic=True)
    th.testing.assert_close(model.predict(obs, deterministic=True)[0], action)  # CEM's draws are seeded per call
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model", env=QuadraticBandit(action_dim=3))
    assert loaded.policy.action_optimizer.name == name and loaded.policy.action_optimizer.kwargs()[count] == 3
    th.testing.assert_close(loaded.predict(obs, deterministic=True)[0], action)


def test_predict_refines_the_greedy_choice_of_the_fixed_candidates():
    model = QFunctionalTD3("QFPolicy", QuadraticBandit(action_dim=3), seed=0, action_optimizer="gradient",
                           policy_kwargs=POLICY, **FAST)  # fmt: skip
    policy = model.policy
    obs = th.rand(6, 3)
    with th.no_grad():
        refined = policy._predict(obs, deterministic=True)
        coefficients = policy.q_net(obs).mean(dim=0)
        sampled = policy.evaluate_shared(coefficients, policy.deterministic_features).max(dim=1).values
        refined_q = policy.evaluate_paired(coefficients, policy.basis(refined))
    assert (refined_q >= sampled - 1e-5).all() and (refined_q > sampled + 1e-6).any()


def test_refined_targets_are_at_least_the_sampled_max():
    model = QFunctional("QFPolicy", QuadraticBandit(action_dim=3), seed=0, action_optimizer="gradient",
                        action_optimizer_kwargs=dict(refine_targets=True), policy_kwargs=POLICY, **FAST)  # fmt: skip
    next_coefficients = model.q_net(th.rand(16, 3)).detach()
    th.manual_seed(3)
    refined = bootstrapped_values(model, next_coefficients)
    model.policy.action_optimizer.refine_targets = False  # the same draw without refinement
    th.manual_seed(3)
    sampled = bootstrapped_values(model, next_coefficients)
    assert (refined >= sampled).all() and (refined > sampled).any()


def test_an_agent_trained_on_uniform_samples_acts_through_an_optimizer_given_to_load(tmp_path):
    model = QFunctionalTD3("QFPolicy", QuadraticBandit(action_dim=3), seed=0, policy_kwargs=POLICY, **FAST)
    model.learn(120)
    model.save(tmp_path / "uniform")
    refining = QFunctionalTD3.load(tmp_path / "uniform", action_optimizer="gradient")
    assert refining.policy.action_optimizer.name == "gradient"
    for key, value in model.policy.state_dict().items():  # the same networks and fixed candidates
        assert th.equal(refining.policy.state_dict()[key], value), key
    obs = th.rand(6, 3)
    with th.no_grad():
        coefficients = refining.policy.q_net(obs).mean(dim=0)
        uniform_q = refining.policy.evaluate_paired(coefficients, refining.policy.basis(model.policy._predict(obs, True)))
        refined_q = refining.policy.evaluate_paired(coefficients, refining.policy.basis(refining.policy._predict(obs, True)))
    assert (refined_q >= uniform_q - 1e-5).all() and (refined_q > uniform_q + 1e-6).any()
    refining.save(tmp_path / "refining")
    assert QFunctionalTD3.load(tmp_path / "refining").policy.action_optimizer.name == "gradient"
    assert QFunctionalTD3.load(tmp_path / "refining", action_optimizer=None).policy.action_optimizer is None
    unknown = r"Unknown action_optimizer 'adam': use None or one of \['cem', 'coordinate', 'gradient'\]"
    with pytest.raises(ValueError, match=unknown):
        QFunctionalTD3.load(tmp_path / "uniform", action_optimizer="adam")
    with pytest.raises(ValueError, match=r"step_size must be a finite number > 0, got -1"):
        QFunctionalTD3.load(tmp_path / "uniform", action_optimizer="gradient", action_optimizer_kwargs=dict(step_size=-1))


def test_settings_given_to_load_are_checked_as_in_init(tmp_path):
    QFunctional("QFPolicy", QuadraticBandit(), seed=0, ent_coef=0.1, policy_kwargs=POLICY, **FAST).save(tmp_path / "soft")
    with pytest.raises(ValueError, match=r"with ent_coef=0.1 the policy is a Boltzmann draw"):
        QFunctional.load(tmp_path / "soft", action_optimizer="gradient")
    model = QFunctionalTD3("QFPolicy", QuadraticBandit(), seed=0, policy_kwargs=POLICY, **FAST)
    model.save(tmp_path / "uniform")
    refine_targets = dict(action_optimizer="gradient", action_optimizer_kwargs=dict(refine_targets=True))
    with pytest.raises(ValueError, match=r"refines the best 4 bootstrap samples, more than n_bootstrap_samples=2"):
        QFunctionalTD3.load(tmp_path / "uniform", n_bootstrap_samples=2, **refine_targets)
    with pytest.raises(ValueError, match=r"refines the best 4 sampled candidates, more than n_action_samples=2"):
        QFunctionalTD3.load(tmp_path / "uniform", n_action_samples=2, action_optimizer="gradient")
    for key, value in [("n_bootstrap_samples", -1), ("exploration_noise", -1.0), ("target_network", "yes")]:
        with pytest.raises(ValueError, match=key):
            QFunctionalTD3.load(tmp_path / "uniform", **{key: value})
    refining = QFunctionalTD3.load(tmp_path / "uniform", action_optimizer="gradient")
    with pytest.raises(ValueError, match=r"more than n_action_samples=3"):
        refining.n_action_samples = 3  # the setter checks it too
