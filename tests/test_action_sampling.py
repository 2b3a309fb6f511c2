"""The candidates' distribution: uniform (the paper's) or multiscale, in the bank, the fixed candidates and fresh draws."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule

from sb3_qfunctional import QFunctional, QFunctionalPolicy, QFunctionalTD3
from sb3_qfunctional.common.candidates import (
    BANG_OFF_BANG_SHARE,
    SAMPLE_DISTRIBUTIONS,
    check_sample_distribution,
    draw_actions,
)
from tests.envs import QuadraticBandit

OBS_SPACE = spaces.Box(-5, 5, shape=(4,), dtype=np.float32)
ACTION_SPACE = spaces.Box(-2, 2, shape=(3,), dtype=np.float32)


def calm_fraction(actions: th.Tensor, radius: float) -> float:
    """The share of the actions within ``radius`` of zero in every coordinate."""
    return (actions.abs().max(dim=1).values < radius).float().mean().item()


def on_levels_fraction(actions: th.Tensor) -> float:
    """The share of the actions with every coordinate in {-1, 0, 1} (the bang-off-bang points)."""
    return ((actions == -1) | (actions == 0) | (actions == 1)).all(dim=1).double().mean().item()


def expected_calm_fraction(sample_distribution: str, radius: float, action_dim: int) -> float:
    """
    ``P(max_i |a_i| < r)``: ``r^d`` for uniform; ``r + (r - r^d) / (d - 1)`` for ``a = s u``, ``s ~ U(0, 1)``; the mean
    of the two for the even mixture; for bang-off-bang, the uniform share's ``r^d`` and the levels' centre, ``(1/3)^d``.
    """
    uniform = radius**action_dim
    multiscale = radius + (radius - radius**action_dim) / (action_dim - 1)
    share = BANG_OFF_BANG_SHARE
    return {
        "uniform": uniform,
        "multiscale": multiscale,
        "mixed": (uniform + multiscale) / 2,
        "bang_off_bang": (1 - share) * uniform + share * (1 / 3) ** action_dim,
    }[sample_distribution]


@pytest.mark.parametrize("sample_distribution", SAMPLE_DISTRIBUTIONS)
@pytest.mark.parametrize("action_dim", [3, 8])
def test_draws_are_in_the_box_with_the_distribution_s_share_of_calm_actions(sample_distribution, action_dim):
    generator = th.Generator().manual_seed(0)
    actions = draw_actions(sample_distribution, 200_000, action_dim, th.device("cpu"), generator)
    assert actions.shape == (200_000, action_dim)
    assert actions.min() >= -1 and actions.max() <= 1
    assert abs(actions.mean().item()) < 0.01
    for radius in (0.3, 0.5):
        expected = expected_calm_fraction(sample_distribution, radius, action_dim)
        assert calm_fraction(actions, radius) == pytest.approx(expected, abs=0.005)
    again = draw_actions(sample_distribution, 200_000, action_dim, th.device("cpu"), th.Generator().manual_seed(0))
    assert th.equal(actions, again)


def test_the_mixture_is_half_uniform_half_multiscale_at_the_edges_too():
    # P(max_i |a_i| > 0.9) at d = 8: 57 % uniform, about 3 % multiscale, so about 30 % for their even mixture
    def edge_fraction(name):
        actions = draw_actions(name, 200_000, 8, th.device("cpu"), th.Generator().manual_seed(1))
        return (actions.abs().amax(dim=1) > 0.9).double().mean().item()

    uniform, multiscale, mixed = (edge_fraction(name) for name in ("uniform", "multiscale", "mixed"))
    assert uniform == pytest.approx(1 - 0.9**8, abs=0.005)
    assert multiscale < 0.05
    assert mixed == pytest.approx((uniform + multiscale) / 2, abs=0.005)


@pytest.mark.parametrize("action_dim", [1, 6])
def test_a_quarter_of_the_bang_off_bang_candidates_have_every_coordinate_in_minus_one_zero_one(action_dim):
    actions = draw_actions("bang_off_bang", 200_000, action_dim, th.device("cpu"), th.Generator().manual_seed(2))
    on_levels = ((actions == -1) | (actions == 0) | (actions == 1)).all(dim=1)
    assert on_levels.double().mean().item() == pytest.approx(BANG_OFF_BANG_SHARE, abs=0.005)  # uniform ones: never
    levels = actions[on_levels]
    for value in (-1.0, 0.0, 1.0):  # each level a third of the coordinates
        assert (levels == value).double().mean().item() == pytest.approx(1 / 3, abs=0.01)
    rest = actions[~on_levels]  # the others uniform on the box: a quarter of each coordinate beyond +-0.5
    assert (rest.abs() > 0.5).double().mean().item() == pytest.approx(0.5, abs=0.01)
    # the bang-bang vertices, which uniform candidates almost never approach (0.1^6 = 1e-6 beyond 0.9 in every one)
    vertices = (actions.abs() == 1).all(dim=1).double().mean().item()
    assert vertices == pytest.approx(BANG_OFF_BANG_SHARE * (2 / 3) ** action_dim, rel=0.1)


def test_the_distributions_keep_the_order_that_version_0_1_0_saved_as_an_index():
    assert SAMPLE_DISTRIBUTIONS[:3] == ("uniform", "multiscale", "mixed")


def test_unknown_distributions_are_a_clear_error():
    assert check_sample_distribution("multiscale") == "multiscale"
    for bad in ("gaussian", None, 1):
        with pytest.raises(ValueError, match="sample_distribution must be one of 'uniform', 'multiscale'"):
            check_sample_distribution(bad)
    with pytest.raises(ValueError, match="sample_distribution must be one of"):
        QFunctionalPolicy(OBS_SPACE, ACTION_SPACE, ConstantSchedule(1e-3), sample_distribution="gaussian")
    with pytest.raises(ValueError, match="sample_distribution must be one of"):
        QFunctionalTD3("QFPolicy", "Pendulum-v1", policy_kwargs=dict(sample_distribution="normal"))


@pytest.mark.parametrize("distribution", ["multiscale", "mixed", "bang_off_bang"])
@pytest.mark.parametrize("use_action_bank", [True, False])
def test_the_policy_draws_every_candidate_from_its_distribution(use_action_bank, distribution):
    th.manual_seed(0)
    kwargs = dict(bank_size=20_000) if use_action_bank else dict(use_action_bank=False)
    policy = QFunctionalPolicy(
        OBS_SPACE, ACTION_SPACE, ConstantSchedule(1e-3), sample_distribution=distribution, n_action_samples=5000, **kwargs
    )
    # 0.4365, 0.232 and 0.030, against 0.027 for uniform candidates (so the bang-off-bang ones' levels are checked too)
    expected = expected_calm_fraction(distribution, 0.3, 3)
    drawn, features = policy.sample_candidates(5000)
    th.testing.assert_close(features, policy.basis(drawn))
    for actions in (drawn, policy.deterministic_candidates, *([policy.bank.actions] if use_action_bank else [])):
        assert calm_fraction(actions, 0.3) == pytest.approx(expected, abs=0.03)
        on_levels = BANG_OFF_BANG_SHARE if distribution == "bang_off_bang" else 0.0
        assert on_levels_fraction(actions) == pytest.approx(on_levels, abs=0.03)
    assert policy._get_constructor_parameters()["sample_distribution"] == distribution
    uniform = QFunctionalPolicy(OBS_SPACE, ACTION_SPACE, ConstantSchedule(1e-3), n_action_samples=5000, **kwargs)
    assert uniform.sample_distribution == "uniform"
    assert calm_fraction(uniform.deterministic_candidates, 0.3) < 0.05


@pytest.mark.parametrize("distribution", ["multiscale", "mixed", "bang_off_bang"])
@pytest.mark.parametrize("algo", [QFunctional, QFunctionalTD3])
def test_other_distributions_train_and_round_trip(algo, distribution, tmp_path):
    model = algo(
        "QFPolicy", "Pendulum-v1", policy_kwargs=dict(sample_distribution=distribution), learning_starts=20,
        batch_size=16, buffer_size=200, seed=0, warmup_distribution=distribution,
    )  # fmt: skip
    model.learn(60)
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip", env=model.get_env())
    assert loaded.policy.sample_distribution == distribution and loaded.warmup_distribution == distribution
    assert loaded.policy.bank is not None and loaded.policy.bank.sample_distribution == distribution
    th.testing.assert_close(loaded.policy.deterministic_candidates, model.policy.deterministic_candidates)
    obs = np.zeros(3, dtype=np.float32)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    loaded.learn(10, reset_num_timesteps=False)


def test_the_soft_variant_takes_uniform_samples_only(tmp_path):
    for other in ("multiscale", "mixed", "bang_off_bang"):
        with pytest.raises(ValueError, match="estimated over uniform samples"):
            QFunctional("QFPolicy", "Pendulum-v1", ent_coef=0.1, policy_kwargs=dict(sample_distribution=other))
    QFunctional("QFPolicy", "Pendulum-v1", ent_coef=0.1, policy_kwargs=dict(sample_distribution="uniform"))
    model = QFunctional("QFPolicy", "Pendulum-v1", policy_kwargs=dict(sample_distribution="multiscale"), buffer_size=100)
    model.save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="estimated over uniform samples"):
        QFunctional.load(tmp_path / "model.zip", ent_coef=0.1)


def test_candidates_saved_under_another_distribution_are_redrawn(tmp_path):
    th.manual_seed(0)
    policy_kwargs = dict(bank_size=20_000)
    uniform = QFunctionalTD3(
        "QFPolicy", QuadraticBandit(), buffer_size=100, n_action_samples=5000, policy_kwargs=policy_kwargs
    )
    assert uniform.candidates_source == {"restricted_bank": False, "sample_distribution": "uniform"}
    uniform.save(tmp_path / "uniform.zip")
    multiscale_kwargs = dict(policy_kwargs, sample_distribution="multiscale")
    loaded = QFunctionalTD3.load(tmp_path / "uniform.zip", custom_objects=dict(policy_kwargs=multiscale_kwargs))
    candidates = loaded.policy.deterministic_candidates
    assert not th.equal(candidates, uniform.policy.deterministic_candidates)
    assert calm_fraction(candidates, 0.3) > 0.3  # drawn from multiscale, not the saved ones
    th.testing.assert_close(loaded.policy.deterministic_features, loaded.policy.basis(candidates))
    assert loaded.candidates_source["sample_distribution"] == "multiscale"
    same = QFunctionalTD3.load(tmp_path / "uniform.zip")
    assert th.equal(same.policy.deterministic_candidates, uniform.policy.deterministic_candidates)  # kept


def test_a_state_dict_saved_by_version_0_1_0_loads_and_its_candidates_source_is_read():
    th.manual_seed(0)
    uniform = QFunctionalPolicy(OBS_SPACE, ACTION_SPACE, ConstantSchedule(1e-3), n_action_samples=5000, bank_size=20_000)
    state = uniform.state_dict()
    legacy = {
        **state,
        "deterministic_candidates_restricted": th.tensor(False),  # as version 0.1.0 saved the source
        "deterministic_candidates_distribution": th.tensor(0),
    }
    same = QFunctionalPolicy(OBS_SPACE, ACTION_SPACE, ConstantSchedule(1e-3), n_action_samples=5000, bank_size=20_000)
    same.load_state_dict(dict(legacy))  # strict: the two old entries are read and dropped
    assert th.equal(same.deterministic_candidates, uniform.deterministic_candidates)
    multiscale = QFunctionalPolicy(
        OBS_SPACE, ACTION_SPACE, ConstantSchedule(1e-3), n_action_samples=5000, bank_size=20_000,
        sample_distribution="multiscale",
    )  # fmt: skip
    multiscale.load_state_dict(dict(legacy))  # saved as uniform, so redrawn from multiscale
    assert calm_fraction(multiscale.deterministic_candidates, 0.3) > 0.3


@pytest.mark.parametrize("warmup_distribution", SAMPLE_DISTRIBUTIONS)
def test_the_random_warm_up_draws_from_warmup_distribution(warmup_distribution):
    # Ant's 8 joints: uniform warm-up actions are almost never calm in every joint, multiscale ones often are
    model = QFunctionalTD3(
        "QFPolicy", "Ant-v5", warmup_distribution=warmup_distribution, learning_starts=5000, buffer_size=5000,
        exploration_noise=0.0, seed=0, policy_kwargs=dict(net_arch=[16], bank_size=2000),
    )  # fmt: skip
    model.learn(4000)  # all of it warm-up
    actions = th.as_tensor(model.replay_buffer.actions[:4000, 0])
    assert actions.abs().max() <= 1
    expected = expected_calm_fraction(warmup_distribution, 0.3, 8)
    assert calm_fraction(actions, 0.3) == pytest.approx(expected, abs=0.03)
    on_levels = BANG_OFF_BANG_SHARE if warmup_distribution == "bang_off_bang" else 0.0
    assert on_levels_fraction(actions) == pytest.approx(on_levels, abs=0.03)
    assert model.policy.sample_distribution == "uniform"  # the candidates' own distribution is a separate setting


def first_joint_non_positive(actions, observations):
    """A state-independent constraint (``[K]``): a[0] <= 0."""
    return actions[:, 0] <= 0


def first_joint_against_height(actions, observations):
    """A state-dependent one (``[B, K]``): a[0] * z <= 0, with Ant's torso height z (always positive)."""
    return observations[:, :1] * actions[:, 0].unsqueeze(0) <= 0


