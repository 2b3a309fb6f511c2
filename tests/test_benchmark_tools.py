"""The measurement scripts (speed, policy quality, the sampling sweep, the basis and rank sweeps, action optimizers,
critic diagnostics, the bandit, throughput, edge bias, basis cost, the update profile): their smoke modes write their
results files, with the expected columns."""

from pathlib import Path

import numpy as np
import pytest
import torch as th
from torch import nn

from benchmarks import (
    action_optimizers,
    bandit,
    common,
    critic_diagnostics,
    edge_bias,
    policy_quality,
    sampling_sweep,
    speed,
    sweeps,
    throughput,
)
from sb3_qfunctional import QFunctionalTD3
from sb3_qfunctional.compare.runs import Run, Variant, run_all
from sb3_qfunctional.envs.bandit import optimal_soft_policy
from tests.results_files import read_csv


@pytest.fixture(scope="module")
def shared_logs(tmp_path_factory) -> Path:
    """One log folder for the scripts that train agents, so a later script can reuse an earlier one's runs."""
    return tmp_path_factory.mktemp("logs")


def test_speed_smoke_times_every_configuration(tmp_path):
    report = speed.main(["--smoke", "--output-dir", str(tmp_path)])
    rows = read_csv(tmp_path / "speed.csv")
    assert list(rows[0]) == speed.CSV_COLUMNS.split(",")
    # 2 k values x (the standard critic + 3 bases x 2 ranks x 2 samplings x 2 feature sources)
    assert len(rows) == 2 * (1 + 3 * 2 * 2 * 2)
    assert all(row["status"] == "ok" and float(row["ms_per_round"]) > 0 and int(row["rounds"]) >= 1 for row in rows)
    assert all(float(row["peak_mb"]) > 0 for row in rows)
    assert {row["sampling"] for row in rows} == {"shared", "per state"}
    text = report.read_text()
    assert "Command: `python -m benchmarks.speed --smoke" in text and "speedup over the standard critic" in text
    assert (tmp_path / "speed.png").stat().st_size > 10_000
    (tmp_path / "speed.png").unlink()
    again = speed.main(["--report-only", "--reference-k", "10", "--output-dir", str(tmp_path)]).read_text()  # timing nothing
    assert again.splitlines()[:3] == text.splitlines()[:3]  # the timing run's command
    assert again.count("\n| legendre |") == 2 and (tmp_path / "speed.png").exists()


def test_speed_reports_what_exceeds_the_memory_budget_instead_of_running_it(tmp_path):
    speed.main(["--smoke", "--memory-budget-gb", "2e-4", "--bases", "legendre", "--output-dir", str(tmp_path)])
    rows = read_csv(tmp_path / "speed.csv")
    standard = [row for row in rows if row["method"] == "standard critic"]
    assert standard[0]["status"] == "ok"  # k = 1: about 50 kB for 16 states
    assert "over the 0.0002 GB memory budget" in standard[1]["status"] and standard[1]["rounds"] == "0"


def test_peak_memory_counts_new_tensors_and_not_views_of_existing_ones():
    existing = th.zeros(1000, 100)
    assert speed.peak_memory_mb(lambda: existing[:10]) == 0
    megabyte = speed.peak_memory_mb(lambda: th.ones(2**18) + 1)  # 1 MiB input, 1 MiB result
    assert megabyte == pytest.approx(2.0)


