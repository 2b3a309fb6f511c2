import time

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule

from sb3_qfunctional import FourierBasis, LegendreBasis, QFunctionalPolicy, QFunctionalTD3
from sb3_qfunctional.common.candidates import MAX_BANK_SIZE, ActionBank, BankTooLargeError, resolve_bank_size
from sb3_qfunctional.common.torch_layers import EnsembleLinear, EnsembleMLP
from tests.envs import QuadraticBandit

OBS_SPACE = spaces.Box(-5, 5, shape=(11,), dtype=np.float32)
ACTION_SPACE = spaces.Box(-1, 1, shape=(3,), dtype=np.float32)


def make_policy(**kwargs) -> QFunctionalPolicy:
    kwargs.setdefault("bank_size", 10_000)
    return QFunctionalPolicy(OBS_SPACE, ACTION_SPACE, ConstantSchedule(1e-3), **kwargs)


@pytest.fixture
def policy() -> QFunctionalPolicy:
    th.manual_seed(0)
    return make_policy(n_critics=2, net_arch=[32, 32])


@pytest.fixture
def obs() -> th.Tensor:
    return th.rand(6, 11) * 2 - 1


def test_q_values_shapes_for_the_three_action_layouts(policy, obs):
    assert policy.q_values(obs, th.zeros(6, 3)).shape == (6,)  # one action per state
    assert policy.q_values(obs, th.zeros(6, 7, 3)).shape == (6, 7)  # K actions per state
    assert policy.q_values(obs, th.zeros(7, 3)).shape == (6, 7)  # one shared set
    assert policy.q_values(obs, th.zeros(7, 3)).dtype == th.float32


def test_shared_set_gemm_agrees_with_per_row_evaluation(policy, obs):
    candidates = th.rand(50, 3) * 2 - 1
    for critic in range(2):
        shared = policy.q_values(obs, candidates, critic=critic)  # [6, 50]
        # one state and one action at a time, through the paired path
        per_row = th.stack(
            [policy.q_values(obs[i : i + 1], candidates[j : j + 1], critic=critic)[0] for i in range(6) for j in range(50)]
        )
        th.testing.assert_close(shared.reshape(-1), per_row, rtol=1e-5, atol=1e-5)
        per_state = policy.q_values(obs, candidates.expand(6, 50, 3), critic=critic)
        th.testing.assert_close(shared, per_state, rtol=1e-5, atol=1e-5)


def test_q_values_are_the_dot_product_of_coefficients_and_features(policy, obs):
    actions = th.rand(6, 3) * 2 - 1
    coefficients = policy.q_net(obs)  # [2, 6, F]
    features = policy.basis(actions)
    for critic in range(2):
        expected = (coefficients[critic] * features).sum(dim=1)
        th.testing.assert_close(policy.q_values(obs, actions, critic=critic), expected)


@pytest.mark.parametrize("start_in_training_mode", [True, False])
def test_q_values_evaluate_in_eval_mode_without_gradients_and_restore_the_mode(start_in_training_mode, obs):
    """
    With batch renorm, Q of one state alone equals its Q within a batch (in training mode a batch of one would have
    NaN variance), the running statistics stay as they were, no graph is built, and the caller's mode comes back.
    """
    th.manual_seed(0)
    policy = make_policy(n_critics=2, net_arch=[32, 32], normalization="batch_renorm")
    policy.set_training_mode(start_in_training_mode)
    buffers = {name: buffer.clone() for name, buffer in policy.q_net.named_buffers()}
    actions = th.rand(6, 3) * 2 - 1
    batch = policy.q_values(obs, actions)
    alone = th.stack([policy.q_values(obs[i : i + 1], actions[i : i + 1])[0] for i in range(6)])
    assert th.isfinite(batch).all() and not batch.requires_grad
    th.testing.assert_close(alone, batch, rtol=1e-5, atol=1e-5)
    for name, buffer in policy.q_net.named_buffers():
        th.testing.assert_close(buffer, buffers[name], msg=f"q_values changed the buffer {name}")
    assert policy.q_net.training is start_in_training_mode and policy.training is start_in_training_mode


def test_q_values_accepts_numpy_observations_and_actions(policy):
    q = policy.q_values(np.zeros((2, 11), dtype=np.float32), np.zeros((4, 3)))
    assert q.shape == (2, 4)


def test_q_values_rejects_wrong_action_dimension_and_critic(policy, obs):
    with pytest.raises(ValueError, match=r"\[B, 3\]"):
        policy.q_values(obs, th.zeros(6, 2))
    with pytest.raises(ValueError, match="actions must have shape"):
        policy.q_values(obs, th.zeros(3))
    with pytest.raises(ValueError, match="B=6"):
        policy.q_values(obs, th.zeros(5, 4, 3))
    with pytest.raises(ValueError, match="critic"):
        policy.q_values(obs, th.zeros(6, 3), critic=2)


