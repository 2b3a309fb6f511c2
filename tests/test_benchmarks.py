"""The study scripts (ablations, the 100k and Humanoid-v5 studies, the constrained tasks): their smoke modes write their
results files with the expected columns, and the shipped settings are the studies' choices."""

import argparse
import json

import numpy as np
import pytest
import yaml
from torch import nn

from benchmarks import (
    ablations,
    common,
    mujoco_100k,
    sweeps,
)
from sb3_qfunctional import QFunctional, QFunctionalTD3, paper
from sb3_qfunctional.zoo import hyperparams_file
from tests.results_files import read_csv


def test_the_sweeps_baseline_is_the_yaml_setting_of_every_task():
    """Up to Humanoid-v5's entry, which writes out the whole basis (the class default bounds it at d = 17)."""
    files = hyperparams_file(sweeps.ALGO, "paper")
    for env_id, settings in yaml.safe_load(files.read_text()).items():
        entry = eval(settings["policy_kwargs"], {"nn": nn})
        if env_id == "Humanoid-v5":
            assert entry.pop("interaction_order") is None
        assert entry == eval(sweeps.policy_kwargs(), {"nn": nn}), env_id


def test_the_shipped_entries_are_the_papers_with_the_chosen_overrides_on_the_studied_tasks():
    """
    The entries of ``CHOSEN_TASKS`` (the four MuJoCo tasks, the recheck tasks where a choice was not worse, and Humanoid-v5
    with the configuration its study's rule fixed) in
    the shipped ``qfunctional_td3.yml`` are the paper's with the overrides of their ``CHOSEN_BY_TASK`` variant; every
    other entry, the constrained tasks' included, is the paper's. The overrides change settings the paper's entries
    write out, and ``warmup_distribution``, which they leave at SB3's uniform warm-up (writing it out there would
    change the digest of every run trained on the paper's entries).
    """
    from sb3_qfunctional.envs.restricted import CONSTRAINED_TASKS

    paper = yaml.safe_load(hyperparams_file("qfunctional_td3", "paper").read_text())
    shipped = yaml.safe_load(hyperparams_file("qfunctional_td3").read_text())
    assert set(ablations.CHOSEN_TASKS) <= set(shipped)
    assert {ablations.CHOSEN_BY_TASK[task] for task in mujoco_100k.TASKS} <= {ablations.CHOSEN, *ablations.PER_TASK_CANDIDATES}
    for env_id, settings in shipped.items():
        expected = paper[CONSTRAINED_TASKS.get(env_id, env_id)]
        if env_id in ablations.CHOSEN_TASKS:
            overrides = ablations.chosen_overrides(ablations.CHOSEN_BY_TASK[env_id])
            assert overrides and set(overrides) <= {*expected, "warmup_distribution"}, env_id
            expected = {**expected, **overrides}
        assert settings == expected, env_id


def test_qfunctional_td3s_class_defaults_are_the_papers_with_the_chosen_overrides():
    """The class defaults took the study's choice once its rechecks passed; ``QFunctional`` keeps the paper's."""
    overrides = ablations.chosen_overrides(ablations.CLASS_DEFAULTS)
    assert overrides and set(overrides) < set(paper.hyperparams("qfunctional_td3"))
    for algo, cls, changed in (("qfunctional_td3", QFunctionalTD3, overrides), ("qfunctional", QFunctional, {})):
        default = cls("QFPolicy", "Pendulum-v1", policy_kwargs=dict(bank_size=1000))
        settings = {**paper.hyperparams(algo), **changed}
        settings["policy_kwargs"] = {**settings["policy_kwargs"], "bank_size": 1000}
        explicit = cls("QFPolicy", "Pendulum-v1", **settings)
        for name in settings:
            if name != "policy_kwargs":
                assert getattr(default, name) == getattr(explicit, name), (algo, name)
        for name in ("basis", "sample_distribution", "net_arch", "activation_fn", "normalization", "n_critics"):
            assert repr(getattr(default.policy, name)) == repr(getattr(explicit.policy, name)), (algo, name)