@pytest.mark.slow  # trains agents for the script
def test_policy_quality_smoke(shared_logs, tmp_path):
    report = policy_quality.main(["--smoke", "--log-folder", str(shared_logs), "--output-dir", str(tmp_path)])
    rows = read_csv(tmp_path / "policy_quality_Pendulum-v1_300.csv")
    assert list(rows[0]) == policy_quality.CSV_COLUMNS.split(",")
    assert {row["algo"] for row in rows} == {"ddpg", "td3", "qfunctional"} and len(rows) == 3 * 20
    assert all(0 <= float(row["fraction_below"]) <= 1 for row in rows)
    # a Q-functional picks the best of 1000 samples under its own critic: it beats nearly all random actions
    q_functional = [float(row["fraction_below"]) for row in rows if row["algo"] == "qfunctional"]
    assert min(q_functional) > 0.9
    text = report.read_text()
    assert "| qfunctional | 1 |" in text and "3 runs trained by this call" in text
    # TD3 is judged at its actor's own output, in the [-1, 1] scale its critic was trained in
    td3 = Run(Variant("td3", "td3"), 0, shared_logs / "Pendulum-v1_300" / "td3_seed0").load_model("Pendulum-v1")
    obs = th.as_tensor(common.collect_states(td3, "Pendulum-v1", 8, seed=0))
    with th.no_grad():
        direct = td3.critic.q1_forward(obs, td3.actor(obs)).squeeze(-1)
        chosen = th.as_tensor(td3.policy.scale_action(td3.predict(obs.numpy(), deterministic=True)[0]))
        th.testing.assert_close(common.q_paired(td3, obs, chosen), direct)
        th.testing.assert_close(common.q_shared(td3, obs, chosen[:3])[:3].diagonal(), direct[:3])
    with pytest.raises(SystemExit):
        policy_quality.main(["--smoke", "--chunk", "0"])
    assert (tmp_path / "policy_quality_Pendulum-v1_300.png").stat().st_size > 10_000


def test_sampling_sweep_smoke_reuses_the_trained_agent(shared_logs, tmp_path):
    if not (shared_logs / "Pendulum-v1_300" / "qfunctional_seed0" / "run.json").exists():
        policy_quality.main(
            ["--smoke", "--algos", "qfunctional", "--log-folder", str(shared_logs), "--output-dir", str(tmp_path)]
        )
    arguments = ["--smoke", "--algo", "qfunctional", "--log-folder", str(shared_logs), "--output-dir", str(tmp_path)]
    report = sampling_sweep.main(arguments)
    rows = read_csv(tmp_path / "sampling_sweep_Pendulum-v1_300.csv")
    assert list(rows[0]) == sampling_sweep.CSV_COLUMNS.split(",")
    assert [row["n_action_samples"] for row in rows] == ["1", "10"]
    assert all(-2000 < float(row["return"]) <= 0 for row in rows)  # Pendulum's own (unclipped) returns
    assert all(row["fixed_states_mean_q"] not in ("", "nan") for row in rows)
    text = report.read_text()
    assert "0 runs trained by this call, 1 reused" in text
    assert "| 1 |" in text and "| 10 |" in text
    assert (tmp_path / "sampling_sweep_Pendulum-v1_300.png").stat().st_size > 10_000


@pytest.mark.slow  # seven training runs; test_sweeps_only_trains_the_listed_variants_... runs the script's smoke mode
def test_sweeps_smoke_trains_each_variant_once(tmp_path):
    report = sweeps.main(["--smoke", "--log-folder", str(tmp_path / "logs"), "--output-dir", str(tmp_path)])
    rows = read_csv(tmp_path / "sweeps_Pendulum-v1_300.csv")
    assert list(rows[0]) == sweeps.CSV_COLUMNS.split(",")
    labels = {row["variant"] for row in rows}
    expected = {f"legendre_rank{r}" for r in (1, 2, 3, 4)} | {"polynomial_rank3", "fourier_rank3", "legendre_rank3_recomputed"}
    assert labels == expected
    text = report.read_text()
    assert "7 runs trained by this call" in text and "not run yet" not in text
    assert text.count("| legendre_rank3 | 1 |") == 3  # the YAML setting is in every sweep, trained once
    config = (tmp_path / "logs" / "Pendulum-v1_300" / "legendre_rank3_recomputed_seed0" / "run.json").read_text()
    assert "use_action_bank=False" in config
    assert (tmp_path / "sweeps_Pendulum-v1_300.png").stat().st_size > 10_000