def test_deterministic_predict_is_greedy_over_the_fixed_candidates(policy, obs):
    with th.no_grad():
        actions = policy._predict(obs, deterministic=True)
        q = policy.q_net(obs).mean(dim=0) @ policy.basis(policy.deterministic_candidates).T
    expected = policy.deterministic_candidates[q.argmax(dim=1)]
    assert th.equal(actions, expected)
    assert th.equal(policy._predict(obs, deterministic=True), actions)


def test_stochastic_predict_draws_fresh_candidates(policy, obs):
    th.manual_seed(1)
    first = policy._predict(obs, deterministic=False)
    second = policy._predict(obs, deterministic=False)
    assert first.shape == (6, 3) and not th.equal(first, second)
    assert first.abs().max() <= 1


def test_set_n_action_samples_resizes_the_deterministic_set(policy):
    policy.set_n_action_samples(17)
    assert policy.deterministic_candidates.shape == (17, 3)
    assert policy.deterministic_features.shape == (17, policy.basis.n_features)
    with pytest.raises(ValueError, match="n_action_samples"):
        policy.set_n_action_samples(0)


def test_policy_state_dict_holds_the_candidates_but_not_the_bank(policy):
    keys = set(policy.state_dict())
    assert "deterministic_candidates" in keys
    assert not any(key.startswith("bank") or key == "deterministic_features" for key in keys)


def test_loading_a_state_dict_recomputes_the_candidate_features(policy):
    other = make_policy(n_critics=2, net_arch=[32, 32])
    other.load_state_dict(policy.state_dict())
    assert th.equal(other.deterministic_candidates, policy.deterministic_candidates)
    assert th.equal(other.deterministic_features, policy.deterministic_features)


def test_standalone_policy_save_load_round_trip(policy, obs, tmp_path):
    policy.save(tmp_path / "policy.pth")
    loaded = QFunctionalPolicy.load(tmp_path / "policy.pth")
    assert th.equal(loaded._predict(obs, deterministic=True), policy._predict(obs, deterministic=True))


def test_bank_is_sized_by_the_memory_budget():
    def size(action_dim, n_features, bank_size, bank_memory_mb):
        return resolve_bank_size(action_dim, n_features, "LegendreBasis(rank=3)", bank_size, bank_memory_mb, 1000)

    # Humanoid at rank 3: 1140 features, 4628 bytes per entry
    assert LegendreBasis.count_features(17, 3) == LegendreBasis(17, 3).n_features == 1140
    assert size(17, 1140, None, 256) == 256 * 2**20 // 4628
    assert size(1, 4, None, 256) == MAX_BANK_SIZE
    with pytest.raises(ValueError, match="more than bank_memory_mb"):
        size(17, 1140, 100_000, 256)
    with pytest.raises(ValueError, match="at least 1000 actions"):
        size(17, 1140, None, 1)
    with pytest.raises(ValueError, match="bank_memory_mb must be a finite number > 0"):
        size(17, 1140, None, 0)
    with pytest.raises(ValueError, match="bank_size"):
        size(17, 1140, 0, 256)
    with pytest.raises(ValueError, match="bank_size=500 is smaller than the 1000 samples"):
        size(17, 1140, 500, 256)
    # only the requests a smaller basis could meet are a BankTooLargeError, with the number of actions they need
    with pytest.raises(BankTooLargeError) as too_large:
        size(17, 1140, 100_000, 256)
    assert too_large.value.needed == 100_000
    with pytest.raises(BankTooLargeError) as too_small_budget:
        size(17, 1140, None, 1)
    assert too_small_budget.value.needed == 1000
    for request in ((None, 0), (0, 256), (500, 256), (500, 1)):  # a bad budget or bank_size: no basis fixes these
        with pytest.raises(ValueError) as other:
            size(17, 1140, *request)
        assert not isinstance(other.value, BankTooLargeError)


def test_too_large_a_basis_for_the_budget_fails_before_allocating():
    with pytest.raises(ValueError, match="raise bank_memory_mb"):
        make_policy(rank=3, bank_size=None, bank_memory_mb=0.01)


def test_bank_draws_are_uniform_actions_with_their_features():
    basis = FourierBasis(2, 2)
    bank = ActionBank(basis, 5000)
    actions, features = bank.sample(300)
    assert actions.shape == (300, 2) and features.shape == (300, basis.n_features)
    th.testing.assert_close(features, basis(actions))
    assert bank.actions.min() >= -1 and bank.actions.max() <= 1
    assert abs(bank.actions.mean().item()) < 0.05
    more_actions, more_features = bank.sample(6000)  # more than the bank holds: drawn with replacement
    th.testing.assert_close(more_features, basis(more_actions))
    assert bank.state_dict() == {}


