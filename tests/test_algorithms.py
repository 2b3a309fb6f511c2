"""SB3 conformance of QFunctional and QFunctionalTD3: everything a TD3 user does must work the same way."""

import csv
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.vec_env import VecNormalize

from sb3_qfunctional import QFunctional, QFunctionalPolicy, QFunctionalTD3
from tests.envs import QuadraticBandit, bootstrapped_value_of_table

ALGOS = [QFunctional, QFunctionalTD3]
# Small and fast: the defaults (batch 512, 10k warm-up, 1M bank) are for real runs.
FAST = dict(learning_starts=50, batch_size=32, buffer_size=2000, policy_kwargs=dict(net_arch=[32, 32], bank_size=5000))


def fast(**overrides):
    kwargs = {**FAST, **overrides}
    kwargs["policy_kwargs"] = {**FAST["policy_kwargs"], **overrides.get("policy_kwargs", {})}
    return kwargs


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("policy", ["QFPolicy", "MlpPolicy"])
def test_mlp_aliases_learn_and_predict_in_the_env_bounds(algo, policy):
    env = QuadraticBandit(low=np.array([0.0, -3.0]), high=np.array([2.0, 1.0]))
    model = algo(policy, env, seed=0, **fast())
    assert isinstance(model.policy, QFunctionalPolicy)
    model.learn(120)
    action, _ = model.predict(env.reset()[0], deterministic=True)
    assert action.shape == (2,)
    assert np.all(action >= env.action_space.low) and np.all(action <= env.action_space.high)


def test_default_hyperparameters_are_the_papers_table_2_with_the_studys_lr_and_warm_up_for_td3():
    qf = QFunctional("QFPolicy", "Pendulum-v1", policy_kwargs=dict(bank_size=5000))
    assert (qf.learning_rate, qf.learning_starts, qf.batch_size, qf.buffer_size) == (1e-4, 10_000, 512, 500_000)
    assert qf.policy.n_critics == 1
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", policy_kwargs=dict(bank_size=5000))
    assert (model.learning_rate, model.batch_size, model.tau, model.gamma) == (1e-3, 512, 0.005, 0.99)
    assert (model.buffer_size, model.learning_starts) == (500_000, 5000)
    assert (model.n_action_samples, model.n_bootstrap_samples, model.top_n) == (1000, 1000, 10)
    assert model.exploration_noise == 0.05
    assert isinstance(model.action_noise, NormalActionNoise)
    np.testing.assert_allclose(model.action_noise._sigma, [0.05])
    policy = model.policy
    assert (policy.basis.name, policy.basis.rank, policy.net_arch, policy.activation_fn) == (
        "legendre",
        3,
        [256, 256],
        th.nn.Tanh,
    )
    assert policy.n_critics == 2