@pytest.mark.slow  # two compare runs; run reuse is covered by the archive test
def test_the_sweeps_baseline_reuses_the_compare_tools_qfunctional_td3_run(tmp_path):
    smoke = dict(env_id="Pendulum-v1", seeds=1, steps=300, eval_freq=100, eval_episodes=1, log_folder=tmp_path)
    compared = run_all(
        variants=[Variant(sweeps.ALGO, sweeps.ALGO, ("learning_starts:100", "batch_size:32"), hyperparams="paper")], **smoke
    )[0]
    assert compared.finished and not compared.reused
    arguments = ["--smoke", "--sweeps", "bank", "--log-folder", str(tmp_path), "--output-dir", str(tmp_path)]
    text = sweeps.main(arguments).read_text()
    assert "1 run trained by this call, 1 reused" in text  # only legendre_rank3_recomputed was trained
    assert "2 training processes at a time, 1 torch thread each;" in text  # (--jobs 2, one thread each)
    assert sorted(path.name for path in (tmp_path / "Pendulum-v1_300").glob("*_seed0")) == [
        "legendre_rank3_recomputed_seed0",
        "qfunctional_td3_seed0",
    ]


def test_sweeps_plot_keeps_each_variants_colour_in_every_panel(tmp_path, monkeypatch):
    figures = []
    monkeypatch.setattr(sweeps, "save_figure", lambda figure, path, dpi=120: figures.append(figure))
    variants = sweeps.sweep_variants(list(sweeps.SWEEPS), [])
    curves = {v.label: (np.arange(3), np.ones((2, 3))) for panel in variants.values() for v in panel}
    sweeps.plot(variants, curves, "Pendulum-v1", tmp_path / "sweeps.png")
    panels = [{line.get_label().split(" (")[0]: line.get_color() for line in axis.lines} for axis in figures[0].axes]
    assert [len(set(panel.values())) for panel in panels] == [4, 3, 2]  # distinct within a panel
    assert len({panel["legendre_rank3"] for panel in panels}) == 1  # the YAML setting: one colour in all three


@pytest.mark.slow  # among the longest of the default run (pytest --durations)
def test_sweeps_only_trains_the_listed_variants_and_reports_the_rest_as_not_run(tmp_path):
    arguments = ["--smoke", "--sweeps", "rank", "--log-folder", str(tmp_path / "logs"), "--output-dir", str(tmp_path)]
    with pytest.raises(SystemExit):
        sweeps.main([*arguments, "--only", "legendre_rank9"])
    text = sweeps.main([*arguments, "--only", "legendre_rank1"]).read_text()
    assert "| legendre_rank1 | 1 |" in text and text.count("not run yet") == 3


def test_action_optimizers_smoke_measures_every_method(tmp_path):
    text = action_optimizers.main(["--smoke", "--output-dir", str(tmp_path)]).read_text()
    rows = read_csv(tmp_path / "action_optimizers.csv")
    assert list(rows[0]) == action_optimizers.CSV_COLUMNS.split(",")
    assert [row["method"] for row in rows] == ["uniform", "cem", "coordinate", "gradient"]
    for row in rows:
        assert 0.9 < float(row["fraction_below"]) <= 1 and 0 <= float(row["normalised_gap"]) <= 1
        assert float(row["ms_predict"]) > 0 and float(row["ms_update"]) > 0
    uniform, cem, coordinate, gradient = (float(row["normalised_gap"]) for row in rows)
    assert max(cem, coordinate, gradient) < uniform  # refinement closes part of the gap to the best action
    assert "| random network (Hopper-v5 sizes) | 3 | cem |" in text


def test_action_optimizers_measures_each_interaction_order_with_its_own_basis(tmp_path):
    arguments = ["--smoke", "--interaction-orders", "1", "whole", "--output-dir", str(tmp_path)]  # (d = 3)
    text = action_optimizers.main(arguments).read_text()
    rows = read_csv(tmp_path / "action_optimizers.csv")
    sources = {row["source"] for row in rows}
    additive_source = "random network (Hopper-v5 sizes; interaction_order=1: 10 features)"
    assert sources == {"random network (Hopper-v5 sizes)", additive_source}
    additive = {row["method"]: float(row["normalised_gap"]) for row in rows if "interaction_order=1" in row["source"]}
    # Q is a sum of one cubic per coordinate there: a coordinate sweep over the grid is nearly the maximiser
    assert additive["coordinate"] < 0.01 < additive["uniform"]
    assert "interaction_order=1: 10 features) | 3 | coordinate |" in text
    with pytest.raises(SystemExit):
        action_optimizers.main(["--smoke", "--interaction-orders", "0", "--output-dir", str(tmp_path)])