def test_without_the_bank_candidates_are_fresh_uniform_actions_with_recomputed_features():
    th.manual_seed(0)
    policy = make_policy(use_action_bank=False, rank=3, bank_size=None, bank_memory_mb=0.01)  # no bank: no budget check
    assert policy.bank is None
    actions, features = policy.sample_candidates(2000)
    assert actions.shape == (2000, 3) and actions.min() >= -1 and actions.max() <= 1
    assert abs(actions.mean().item()) < 0.05
    th.testing.assert_close(features, policy.basis(actions))
    again, _ = policy.sample_candidates(2000)
    assert not th.equal(actions, again)
    assert policy.predict(np.zeros(11, dtype=np.float32))[0].shape == (3,)
    assert policy._get_constructor_parameters()["use_action_bank"] is False
    with pytest.raises(ValueError, match="use_action_bank must be True or False"):
        make_policy(use_action_bank="no")
    with pytest.raises(ValueError, match="no bank to size"):
        make_policy(use_action_bank=False, bank_size=5000)


def test_ensemble_members_are_independent_linear_layers():
    th.manual_seed(0)
    layer = EnsembleLinear(3, 5, 4)
    inputs = th.randn(3, 8, 5)
    outputs = layer(inputs)
    for member in range(3):
        expected = inputs[member] @ layer.weight[member] + layer.bias[member]
        th.testing.assert_close(outputs[member], expected)
        th.testing.assert_close(layer.member_forward(inputs[member], member), expected)
    mlp = EnsembleMLP(2, 5, 3, [16], th.nn.Tanh)
    x = th.randn(8, 5)
    th.testing.assert_close(mlp(x.expand(2, 8, 5))[1], mlp.member_forward(x, 1))
    # nn.Linear's init range
    assert layer.weight.abs().max() <= 1 / np.sqrt(5)


def test_each_critic_has_its_own_extractor_unless_shared():
    assert len(make_policy(n_critics=2).q_net.features_extractors) == 2
    assert len(make_policy(n_critics=2, share_features_extractor=True).q_net.features_extractors) == 1


def test_adam_is_fused_by_default_and_user_choice_wins():
    assert make_policy().optimizer.defaults["fused"] is True
    assert not make_policy(optimizer_kwargs=dict(foreach=False)).optimizer.defaults.get("fused")


def test_basis_instance_and_scale_power():
    policy = make_policy(basis=FourierBasis(3, 2))
    assert isinstance(policy.basis, FourierBasis) and policy.basis.n_features == 20
    assert make_policy(scale_power=1.0).basis.scale_power == 1.0
    with pytest.raises(ValueError, match="scale_power"):
        make_policy(basis=FourierBasis(3, 2), scale_power=1.0)


def test_policy_rejects_bad_arguments():
    with pytest.raises(ValueError, match="Unknown basis"):
        make_policy(basis="hermite")
    with pytest.raises(ValueError, match="rank"):
        make_policy(rank=0)
    with pytest.raises(ValueError, match="n_critics"):
        make_policy(n_critics=0)


def test_an_oversized_basis_is_rejected_from_its_feature_count_before_anything_is_built(monkeypatch):
    from sb3_qfunctional.common import bases

    def not_built(*_args, **_kwargs):
        raise AssertionError("a basis was built before its size was checked")

    # Rank 8 in 17 dimensions (Humanoid): C(25, 8) = 1,081,575 features, 62 bank entries in 256 MiB
    monkeypatch.setattr(bases, "total_degree_multi_indices", not_built)
    monkeypatch.setattr(bases.ProductBasis, "_derivative_terms", not_built)
    start = time.perf_counter()
    with pytest.raises(ValueError, match="LegendreBasis\\(rank=8\\) has 1081575 features per action"):
        QFunctionalTD3("QFPolicy", QuadraticBandit(action_dim=17), policy_kwargs=dict(rank=8, interaction_order=None))
    with pytest.raises(ValueError, match="1081575 features per action"):
        QFunctionalPolicy(OBS_SPACE, spaces.Box(-1, 1, (17,)), ConstantSchedule(1e-3), rank=8, interaction_order=None)
    assert time.perf_counter() - start < 5  # a backstop: it used to take 75 s


def test_a_policy_that_refines_by_gradient_builds_its_derivative_table_up_front():
    assert make_policy()._get_constructor_parameters()["action_optimizer"] is None
    assert make_policy().basis._derivatives is None
    assert make_policy(action_optimizer="gradient").basis._derivatives is not None