def test_the_defaults_are_the_policys_basis_and_uniform_candidates_and_warm_up():
    for algo in ALGOS:
        model = algo("QFPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs=dict(bank_size=1000))
        assert (model.policy.basis.name, model.policy.sample_distribution, model.warmup_distribution) == (
            "legendre",
            "uniform",
            "uniform",
        )
        assert model.policy_kwargs == {"bank_size": 1000}  # stored and saved as the user gave them


@pytest.mark.parametrize(("n_bootstrap_samples", "expected"), [(1000, 10), (50, 1), (250, 2)])
def test_default_top_n_is_one_percent_of_the_bootstrap_samples(n_bootstrap_samples, expected):
    model = QFunctionalTD3("QFPolicy", QuadraticBandit(), n_bootstrap_samples=n_bootstrap_samples, **fast())
    assert model.top_n == expected


def test_any_number_of_critics_trains_and_td3_takes_the_min_over_all():
    model = QFunctionalTD3("QFPolicy", QuadraticBandit(), top_n=1, **fast(policy_kwargs=dict(n_critics=3)))
    assert model.policy.n_critics == 3
    q = th.tensor([[[1.0, 5.0, 3.0]], [[2.0, 4.0, 0.0]], [[3.0, 6.0, 2.0]]])  # [3 critics, 1 state, 3 samples]
    assert bootstrapped_value_of_table(model, q).item() == 4.0  # min over critics: [1, 4, 0]; max: 4
    model.learn(80)


def test_targets_max_for_qfunctional_and_min_then_top_n_mean_for_td3():
    q = th.tensor([[[0.0, 9.0, 4.0, 7.0]], [[1.0, 8.0, 5.0, 1.0]]])  # [2 critics, 1 state, 4 samples]
    qf = QFunctional("QFPolicy", QuadraticBandit(), n_bootstrap_samples=4, **fast())
    assert bootstrapped_value_of_table(qf, q[:1]).item() == 9.0
    td3 = QFunctionalTD3("QFPolicy", QuadraticBandit(), n_bootstrap_samples=4, top_n=2, **fast())
    assert bootstrapped_value_of_table(td3, q).item() == pytest.approx((8.0 + 4.0) / 2)  # min: [0, 8, 4, 1]; top-2 mean


def test_train_logs_loss_and_q_statistics(tmp_path):
    model = QFunctionalTD3("QFPolicy", QuadraticBandit(), **fast())
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(200, log_interval=1)
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    logged = {key for row in rows for key, value in row.items() if value != ""}
    assert {"train/critic_loss", "train/q_mean", "train/target_q_mean", "train/n_updates"} <= logged


def test_training_reduces_the_critic_loss_on_a_fixed_batch():
    model = QFunctional("QFPolicy", QuadraticBandit(), learning_rate=1e-3, gamma=0.0, **fast())
    model.learn(100)
    data = model.replay_buffer.sample(32)

    def loss():
        with th.no_grad():
            q = model.policy.evaluate_paired(model.q_net(data.observations), model.policy.basis(data.actions))
            return float(((q - data.rewards.T) ** 2).mean())

    before = loss()
    model.learn(300, reset_num_timesteps=False)
    assert loss() < before / 2


@pytest.mark.parametrize("algo", ALGOS)
def test_save_load_keeps_parameters_and_deterministic_predictions(algo, tmp_path):
    env = gym.make("Pendulum-v1")
    model = algo("QFPolicy", env, seed=1, **fast())
    model.learn(100)
    observations = np.stack([env.observation_space.sample() for _ in range(20)])
    before, _ = model.predict(observations, deterministic=True)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model", env=env)
    for (name, p), (_, q) in zip(model.policy.state_dict().items(), loaded.policy.state_dict().items(), strict=True):
        assert th.equal(p, q), name
    after, _ = loaded.predict(observations, deterministic=True)
    assert np.array_equal(before, after)
    assert np.array_equal(after, loaded.predict(observations, deterministic=True)[0])
    assert loaded.n_action_samples == model.n_action_samples
    assert loaded.policy.bank.size == model.policy.bank.size  # rebuilt from the saved settings
    assert loaded.policy.optimizer.state_dict()["state"].keys() == model.policy.optimizer.state_dict()["state"].keys()
    loaded.learn(60)  # and training resumes


def test_the_action_bank_is_not_written_to_the_zip(tmp_path):
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", **fast(policy_kwargs=dict(bank_size=200_000)))
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        size = sum(info.file_size for info in archive.infolist())
        policy_keys = th.load(archive.open("policy.pth"), weights_only=True).keys()
    bank_bytes = 200_000 * (1 + model.policy.basis.n_features) * 4
    assert size < bank_bytes / 4
    assert not any("bank" in key for key in policy_keys)


@pytest.mark.parametrize("algo", ALGOS)
def test_training_without_the_action_bank_uses_fresh_samples_and_survives_save_load(algo, tmp_path):
    model = algo("QFPolicy", "Pendulum-v1", seed=0, **fast(policy_kwargs=dict(use_action_bank=False, bank_size=None)))
    assert model.policy.bank is None
    model.learn(150)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model", env=gym.make("Pendulum-v1"))
    assert loaded.policy.bank is None and loaded.policy.use_action_bank is False
    loaded.learn(60, reset_num_timesteps=False)


def test_changing_n_action_samples_reaches_the_policy_and_survives_save_load(tmp_path):
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", n_action_samples=100, **fast())
    model.n_action_samples = 37
    assert model.policy.n_action_samples == 37 and model.policy.deterministic_candidates.shape == (37, 1)
    model.save(tmp_path / "model")
    loaded = QFunctionalTD3.load(tmp_path / "model")
    assert loaded.n_action_samples == 37 and loaded.policy.deterministic_candidates.shape == (37, 1)
    with pytest.raises(ValueError, match="n_action_samples"):
        model.n_action_samples = 0


@pytest.mark.parametrize("algo", ALGOS)
def test_vectorised_envs_with_train_freq_and_gradient_steps(algo):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = algo("QFPolicy", env, train_freq=2, gradient_steps=3, **fast())
    model.learn(200)
    assert model._n_updates > 0
    actions, _ = model.predict(env.reset(), deterministic=True)
    assert actions.shape == (2, 1)


def test_gradient_steps_minus_one_matches_the_collected_steps():
    model = QFunctionalTD3("QFPolicy", make_vec_env("Pendulum-v1", n_envs=2), train_freq=3, gradient_steps=-1, **fast())
    model.learn(150)
    assert model._n_updates > 0


def test_n_step_returns():
    from stable_baselines3.common.buffers import NStepReplayBuffer

    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", n_steps=3, **fast())
    assert isinstance(model.replay_buffer, NStepReplayBuffer)
    model.learn(150)


def test_her_with_multi_input_policy_on_a_goal_env():
    env = BitFlippingEnv(n_bits=4, continuous=True, max_steps=4)
    model = QFunctionalTD3(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="future"),
        **fast(learning_starts=40),
    )
    model.learn(150)
    obs, _ = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4,)