def test_action_optimizers_measures_a_trained_agent_s_return_acting_through_each_method(tmp_path, monkeypatch):
    from sb3_qfunctional import QFunctionalTD3
    from sb3_qfunctional.common.action_optimizers import CEMOptimizer, CoordinateAscentOptimizer, GradientAscentOptimizer

    # trained with an optimizer whose settings the other methods must not inherit
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", learning_starts=50, batch_size=32, n_action_samples=100,
                           n_bootstrap_samples=100, policy_kwargs=dict(net_arch=[16], bank_size=2000), seed=0,
                           action_optimizer="gradient", action_optimizer_kwargs=dict(n_starts=2))  # fmt: skip
    model.learn(100)
    path = str(tmp_path / "agent.zip")
    model.save(path)
    acting = []  # what each evaluated model acts through
    load_agent = action_optimizers.load_agent

    def recording_load_agent(*args, **kwargs):  # type: ignore[no-untyped-def]
        loaded = load_agent(*args, **kwargs)
        if "action_optimizer" in kwargs:
            acting.append(loaded.policy.action_optimizer)
        return loaded

    monkeypatch.setattr(action_optimizers, "load_agent", recording_load_agent)
    text = action_optimizers.main(
        ["--smoke", "--returns-agent", path, "Pendulum-v1", "--episodes", "2", "--output-dir", str(tmp_path)]
    ).read_text()
    rows = read_csv(tmp_path / "action_optimizer_returns.csv")
    assert list(rows[0]) == action_optimizers.RETURNS_COLUMNS.split(",")
    assert [row["method"] for row in rows] == ["uniform", "cem", "coordinate", "gradient"]
    for row in rows:
        assert row["episodes"] == "2" and row["action_dim"] == "1"
        assert -2000 < float(row["mean_return"]) <= 0 and float(row["cpu_seconds_per_episode"]) > 0  # Pendulum's range
    assert f"| Pendulum-v1 agent {path} | 1 | gradient |" in text
    uniform, cem, coordinate, gradient = acting
    assert uniform is None and isinstance(cem, CEMOptimizer) and isinstance(gradient, GradientAscentOptimizer)
    assert isinstance(coordinate, CoordinateAscentOptimizer)
    assert gradient.n_starts == GradientAscentOptimizer().n_starts  # the defaults, not the training's n_starts=2


def test_critic_diagnostics_discounted_returns():
    returns = critic_diagnostics.discounted_returns(np.array([1.0, 2.0, 4.0]), gamma=0.5)
    np.testing.assert_allclose(returns, [1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4, 4])


