"""``compile_update=True``: the TD loss of an update compiled with ``torch.compile`` trains exactly as the eager one."""

import copy
import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from torch._dynamo.utils import counters

from sb3_qfunctional import QFunctional, QFunctionalTD3
from sb3_qfunctional.common.compiled_update import compiled_critic_loss
from tests.envs import QuadraticBandit

FAST = dict(learning_starts=50, batch_size=32, buffer_size=2000, n_action_samples=200, n_bootstrap_samples=200)
POLICY = dict(net_arch=[32, 32], bank_size=5000)
ROOT = Path(__file__).resolve().parents[1]


def torque_limit(actions, observations):
    """A state-dependent constraint ([B, K]) on Pendulum: |torque| <= 0.5 + |cos(angle)| (masked candidates)."""
    return actions[:, 0].abs().unsqueeze(0) <= 0.5 + observations[:, :1].abs()


SETTINGS = {
    "QFunctionalTD3": (QFunctionalTD3, {}),
    "QFunctional": (QFunctional, {}),
    "soft, learned temperature": (QFunctionalTD3, dict(ent_coef="auto")),
    "CrossQ critic": (QFunctionalTD3, dict(target_network=False, policy_kwargs=dict(POLICY, normalization="batch_renorm"))),
    "n-step returns": (QFunctionalTD3, dict(n_steps=3)),
    "double Q-learning targets": (QFunctionalTD3, dict(double_q=True)),
    "state-dependent constraint": (QFunctional, dict(action_constraint=torque_limit)),
}


def build(algo, settings, compile_update, seed=0, env="Pendulum-v1"):
    # Pendulum never terminates (its time limit is a truncation), so the targets bootstrap from the next states.
    kwargs = {**FAST, "policy_kwargs": POLICY, **settings}
    return algo("QFPolicy", env, seed=seed, compile_update=compile_update, **kwargs)


def critic_loss_results(model, function):
    """Loss, current Q-values, targets, gradients and feasible counts of one batch through ``function``."""
    model.policy.set_training_mode(True)
    th.manual_seed(1)
    np.random.seed(1)  # the replay buffer samples with numpy
    replay_data = model.replay_buffer.sample(32)
    discounts = replay_data.discounts if replay_data.discounts is not None else model.gamma
    candidates = model.policy.sample_candidates(model.n_bootstrap_samples)
    next_observations = model.policy.constraint_observations(replay_data.next_observations)
    model.policy.optimizer.zero_grad()
    loss, _, current, target, counts = function(
        replay_data, discounts, model._current_temperature(), candidates, next_observations
    )
    loss.backward()
    gradients = [parameter.grad.clone() for parameter in model.q_net.parameters() if parameter.grad is not None]
    return loss.detach(), current.detach(), target, gradients, counts, replay_data.dones


# Each setting compiles for tens of seconds: the default run keeps the first, CI (-m slow) runs the others too.
@pytest.mark.parametrize(
    "name", [name if index == 0 else pytest.param(name, marks=pytest.mark.slow) for index, name in enumerate(SETTINGS)]
)
def test_a_compiled_update_computes_the_eager_loss_and_gradients(name):
    algo, settings = SETTINGS[name]
    th._dynamo.reset()  # nothing compiled by an earlier test in this process is reused
    compiled_before = counters["stats"]["unique_graphs"]
    first = build(algo, settings, compile_update=True)
    first.learn(100)  # 50 updates through the compiled loss
    compiled_after_first = counters["stats"]["unique_graphs"]
    assert compiled_after_first > compiled_before  # it did compile
    # A second model of the same shape reuses the compiled graphs, which must read this model's own parameters.
    model = build(algo, settings, compile_update=True, seed=1)
    model.learn(100)
    assert counters["stats"]["unique_graphs"] == compiled_after_first  # reused, not recompiled (nor per update)
    # One batch, through the eager and the compiled loss from the same state. (Comparing the weights after several
    # Adam steps would not do: Adam's step is about lr wherever a gradient is near zero, whatever its rounding.)
    state = copy.deepcopy(model.policy.state_dict())  # batch renorm updates its statistics on each call
    eager = critic_loss_results(model, model._critic_loss)
    model.policy.load_state_dict(state)
    compiled = critic_loss_results(model, lambda *args: compiled_critic_loss(type(model))(model, *args))
    assert not eager[5].any()  # no terminal next state: every target bootstraps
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
        assert (eager_count < model.n_bootstrap_samples).any()  # the constraint did mask candidates
        th.testing.assert_close(compiled_count, eager_count)