def test_dict_observations_without_her():
    model = QFunctional("MultiInputPolicy", BitFlippingEnv(n_bits=3, continuous=True, max_steps=3), **fast())
    model.learn(100)


def test_cnn_policy_on_image_observations():
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=False)
    model = QFunctionalTD3(
        "CnnPolicy", env, **fast(batch_size=8, buffer_size=300, policy_kwargs=dict(share_features_extractor=True))
    )
    model.learn(70)
    assert len(model.policy.q_net.features_extractors) == 1
    assert type(model.policy.q_net.features_extractors[0]).__name__ == "NatureCNN"


def test_vec_normalize(tmp_path):
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1), norm_obs=True, norm_reward=True)
    model = QFunctionalTD3("QFPolicy", env, **fast())
    model.learn(120)
    env.save(tmp_path / "vecnormalize.pkl")
    model.save(tmp_path / "model")
    loaded_env = VecNormalize.load(tmp_path / "vecnormalize.pkl", make_vec_env("Pendulum-v1", n_envs=1))
    QFunctionalTD3.load(tmp_path / "model", env=loaded_env).learn(60)


def test_replay_buffer_save_load_and_resume(tmp_path):
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", **fast())
    model.learn(150)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = QFunctionalTD3.load(tmp_path / "model", env=make_vec_env("Pendulum-v1"))
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert loaded.replay_buffer.size() == model.replay_buffer.size() == 150
    assert np.array_equal(loaded.replay_buffer.observations, model.replay_buffer.observations)
    loaded.learn(50, reset_num_timesteps=False)
    assert loaded.num_timesteps == 200


def test_callbacks_evaluate_policy_tensorboard_progress_bar_and_set_env(tmp_path):
    eval_env = gym.make("Pendulum-v1")
    eval_callback = EvalCallback(eval_env, eval_freq=50, n_eval_episodes=1, log_path=str(tmp_path / "eval"))
    checkpoint = CheckpointCallback(save_freq=50, save_path=str(tmp_path / "checkpoints"))
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", tensorboard_log=str(tmp_path / "tb"), **fast())
    model.learn(100, callback=[eval_callback, checkpoint], progress_bar=True)
    assert (tmp_path / "eval" / "evaluations.npz").exists()
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["rl_model_100_steps.zip", "rl_model_50_steps.zip"]
    assert any((tmp_path / "tb").rglob("events.out.tfevents.*"))
    mean_reward, _ = evaluate_policy(model, eval_env, n_eval_episodes=1)
    assert np.isfinite(mean_reward)
    model.set_env(make_vec_env("Pendulum-v1", n_envs=1))
    model.learn(60)


def test_user_action_noise_replaces_the_default_and_zero_turns_it_off():
    noise = OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.3 * np.ones(1))
    assert QFunctionalTD3("QFPolicy", "Pendulum-v1", action_noise=noise, **fast()).action_noise is noise
    assert QFunctionalTD3("QFPolicy", "Pendulum-v1", exploration_noise=0.0, **fast()).action_noise is None
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", exploration_noise=0.2, **fast())
    np.testing.assert_allclose(model.action_noise._sigma, [0.2])