@pytest.mark.slow  # the sweeps smoke covers --only and the report
def test_ablations_smoke_trains_the_listed_variants_on_the_paper_settings(tmp_path):
    arguments = ["--smoke", "--log-folder", str(tmp_path / "logs"), "--output-dir", str(tmp_path)]
    text = ablations.main([*arguments, "--only", "paper", "crossq", "--first-seed", "100"]).read_text()
    assert "| paper | 1 |" in text and "| crossq | 1 |" in text and "2 runs trained by this call" in text
    assert "seeds 100-100" in text and "hyperparams/paper/qfunctional_td3.yml" in text
    assert "Not run yet: lr1e-3 seed 100" in text  # every variant is in the table, run or not
    command = json.loads((tmp_path / "logs" / "Pendulum-v1_300" / "crossq_seed100" / "run.json").read_text())["command"]
    assert "target_network:False" in command and command[command.index("--seed") + 1] == "100"
    assert str(hyperparams_file("qfunctional_td3", "paper")) in command
    assert {row["variant"] for row in read_csv(tmp_path / "ablations_Pendulum-v1_300.csv")} == {"paper", "crossq"}
    with pytest.raises(SystemExit):
        ablations.main([*arguments, "--hyperparams", "default"])


def test_every_ablation_variant_builds_a_model():
    from rl_zoo3.utils import StoreDict

    parser = argparse.ArgumentParser()
    parser.add_argument("-params", nargs="+", action=StoreDict, default={})
    for variant in ablations.ablation_variants([]):
        overrides = parser.parse_args(["-params", *variant.params]).params if variant.params else {}
        if "policy_kwargs" in overrides:  # the zoo evaluates it later, with nn in scope
            overrides["policy_kwargs"] = eval(overrides["policy_kwargs"], {"nn": nn})
        if "normalize" in overrides:  # the zoo's VecNormalize setting, not a model keyword
            assert isinstance(eval(overrides.pop("normalize")), dict), variant.label
        # on top of the paper's settings, as the ablations run them (``hyperparams/paper``), not the class defaults
        model = QFunctionalTD3("QFPolicy", "Hopper-v5", **{**paper.hyperparams(), **overrides, "buffer_size": 100})
        assert model.learning_rate == overrides.get("learning_rate", 1e-4), variant.label
        assert model.learning_starts == overrides.get("learning_starts", 10_000), variant.label


@pytest.mark.slow  # among the longest of the default run (pytest --durations)
def test_mujoco_100k_smoke_writes_one_csv_row_per_run(tmp_path):
    from benchmarks import mujoco_100k

    arguments = ["--smoke", "--log-folder", str(tmp_path / "logs"), "--output-dir", str(tmp_path)]
    text = mujoco_100k.main(arguments).read_text()
    rows = read_csv(tmp_path / "mujoco_100k.csv")
    assert list(rows[0]) == mujoco_100k.CSV_COLUMNS.split(",")
    assert sorted((row["algo"], row["variant"]) for row in rows) == [
        ("qfunctional_td3", "chosen"), ("sac", "zoo"), ("td3", "zoo")
    ]  # fmt: skip
    assert {row["env"] for row in rows} == {"Pendulum-v1"} and {row["steps"] for row in rows} == {"300"}
    assert "a uniform random policy scores" in text and "Not enough finished runs yet" in text  # one seed
    # the CPU cost: each run's total, and the CPU time at each of its evaluations (100, 200, 300), measured
    curves = read_csv(tmp_path / "mujoco_100k_curves.csv")
    assert list(curves[0]) == "env,algo,variant,seed,steps,cpu_seconds,return,cpu_measured".split(",")
    for row in rows:
        own = [curve for curve in curves if curve["algo"] == row["algo"]]
        assert [curve["steps"] for curve in own] == ["100", "200", "300"] and {c["cpu_measured"] for c in own} == {"1"}
        cpu = [float(curve["cpu_seconds"]) for curve in own]
        assert 0 < cpu[0] < cpu[1] < cpu[2] <= float(row["cpu_seconds"])
        assert float(own[-1]["return"]) == pytest.approx(float(row["final_return"]))
    assert "## Return at an equal CPU budget of 20 CPU-minutes" in text and "measured (1)" in text
    assert (tmp_path / "mujoco_100k_cpu.png").stat().st_size > 10_000
    for bad in (["--hyperparams", "paper"], ["--cpu-budget-minutes", "-1"]):
        with pytest.raises(SystemExit):
            mujoco_100k.main([*arguments, *bad])