def test_critic_diagnostics_measures_a_saved_agent(tmp_path):
    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", learning_starts=50, buffer_size=500, batch_size=16, seed=0)
    model.learn(100)
    model.save(tmp_path / "agent.zip")
    report = critic_diagnostics.main(
        ["--agent", str(tmp_path / "agent.zip"), "Pendulum-v1", "--episodes", "1", "--output", str(tmp_path / "d.md")]
    )
    assert report is not None
    row = report.read_text().splitlines()[-1]
    assert row.startswith("| Pendulum-v1 `") and "1 (0 terminated; 200-200 steps)" in row  # Pendulum only truncates
    assert "no terminated episode" in row and "beyond 2" in row  # tanh layers: saturation measured

    # The bias is Q minus the discounted return over a terminated episode's steps, with rewards clipped
    loaded = QFunctionalTD3.load(tmp_path / "agent.zip", device="cpu")
    played = critic_diagnostics.play(loaded, "Pendulum-v1", None, episodes=1)
    obs, actions, rewards, _ = played[0]
    assert np.abs(actions).max() <= 1  # in the policy's [-1, 1] units, which the env's [-2, 2] is not
    np.testing.assert_allclose(loaded.policy.unscale_action(actions), [loaded.predict(o, deterministic=True)[0] for o in obs])
    measures = critic_diagnostics.diagnose(loaded, [(obs, actions, rewards, True)], clip_reward=1.0)
    with th.no_grad():
        q = (
            th.stack([loaded.policy.q_values(obs, actions, critic=i) for i in range(loaded.policy.n_critics)])
            .min(dim=0)
            .values.numpy()
        )
    expected = q - critic_diagnostics.discounted_returns(np.clip(rewards, -1, 1), loaded.gamma)
    assert measures["bias"] == pytest.approx(expected.mean(), rel=1e-4)
    assert measures["first"][0] == pytest.approx(q[0], rel=1e-5)
    np.testing.assert_allclose(measures["chosen_norm"], np.linalg.norm(actions, axis=1).mean(), rtol=1e-5)
    expected_norm = loaded.policy.deterministic_candidates.norm(dim=1).mean().item()
    np.testing.assert_allclose(measures["candidate_norm"], expected_norm, rtol=1e-5)
    expected_edge = (np.abs(actions).max(axis=1) > 0.9).mean()
    np.testing.assert_allclose(measures["chosen_edge"], expected_edge, rtol=1e-5)  # Pendulum: d = 1
    candidates = loaded.policy.deterministic_candidates
    np.testing.assert_allclose(measures["candidate_edge"], (candidates.abs() > 0.9).float().mean().item(), rtol=1e-5)


def test_critic_diagnostics_counts_dead_relu_units_per_critic_and_refuses_other_units(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    model = QFunctionalTD3("QFPolicy", "Pendulum-v1", policy_kwargs=dict(activation_fn=nn.ReLU), buffer_size=100)
    with th.no_grad():  # critic 0's first-layer units are all off; critic 1's are as initialised
        model.policy.q_net.coefficient_net.layers[0].bias[0].fill_(-1e6)
    played = critic_diagnostics.play(model, "Pendulum-v1", None, episodes=1)
    saturation = critic_diagnostics.diagnose(model, played, clip_reward=20.0)["saturation"]
    dead = float(saturation[0].split("%")[0])
    assert saturation[0].endswith("off everywhere") and 50 <= dead < 75  # critic 0's half, and few of critic 1's

    normalized = QFunctionalTD3("QFPolicy", VecNormalize(make_vec_env("Pendulum-v1")), learning_starts=10, buffer_size=100)
    normalized.learn(20)
    normalized.save(tmp_path / "normalized.zip")
    with pytest.raises(SystemExit, match="trained on normalised observations"):
        critic_diagnostics.main(["--agent", str(tmp_path / "normalized.zip"), "Pendulum-v1"])


def test_critic_diagnostics_rejects_no_episodes(tmp_path, capsys):
    with pytest.raises(SystemExit):
        critic_diagnostics.main(["--agent", "x.zip", "Pendulum-v1", "--episodes", "0"])
    assert "--episodes must be at least 1, got 0" in capsys.readouterr().err


@pytest.mark.parametrize(
    "bad, message",
    [
        (["--bins", "0"], "--bins must be at least 1, got 0"),
        (["--n-samples", "-5"], "--n-samples must be at least 1, got -5"),
        (["--tau", "0"], "--tau must be positive, got 0.0"),
        (["--learning-rate", "-0.001"], "--learning-rate must be positive, got -0.001"),
        (["--learning-starts", "-1"], "--learning-starts must be at least 0, got -1"),
        (["--basis", "chebyshev"], "invalid choice: 'chebyshev'"),
    ],
)
def test_bandit_rejects_out_of_range_options_before_training(bad, message, tmp_path, capsys):
    with pytest.raises(SystemExit):
        bandit.main([*bad, "--output-dir", str(tmp_path)])
    assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "bad, message",
    [
        (["--samples", "10", "0"], "--samples must all be at least 1, got [10, 0]"),
        (["--sweep-episodes", "0"], "--sweep-episodes must be at least 1, got 0"),
        (["--fixed-states", "-2"], "--fixed-states must be at least 1, got -2"),
    ],
)
def test_sampling_sweep_rejects_out_of_range_options_before_training(bad, message, tmp_path, capsys):
    with pytest.raises(SystemExit):
        sampling_sweep.main([*bad, "--smoke", "--output-dir", str(tmp_path / "out"), "--log-folder", str(tmp_path)])
    assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_bandit_metric_is_near_zero_for_the_optimal_soft_policy_and_large_for_one_mode():
    edges = np.linspace(-1, 1, 41)
    rng = np.random.default_rng(0)
    grid = np.linspace(-1, 1, 20_001)
    optimal = rng.choice(grid, size=50_000, p=optimal_soft_policy(grid, 0.1))
    measured = bandit.evaluate(optimal, 0.1, edges)
    assert measured["tv"] < 0.03
    assert abs(measured["near_left"] - measured["near_right"]) < 0.03
    one_mode = bandit.evaluate(np.clip(rng.normal(0.5, 0.05, size=5000), -1, 1), 0.1, edges)
    assert one_mode["tv"] > 0.4 and one_mode["near_left"] == 0.0 and one_mode["near_right"] > 0.99