@pytest.mark.slow  # among the longest of the default run (pytest --durations)
def test_several_updates_per_call_under_a_state_dependent_constraint_compile_no_more_graphs():
    graphs = {}
    for gradient_steps in (1, 4):
        th._dynamo.reset()
        before = counters["stats"]["unique_graphs"]
        model = build(QFunctional, dict(action_constraint=torque_limit, gradient_steps=gradient_steps), compile_update=True)
        model.learn(70)
        graphs[gradient_steps] = counters["stats"]["unique_graphs"] - before
    assert graphs[4] == graphs[1] > 0  # nothing is recompiled for the second, third, fourth update of a call


def test_a_deep_copy_trains_its_own_networks():
    model = build(QFunctionalTD3, {}, compile_update=True)
    model.learn(60)
    twin = copy.deepcopy(model)
    before = {key: value.clone() for key, value in model.policy.state_dict().items()}
    twin.train(gradient_steps=3, batch_size=32)
    after = model.policy.state_dict()
    assert all(th.equal(before[key], after[key]) for key in before)  # the original is untouched
    key = "q_net.coefficient_net.layers.0.weight"
    assert not th.equal(twin.policy.state_dict()[key], before[key])  # and the copy trained its own


def test_the_option_is_saved_and_nothing_compiled_is(tmp_path):
    model = build(QFunctionalTD3, {}, compile_update=True, env=QuadraticBandit())
    model.learn(60)
    model.save(tmp_path / "model")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        data = json.loads(archive.read("data"))
    assert data["compile_update"] is True
    loaded = QFunctionalTD3.load(tmp_path / "model", env=QuadraticBandit())
    assert loaded.compile_update is True
    loaded.learn(20, reset_num_timesteps=False)
    eager = QFunctionalTD3.load(tmp_path / "model", env=QuadraticBandit(), compile_update=False)
    assert eager.compile_update is False  # turned off for a continued run


def test_compile_update_must_be_a_bool(tmp_path):
    with pytest.raises(ValueError, match="compile_update must be True or False"):
        QFunctionalTD3("QFPolicy", QuadraticBandit(), compile_update="yes", **FAST)  # type: ignore[arg-type]
    QFunctionalTD3("QFPolicy", QuadraticBandit(), **FAST).save(tmp_path / "model")
    with pytest.raises(ValueError, match="compile_update must be True or False"):
        QFunctionalTD3.load(tmp_path / "model", compile_update="yes")


MISSING_COMPILER = """
import torch as th
from torch._inductor import config
from sb3_qfunctional import QFunctionalTD3
from tests.envs import QuadraticBandit

config.fx_graph_cache = False
config.cpp.cxx = ({compiler!r},)
model = QFunctionalTD3("QFPolicy", QuadraticBandit(), compile_update=True, policy_kwargs={policy!r}, **{fast!r})
try:
    model.learn(60)
except RuntimeError as error:
    print("RuntimeError:", error)
"""


def test_a_missing_cpp_compiler_is_a_clear_error(tmp_path):
    # In a process of its own: torch caches its checks of the compiler and the CPU for the rest of a process.
    script = MISSING_COMPILER.format(compiler=str(tmp_path / "no-such-c++"), policy=POLICY, fast=FAST)
    environment = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "inductor")}  # nothing cached
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=environment, cwd=ROOT, timeout=600
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert re.search(r"RuntimeError: compile_update=True: torch.compile could not compile.*C\+\+ compiler", result.stdout)
    assert "compile_update=False" in result.stdout


def test_pendulum_is_the_non_terminal_env_these_tests_assume():
    assert gym.spec("Pendulum-v1").max_episode_steps == 200  # a truncation, which SB3 does not store as a done