@pytest.mark.slow  # four compare runs; the mujoco_100k smoke covers the shared CPU-budget table in the default run
def test_humanoid_smoke_writes_the_issue_columns_and_both_curves(tmp_path):
    from benchmarks import humanoid

    arguments = ["--smoke", "--log-folder", str(tmp_path / "logs"), "--output-dir", str(tmp_path)]
    text = humanoid.main([*arguments, "--with-paper", "--cpu-budget-minutes", "30"]).read_text()
    rows = read_csv(tmp_path / "humanoid.csv")
    assert list(rows[0]) == "env,algo,variant,seed,steps,final_return".split(",")
    assert sorted((row["algo"], row["variant"]) for row in rows) == [
        ("qfunctional_td3", "chosen"), ("qfunctional_td3", "paper"), ("sac", "zoo"), ("td3", "zoo")
    ]  # fmt: skip
    assert {row["env"] for row in rows} == {"Pendulum-v1"} and {row["steps"] for row in rows} == {"300"}
    assert all(-2000 < float(row["final_return"]) <= 0 for row in rows)  # Pendulum's range
    for label in ("qfunctional_td3", "td3", "sac", "qfunctional_td3_paper"):
        assert f"| {label} | 1 |" in text  # one finished seed each in the results table
    # the first rule's runs exist for Humanoid-v5 only, in the archive: none here, and none trained
    assert "not trainable (their YAML entry has changed since): qfunctional_td3_tanh seed 0" in text
    assert "## Return at an equal CPU budget of 30 CPU-minutes" in text and "measured (1)" in text
    assert (tmp_path / "humanoid.png").stat().st_size > 10_000
    for bad in (["--hyperparams", "paper"], ["--cpu-budget-minutes", "0"]):
        with pytest.raises(SystemExit):
            humanoid.main([*arguments, *bad])


def test_cpu_curves_average_over_the_common_cpu_window_and_show_seeds_apart_where_there_is_none():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def seed(cpu: list[float], returns: list[float]) -> tuple:
        return 0, np.array([1, 2]), np.array(cpu), np.array(returns), True

    _, axis = plt.subplots()
    common.draw_cpu_curves(axis, {"a": [seed([60, 600], [1, 2]), seed([120, 900], [3, 4])]}, {"a": "C0"})
    (mean,) = axis.get_lines()
    assert mean.get_xdata()[0] == pytest.approx(2.0) and mean.get_xdata()[-1] == pytest.approx(10.0)  # 120 s to 600 s
    # (1 + 3) / 2 and (2 + 3) / 2
    assert mean.get_ydata()[0] == pytest.approx(2.0) and mean.get_ydata()[-1] == pytest.approx(2.5)
    _, axis = plt.subplots()  # the slow seed's first evaluation comes after the fast one's last
    common.draw_cpu_curves(axis, {"a": [seed([60, 600], [1, 2]), seed([720, 1500], [10, 20])]}, {"a": "C0"})
    lines = axis.get_lines()
    assert len(lines) == 2 and [list(line.get_xdata()) for line in lines] == [[1, 10], [12, 25]]
    assert [list(line.get_ydata()) for line in lines] == [[1, 2], [10, 20]]  # each seed's own returns, at its own times
    plt.close("all")