@pytest.mark.parametrize("warmup_distribution", SAMPLE_DISTRIBUTIONS)
@pytest.mark.parametrize("constraint", [first_joint_non_positive, first_joint_against_height])
def test_the_constrained_warm_up_draws_from_warmup_distribution_on_the_feasible_set(constraint, warmup_distribution):
    # Both distributions are symmetric in each coordinate, so restricted to a[0] <= 0 their calm share is unchanged
    model = QFunctionalTD3(
        "QFPolicy", "Ant-v5", warmup_distribution=warmup_distribution, learning_starts=3000, buffer_size=3000,
        exploration_noise=0.0, action_constraint=constraint, seed=0, policy_kwargs=dict(net_arch=[16], bank_size=2000),
    )  # fmt: skip
    model.learn(2500)  # all of it warm-up
    actions = th.as_tensor(model.replay_buffer.actions[:2500, 0])
    assert (actions[:, 0] <= 0).all() and actions.abs().max() <= 1
    expected = expected_calm_fraction(warmup_distribution, 0.3, 8)
    assert calm_fraction(actions, 0.3) == pytest.approx(expected, abs=0.04)
    assert actions[:, 1:].mean(dim=0).abs().max() < 0.05  # the unconstrained joints stay centred
    # a[0] <= 0 keeps 2 of the 3 levels of the bang-off-bang points and half of the uniform ones
    share = BANG_OFF_BANG_SHARE * 2 / 3
    on_levels = share / (share + (1 - BANG_OFF_BANG_SHARE) / 2) if warmup_distribution == "bang_off_bang" else 0.0
    assert on_levels_fraction(actions) == pytest.approx(on_levels, abs=0.04)


def test_warmup_distribution_is_checked_and_saved(tmp_path):
    with pytest.raises(ValueError, match="warmup_distribution must be one of 'uniform', 'multiscale'"):
        QFunctionalTD3("QFPolicy", "Pendulum-v1", warmup_distribution="calm")
    model = QFunctional("QFPolicy", "Pendulum-v1", warmup_distribution="multiscale", buffer_size=100)
    model.save(tmp_path / "model.zip")
    assert QFunctional.load(tmp_path / "model.zip").warmup_distribution == "multiscale"
    with pytest.raises(ValueError, match="warmup_distribution must be one of"):
        QFunctional.load(tmp_path / "model.zip", warmup_distribution="gaussian")