def test_user_policy_kwargs_are_not_modified():
    policy_kwargs = dict(net_arch=[16], bank_size=3000)
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", policy_kwargs=policy_kwargs, learning_starts=10)
    assert policy_kwargs == dict(net_arch=[16], bank_size=3000)
    assert "n_action_samples" not in model.policy_kwargs


class TestBadInput:
    @pytest.mark.parametrize("algo", ALGOS)
    def test_discrete_action_space_is_named_in_the_error(self, algo):
        with pytest.raises(ValueError, match=r"need a gymnasium.spaces.Box, got Discrete\(2\)"):
            algo("QFPolicy", "CartPole-v1")

    def test_infinite_bounds_are_rejected(self):
        with pytest.raises(ValueError, match="must be finite"):
            QFunctionalTD3("QFPolicy", QuadraticBandit(low=-np.inf, high=np.inf))

    def test_unknown_basis_lists_the_valid_ones(self):
        with pytest.raises(ValueError, match=r"\['fourier', 'legendre', 'polynomial'\]"):
            QFunctionalTD3("QFPolicy", "Pendulum-v1", policy_kwargs=dict(basis="wavelet"))

    def test_rank_below_one(self):
        with pytest.raises(ValueError, match="rank must be a positive integer, got 0"):
            QFunctional("QFPolicy", "Pendulum-v1", policy_kwargs=dict(rank=0))

    @pytest.mark.parametrize("top_n", [0, -3, 1001, 2.5])
    def test_top_n_out_of_range(self, top_n):
        with pytest.raises(ValueError, match="top_n"):
            QFunctionalTD3("QFPolicy", "Pendulum-v1", top_n=top_n)

    @pytest.mark.parametrize("name", ["n_action_samples", "n_bootstrap_samples"])
    @pytest.mark.parametrize("value", [0, -1, 1.5])
    @pytest.mark.parametrize("algo", ALGOS)
    def test_non_positive_sample_counts(self, algo, name, value):
        with pytest.raises(ValueError, match=name):
            algo("QFPolicy", "Pendulum-v1", **{name: value})

    def test_negative_exploration_noise(self):
        with pytest.raises(ValueError, match="exploration_noise"):
            QFunctional("QFPolicy", "Pendulum-v1", exploration_noise=-0.1)

    def test_basis_too_large_for_the_memory_budget_fails_before_the_replay_buffer_is_built(self, monkeypatch):
        import stable_baselines3.common.off_policy_algorithm as off_policy_algorithm

        def no_buffer(*args, **kwargs):
            raise AssertionError("the replay buffer was built before the basis was checked")

        monkeypatch.setattr(off_policy_algorithm.OffPolicyAlgorithm, "_setup_model", no_buffer)
        env = QuadraticBandit(action_dim=17)  # the whole basis: 1140 features at rank 3
        with pytest.raises(ValueError, match="raise bank_memory_mb"):
            QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(bank_memory_mb=1, interaction_order=None))
        with pytest.raises(ValueError, match="more than bank_memory_mb"):
            QFunctionalTD3("QFPolicy", env, policy_kwargs=dict(bank_size=10**6))

    @pytest.mark.parametrize(
        ("policy_kwargs", "match"),
        [
            (dict(net_arch="256"), "net_arch must be a list"),  # (the dict(pi, qf) form is accepted: test_critic_options)
            (dict(net_arch=[64, 0]), "net_arch layer size"),
            (dict(activation_fn="tanh"), "activation_fn must be an nn.Module class"),
            (dict(bank_memory_mb="big"), "bank_memory_mb must be a finite number > 0"),
            (dict(bank_memory_mb=float("inf")), "bank_memory_mb must be a finite number > 0"),
            (dict(scale_power="2"), "scale_power must be a finite number >= 0"),
            (dict(rank=True), "rank"),
        ],
    )
    def test_bad_policy_kwargs_are_clear_errors(self, policy_kwargs, match):
        with pytest.raises(ValueError, match=match):
            QFunctionalTD3("QFPolicy", "Pendulum-v1", policy_kwargs=policy_kwargs)

    def test_numpy_integers_are_accepted(self):
        model = QFunctionalTD3("QFPolicy", "Pendulum-v1", top_n=np.int64(5), **fast(policy_kwargs=dict(rank=np.int64(2))))
        assert model.policy.basis.rank == 2 and model.top_n == 5

    def test_n_action_samples_belongs_to_the_algorithm(self):
        with pytest.raises(ValueError, match="n_action_samples is set by the algorithm"):
            QFunctional("QFPolicy", "Pendulum-v1", policy_kwargs=dict(n_action_samples=10))

    def test_q_values_with_wrong_action_dimension(self):
        model = QFunctional("QFPolicy", "Pendulum-v1", **fast())
        with pytest.raises(ValueError, match=r"\[B, 1\]"):
            model.policy.q_values(th.zeros(4, 3), th.zeros(4, 2))