def test_bandit_script_trains_both_agents_and_writes_its_report(tmp_path):
    bandit.main(["--seeds", "1", "--steps", "300", "--learning-starts", "100", "--n-samples", "500", "--bins", "10",
                 "--output-dir", str(tmp_path)])  # fmt: skip
    report = (tmp_path / "bandit.md").read_text()
    assert "Command: `python -m benchmarks.bandit" in report
    rows = [line for line in report.splitlines() if line.startswith(("| soft QFunctional |", "| SAC |"))]
    assert len(rows) == 2
    for row in rows:
        tv = float(row.split("|")[4])
        assert 0.0 <= tv <= 1.0
    assert (tmp_path / "bandit.png").stat().st_size > 0


def test_throughput_script_times_each_chosen_configuration_and_writes_its_report(tmp_path):
    output = tmp_path / "throughput.md"
    throughput.main(["--env", "Pendulum-v1", "--algos", "QFunctionalTD3", "TD3", "--rounds", "2", "--steps", "20",
                     "--warmup", "10", "--learning-starts", "20", "--threads", str(th.get_num_threads()),
                     "--timing-blocks", "2", "--profile-updates", "5", "--output", str(output)])  # fmt: skip
    report = output.read_text()
    assert report.startswith("# Throughput on Pendulum-v1")
    rows = {line.split("|")[1].strip(): line for line in report.splitlines() if line.startswith("| QFunctionalTD3 |")
            or line.startswith("| TD3 |")}  # fmt: skip
    assert set(rows) == {"QFunctionalTD3", "TD3"}
    assert rows["TD3"].split("|")[4].strip() == "1.00x"
    assert "the median of 2 blocks" in report
    assert "Top operators of one QFunctionalTD3 update (torch.profiler, self CPU time over 5 updates)" in report
    for bad in (["--algos", "DDPG"], ["--timing-blocks", "0"], ["--rounds", "-1"]):
        with pytest.raises(SystemExit):
            throughput.main([*bad, "--output", str(output)])


def test_edge_bias_measures_the_polynomial_bases_edge_bias_and_the_fourier_bases_flat_norm(tmp_path):
    th.manual_seed(0)
    legendre = edge_bias.measure("legendre", 8, 3, "multiscale", 5000, 200)
    fourier = edge_bias.measure("fourier", 8, 3, "multiscale", 5000, 200)
    assert legendre["features"] == 165 and fourier["features"] == 330
    assert legendre["edge"] > 3 * legendre["calm"]  # Legendre features grow toward the box's edges
    assert fourier["edge"] == pytest.approx(fourier["calm"], rel=1e-4)  # cos^2 + sin^2: the same norm everywhere
    # pure noise's argmax sits at the edge far more often than the candidates do, and less so with a flat norm
    assert legendre["argmax_edge"] > 5 * legendre["candidates_edge"]
    assert fourier["argmax_edge"] < legendre["argmax_edge"]
    report = edge_bias.main(["--n-candidates", "2000", "--n-draws", "50", "--output", str(tmp_path / "edge.md")])
    rows = [line for line in report.read_text().splitlines() if line.startswith("| ") and "basis" not in line]
    assert [row.split(" | ")[0] for row in rows] == ["| fourier", "| legendre", "| polynomial"]