def test_the_cpu_budget_table_counts_untimed_seeds_apart_from_late_ones():
    from types import SimpleNamespace

    def seed(cpu: list[float]) -> tuple:
        return 0, np.array([1, 2]), np.array(cpu), np.array([1.0, 2.0]), False

    curves = {"T": {"a": [seed([60.0, 120.0]), seed([61.0, 121.0]), seed([3000.0, 6000.0]), seed([np.nan, np.nan])]}}
    runs = {"T": [SimpleNamespace(finished=True, variant=SimpleNamespace(label="a"), cpu_seconds=100.0, machine="X, 2")]}
    lines = common.cpu_budget_lines(curves, runs, 20.0, 100)  # type: ignore[arg-type]
    (row,) = [line for line in lines if line.startswith("| T |")]
    assert row.startswith("| T | a | 2 (1 left out) (1 without CPU time) | 2.0 [2.0, 2.0] | 1.7 |")


def test_the_return_at_a_cpu_budget_is_the_last_evaluation_that_finished_within_it():
    cpu, returns = np.array([60.0, 120.0, 180.0]), np.array([1.0, 2.0, 3.0])
    assert common.return_within_budget(cpu, returns, 150.0) == 2.0
    assert common.return_within_budget(cpu, returns, 180.0) == 3.0  # finished at the budget: counted
    assert np.isnan(common.return_within_budget(cpu, returns, 59.0))  # none yet


def test_mujoco_100k_normalises_each_task_by_random_and_td3():
    from benchmarks import mujoco_100k

    finals = {
        "A": {"td3": np.array([100.0, 200.0, 300.0, 400.0]), "qfunctional_td3": np.array([500.0, 500.0, 500.0, 500.0])},
        "B": {"td3": np.array([10.0, 10.0, 10.0, 10.0]), "qfunctional_td3": np.array([0.0, 5.0, 10.0, 20.0])},
        "C": {"td3": np.array([1.0, 2.0])},  # not every algorithm: left out of the aggregate
    }
    randoms = {"A": 0.0, "B": -10.0, "C": 0.0, "D": 50.0}
    scores, tasks, n_seeds, unscaled, short = mujoco_100k.aggregate_scores(finals, "td3", randoms)
    assert tasks == ["A", "B"] and n_seeds == 4 and unscaled == [] and short == []
    np.testing.assert_allclose(scores["qfunctional_td3"][:, 0], 2.0)  # 500 over TD3's IQM of 250
    np.testing.assert_allclose(scores["qfunctional_td3"][:, 1], [0.5, 0.75, 1.0, 1.5])  # from random = -10
    lines = mujoco_100k.aggregate_lines(finals, randoms, reps=200)
    assert mujoco_100k.aggregate_lines(finals, randoms, reps=200) == lines  # seeded bootstrap: the same intervals
    assert any(line.startswith("| qfunctional_td3 > td3 |") for line in lines)
    assert any(line.startswith("| td3 | 1.00 [") for line in lines)  # the baseline's own normalised IQM

    # more TD3 seeds than the others: TD3 is scaled on the seeds the aggregate uses, so its own score is still 1
    finals["A"]["td3"] = np.array([100.0, 200.0, 300.0, 400.0, 5000.0, 5000.0])
    scores, _, n_seeds, _, _ = mujoco_100k.aggregate_scores(finals, "td3", randoms)
    assert n_seeds == 4
    np.testing.assert_allclose(scores["td3"][:, 0], [0.4, 0.8, 1.2, 1.6])  # over the IQM of the first 4: 250
    # a task where TD3 does not beat the random policy has no scale: left out, and the report says so
    finals["D"] = {"td3": np.full(4, 40.0), "qfunctional_td3": np.full(4, 60.0)}
    scores, tasks, _, unscaled, _ = mujoco_100k.aggregate_scores(finals, "td3", randoms)
    assert tasks == ["A", "B"] and unscaled == ["D"] and np.isfinite(scores["qfunctional_td3"]).all()
    assert any(line.startswith("Left out: D, where TD3") for line in mujoco_100k.aggregate_lines(finals, randoms, 200))
    # a task where some algorithm has one seed so far is left out, rather than cutting every task to one seed
    finals["E"] = {"td3": np.array([30.0]), "qfunctional_td3": np.array([1.0, 2.0, 3.0])}
    randoms["E"] = 0.0
    scores, tasks, n_seeds, _, short = mujoco_100k.aggregate_scores(finals, "td3", randoms)
    assert tasks == ["A", "B"] and n_seeds == 4 and short == ["E"] and scores["qfunctional_td3"].shape == (4, 2)
    lines = mujoco_100k.aggregate_lines(finals, randoms, 200)
    assert any(line.startswith("Left out for now: E, where some algorithm has fewer than 2") for line in lines)
    assert any(line.startswith("| qfunctional_td3 > td3 |") for line in lines)
    # with every task short there is no aggregate, and the report says why
    only_short = {"E": finals["E"]}
    assert mujoco_100k.aggregate_scores(only_short, "td3", randoms) == ({}, [], 0, [], ["E"])
    assert mujoco_100k.aggregate_lines(only_short, randoms, 200)[-1].startswith("Not enough finished runs yet")