def test_train_command_trains_saves_and_evaluates(tmp_path, capsys):
    from sb3_qfunctional.train import main

    arguments = ["--env", "Pendulum-v1", "--timesteps", "300", "--learning-starts", "100", "--eval-freq", "150"]
    mean_return = main([*arguments, "--eval-episodes", "1", "--save-path", str(tmp_path), "--no-progress-bar"])
    assert np.isfinite(mean_return)
    assert (tmp_path / "final_model.zip").exists() and (tmp_path / "best_model.zip").exists()
    assert "deterministic return over 1 episodes" in capsys.readouterr().out
    assert QFunctionalTD3.load(tmp_path / "final_model").num_timesteps == 300


def test_policy_level_sample_count_change_is_saved_and_loaded(tmp_path):
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", n_action_samples=100, **fast())
    model.policy.set_n_action_samples(23)  # directly on the policy, bypassing the algorithm
    assert model.n_action_samples == 23
    observations = np.zeros((4, 3), dtype=np.float32)
    before = model.predict(observations, deterministic=True)[0]
    model.save(tmp_path / "model")
    loaded = QFunctionalTD3.load(tmp_path / "model")
    assert loaded.n_action_samples == 23
    assert np.array_equal(loaded.predict(observations, deterministic=True)[0], before)


def test_load_applies_an_n_action_samples_keyword(tmp_path):
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", n_action_samples=100, **fast())
    model.save(tmp_path / "model")
    loaded = QFunctionalTD3.load(tmp_path / "model", n_action_samples=250)
    assert loaded.n_action_samples == 250 and loaded.policy.deterministic_candidates.shape == (250, 1)


def test_load_checks_top_n_against_new_bootstrap_samples(tmp_path):
    """A top_n that no longer fits load()'s n_bootstrap_samples is a clear error at load, not a crash in the update."""
    QFunctionalTD3("QFPolicy", "Pendulum-v1", n_bootstrap_samples=100, top_n=10, **fast()).save(tmp_path / "model")
    with pytest.raises(ValueError, match=r"top_n=10 cannot exceed n_bootstrap_samples=5"):
        QFunctionalTD3.load(tmp_path / "model", n_bootstrap_samples=5)
    loaded = QFunctionalTD3.load(tmp_path / "model", n_bootstrap_samples=5, top_n=2)
    assert (loaded.n_bootstrap_samples, loaded.top_n) == (5, 2)


def test_a_saved_high_dimensional_model_loads_with_its_env(tmp_path):
    # The whole rank-2 basis in 80 action dimensions fits the budget; at rank 3 it would not: load must not re-check it.
    env = QuadraticBandit(action_dim=80)
    model = QFunctional("QFPolicy", env, **fast(policy_kwargs=dict(rank=2, bank_size=None, interaction_order=None)))
    model.save(tmp_path / "model")
    loaded = QFunctional.load(tmp_path / "model", env=env)
    assert loaded.policy.basis.rank == 2


@pytest.mark.parametrize("algo", ALGOS)
def test_the_tensorboard_run_is_named_after_the_algorithm_as_in_sb3(algo, tmp_path):
    model = algo("QFPolicy", QuadraticBandit(), tensorboard_log=str(tmp_path), **fast())
    model.learn(10)
    assert [path.name for path in tmp_path.iterdir()] == [f"{algo.__name__}_1"]  # as TD3's "TD3_1"