def test_basis_cost_times_every_basis_and_baseline_per_update(tmp_path):
    from benchmarks import basis_cost

    arguments = ["--tasks", "Pendulum-v1", "--updates", "3", "--blocks", "1", "--learning-starts", "64"]
    text = basis_cost.main([*arguments, "--batch-sizes", "64", "32", "--output-dir", str(tmp_path)]).read_text()
    rows = [line for line in text.splitlines() if line.startswith("| Pendulum-v1 |")]
    qf_labels = [basis_cost.qf_label(basis, size) for size in (64, 32) for basis in basis_cost.QF_BASES]
    assert [row.split(" | ")[2] for row in rows] == [*qf_labels, *basis_cost.BASELINES]
    assert qf_labels[0] == "QFunctionalTD3, whole basis, batch 64"
    assert [row.split(" | ")[3] for row in rows] == ["4"] * 6 + ["-", "-"]  # d = 1: every order keeps 1 + 3 terms
    assert all(float(row.split(" | ")[4]) > 0 for row in rows) and rows[-1].endswith("| 1.00x |")
    assert "Command: `python -m benchmarks.basis_cost --tasks Pendulum-v1" in text
    model = basis_cost.make_model(qf_labels[4], "Pendulum-v1", 64, 0, {qf_labels[4]: (2, 32)})
    assert model.batch_size == 32 and model.policy.basis.interaction_order == 2
    for bad in (["--batch-sizes", "0"], ["--updates", "0"], ["--blocks", "0"]):
        with pytest.raises(SystemExit):
            basis_cost.main([*bad, "--tasks", "Pendulum-v1", "--output-dir", str(tmp_path)])


def test_update_profile_splits_each_update_and_checks_its_grouping(tmp_path):
    from benchmarks import update_profile

    arguments = ["--tasks", "Pendulum-v1", "--updates", "2", "--blocks", "1", "--learning-starts", "64"]
    text = update_profile.main([*arguments, "--output-dir", str(tmp_path)]).read_text()
    rows = [line.split(" | ") for line in text.splitlines() if line.startswith("| Pendulum-v1 |")]
    assert [row[1] for row in rows] == [*update_profile.QF_CONFIGURATIONS, update_profile.SAC_LABEL]
    for row in rows:
        assert float(row[2]) > 0
        assert abs(sum(float(cell.strip(" |%")) for cell in row[3:]) - 100) <= len(row[3:])  # whole percents
    assert rows[-1][4] == "0 %" and rows[-1][5] == "0 %"  # SAC: no bootstrap GEMM, no top-n selection
    model = update_profile.make_model("QF ReLU+LayerNorm, order 1, batch 256", "Pendulum-v1", 64, 0)
    assert (model.batch_size, model.policy.normalization, model.policy.basis.interaction_order) == (256, "layer_norm", 1)
    model.learn(65)
    times, counts = update_profile.operator_times(model, 2)
    update_profile.check_grouping("QF", counts, 2)  # one aten::mm per update: the bootstrap GEMM
    shares = update_profile.split(times, is_sac=False)
    assert shares["bootstrap GEMM"] > 0 and shares["networks"] > 0
    with pytest.raises(RuntimeError, match="not one per update"):
        update_profile.check_grouping("QF", {**counts, "aten::mm": 3}, 2)
    for bad in (["--updates", "0"], ["--blocks", "0"], ["--top-operators", "0"]):
        with pytest.raises(SystemExit):
            update_profile.main([*bad, "--tasks", "Pendulum-v1", "--output-dir", str(tmp_path)])
