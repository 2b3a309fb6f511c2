"""``compile_update=True``: the TD loss of an update compiled with ``torch.compile`` trains exactly as the eager one."""

import copy
import json
import zipfile

import numpy as np
import pytest
import torch as th
from torch._dynamo.utils import counters

from sb3_qfunctional import QFunctional, QFunctionalTD3
from tests.envs import QuadraticBandit

FAST = dict(learning_starts=50, batch_size=32, buffer_size=2000, n_action_samples=200, n_bootstrap_samples=200)
POLICY = dict(net_arch=[32, 32], bank_size=5000)


def velocity_limit(actions, observations):
    """A state-dependent constraint ([B, K]): |a_0| <= 0.5 + |s_0| (masked candidates, hence graph breaks)."""
    return actions[:, 0].abs().unsqueeze(0) <= 0.5 + observations[:, :1].abs()


SETTINGS = {
    "QFunctionalTD3": (QFunctionalTD3, {}),
    "QFunctional": (QFunctional, {}),
    "soft, learned temperature": (QFunctionalTD3, dict(ent_coef="auto")),
    "CrossQ critic": (QFunctionalTD3, dict(target_network=False, policy_kwargs=dict(POLICY, normalization="batch_renorm"))),
    "n-step returns": (QFunctionalTD3, dict(n_steps=3)),
    "state-dependent constraint": (QFunctional, dict(action_constraint=velocity_limit)),
}


def build(algo, settings, compile_update, seed=0):
    kwargs = {**FAST, "policy_kwargs": POLICY, **settings}
    return algo("QFPolicy", QuadraticBandit(), seed=seed, compile_update=compile_update, **kwargs)


@pytest.mark.parametrize("name", list(SETTINGS))
def test_a_compiled_update_computes_the_eager_loss_and_gradients(name):
    algo, settings = SETTINGS[name]
    th._dynamo.reset()  # nothing compiled by an earlier test in this process is reused
    compiled_before = counters["stats"]["unique_graphs"]
    first = build(algo, settings, compile_update=True)
    first.learn(100)  # 50 updates through the compiled loss
    assert counters["stats"]["unique_graphs"] > compiled_before  # it did compile
    # A second model of the same shape reuses the compiled graph, which must read this model's own parameters.
    model = build(algo, settings, compile_update=True, seed=1)
    model.learn(100)
    assert model._critic_loss_function != model._critic_loss
    # One batch, through the eager and the compiled loss from the same state. (Comparing the weights after several
    # Adam steps would not do: Adam's step is about lr wherever a gradient is near zero, whatever its rounding.)
    model.policy.set_training_mode(True)
    th.manual_seed(1)
    np.random.seed(1)  # the replay buffer samples with numpy
    replay_data = model.replay_buffer.sample(32)
    discounts = replay_data.discounts if replay_data.discounts is not None else model.gamma
    candidates = model.policy.sample_candidates(model.n_bootstrap_samples)
    next_observations = model.policy.constraint_observations(replay_data.next_observations)
    state = copy.deepcopy(model.policy.state_dict())  # batch renorm updates its statistics on each call
    results = {}
    for label, function in (("eager", model._critic_loss), ("compiled", model._critic_loss_function)):
        model.policy.load_state_dict(state)
        model.policy.optimizer.zero_grad()
        feasible_counts = []
        loss, _, current, target = function(
            replay_data, discounts, model._current_temperature(), candidates, next_observations, feasible_counts
        )
        loss.backward()
        gradients = [parameter.grad.clone() for parameter in model.q_net.parameters() if parameter.grad is not None]
        results[label] = (loss.detach(), current.detach(), target, gradients, feasible_counts)
    eager, compiled = results["eager"], results["compiled"]
    # Float32 rounding only: the compiler fuses reductions (batch renorm's variance) in another order.
    for index, what in enumerate(["loss", "current Q-values", "targets"]):
        scale = float(eager[index].abs().max())
        th.testing.assert_close(
            compiled[index], eager[index], rtol=1e-4, atol=1e-5 * scale, msg=lambda text, what=what: f"{what}: {text}"
        )
    # Relative to the largest gradient: under batch renorm, the linear biases before a normalisation have a gradient
    # of exactly zero in exact arithmetic, so theirs are rounding noise in both.
    assert eager[3] and len(compiled[3]) == len(eager[3])
    gradient_scale = max(float(gradient.abs().max()) for gradient in eager[3])
    for compiled_gradient, eager_gradient in zip(compiled[3], eager[3], strict=True):
        th.testing.assert_close(compiled_gradient, eager_gradient, rtol=1e-3, atol=1e-4 * gradient_scale)
    assert len(compiled[4]) == len(eager[4]) == (1 if "constraint" in name else 0)
    for compiled_count, eager_count in zip(compiled[4], eager[4], strict=True):
        th.testing.assert_close(compiled_count, eager_count)


def test_the_option_is_saved_and_the_compiled_function_is_not(tmp_path):
    model = build(QFunctionalTD3, {}, compile_update=True)
    model.learn(60)
    model.save(tmp_path / "model")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        data = json.loads(archive.read("data"))
    assert data["compile_update"] is True and "_critic_loss_function" not in data
    loaded = QFunctionalTD3.load(tmp_path / "model", env=QuadraticBandit())
    assert loaded.compile_update is True and loaded._critic_loss_function != loaded._critic_loss
    loaded.learn(20, reset_num_timesteps=False)
    eager = QFunctionalTD3.load(tmp_path / "model", env=QuadraticBandit(), compile_update=False)
    assert eager._critic_loss_function == eager._critic_loss  # turned off for a continued run


def test_compile_update_must_be_a_bool():
    with pytest.raises(ValueError, match="compile_update must be True or False"):
        QFunctionalTD3("QFPolicy", QuadraticBandit(), compile_update="yes", **FAST)  # type: ignore[arg-type]


def test_a_missing_cpp_compiler_is_a_clear_error(tmp_path, monkeypatch):
    from torch._inductor import config

    th._dynamo.reset()
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "inductor"))  # nothing cached: it must compile
    monkeypatch.setattr(config, "fx_graph_cache", False)
    monkeypatch.setattr(config.cpp, "cxx", (str(tmp_path / "no-such-c++"),))
    model = build(QFunctionalTD3, {}, compile_update=True)
    try:
        with pytest.raises(RuntimeError, match=r"compile_update=True: torch.compile could not compile.*C\+\+ compiler"):
            model.learn(60)
    finally:
        th._dynamo.reset()