@pytest.mark.slow  # among the longest of the default run (pytest --durations)
def test_constrained_smoke_reports_the_infeasible_actions_each_algorithm_sent(tmp_path):
    from benchmarks import constrained

    arguments = ["--smoke", "--log-folder", str(tmp_path / "logs"), "--output-dir", str(tmp_path)]
    text = constrained.main(arguments).read_text()
    rows = read_csv(tmp_path / "constrained_400.csv")
    assert list(rows[0]) == constrained.CSV_COLUMNS.split(",")
    fractions = {row["variant"]: float(row["infeasible_fraction"]) for row in rows}
    assert fractions["constrained"] == 0.0  # every action the constrained Q-functional sent was feasible
    assert fractions["zoo"] > 0.1  # TD3 ignores the constraint: its warm-up and its own actions leave the spheres
    assert "| qfunctional_td3_constrained | 0.0000 | 0.0000 |" in text and "not decided, runs missing" in text


def test_the_constrained_target_is_decided_only_with_every_seed():
    from benchmarks import constrained

    iqm = {constrained.CONSTRAINED: (1000.0, 900.0, 1100.0), "td3": (450.0, 0, 0), "sac": (340.0, 0, 0)}
    one_seed = {label: 1 for label in iqm}
    (line,) = [text for text in constrained.target_lines(iqm, one_seed, 3) if text]
    assert "not decided, 1 of 3 seeds finished; so far ahead of both" in line and "td3 450.0" in line
    (line,) = [text for text in constrained.target_lines(iqm, {**one_seed, constrained.CONSTRAINED: 3}, 1) if text]
    assert line.endswith(": met (qfunctional_td3_constrained 1000.0; td3 450.0, sac 340.0).")
    behind = {**iqm, "sac": (2000.0, 0, 0)}
    assert "not met" in constrained.target_lines(behind, one_seed, 1)[-1]
    assert "runs missing" in constrained.target_lines({"td3": iqm["td3"]}, {"td3": 1}, 1)[-1]


def test_the_studies_refuse_basis_overrides_that_the_default_would_bound(capsys):
    """
    Beyond 9 action dimensions a ``policy_kwargs`` override without ``interaction_order`` takes the class default's
    bounded basis, not the paper entry's whole one: the sweeps and those ablation variants stop with a usage error.
    """
    assert ablations.bounds_nothing("relu_layer_norm") and not ablations.bounds_nothing("relu_layer_norm_order1")
    assert not ablations.bounds_nothing("paper") and not ablations.bounds_nothing("order1")
    for main, arguments in (
        (sweeps.main, []),
        (ablations.main, ["--only", "order1", "relu_layer_norm"]),
        (ablations.main, []),  # every variant
    ):
        with pytest.raises(SystemExit):
            main(["--env", "Humanoid-v5", "--steps", "100", *arguments])
        assert "17 action dimensions" in capsys.readouterr().err
