"""The benchmark scripts' smoke modes write their results files, with the expected columns; the compare runs resume."""

import argparse
import csv
import json
import shutil
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from torch import nn

from benchmarks import (
    ablations,
    action_optimizers,
    bandit,
    common,
    critic_diagnostics,
    edge_bias,
    mujoco_100k,
    policy_quality,
    sampling_sweep,
    speed,
    sweeps,
    throughput,
)
from sb3_qfunctional import QFunctional, QFunctionalTD3, paper
from sb3_qfunctional.compare import machine, reports
from sb3_qfunctional.compare.cli import ARCHIVE_FOLDER_NAME, DEFAULT_OUTPUT_DIR
from sb3_qfunctional.compare.reports import run_counts, unfinished_lines, write_results
from sb3_qfunctional.compare.runs import Run, Variant, portable, run_all, run_one, train_command
from sb3_qfunctional.compare.statistics import iqm_with_ci
from sb3_qfunctional.envs.bandit import optimal_soft_policy
from sb3_qfunctional.zoo import hyperparams_file
from sb3_qfunctional.zoo.evaluation_clock import EVALUATION_CLOCK_FILE
from sb3_qfunctional.zoo.run_identity import yaml_entry_digest


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path) as csv_file:
        return list(csv.DictReader(csv_file))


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
    assert "1 runs trained by this call, 1 reused" in text  # only legendre_rank3_recomputed was trained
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


def test_machine_description_names_the_library_versions(monkeypatch):
    import stable_baselines3

    assert f"stable-baselines3 {stable_baselines3.__version__}" in machine.machine_description()
    assert f"gymnasium {gym.__version__}" in machine.machine_description()
    monkeypatch.setattr(machine, "LIBRARIES", ("torch", "no-such-package-here"))
    assert machine.library_versions() == {"torch": th.__version__, "no-such-package-here": "not installed"}


def test_a_variant_trains_with_the_yaml_file_of_its_hyperparameter_set(tmp_path):
    paper, default = Variant("td3", "td3", hyperparams="paper"), Variant("td3", "td3")
    for variant in (paper, default):
        command = train_command("Hopper-v5", variant, 0, 1000, 100, 1, tmp_path)
        assert command[command.index("--conf-file") + 1] == str(hyperparams_file("td3", variant.hyperparams))
    settings = [Run(variant, 0, tmp_path, command=command).settings["yaml_entry_sha256"] for variant in (paper, default)]
    assert settings[0] != settings[1]  # a finished run of one set is never reused for the other
    assert "--conf-file" not in train_command("Pendulum-v1", Variant("ppo", "ppo"), 0, 100, 10, 1, tmp_path)
    with pytest.raises(ValueError, match="Unknown hyperparameter set"):
        Variant("td3", "td3", hyperparams="tuned")


def test_the_sweeps_baseline_is_the_yaml_setting_of_every_task():
    files = hyperparams_file(sweeps.ALGO, "paper")
    for env_id, settings in yaml.safe_load(files.read_text()).items():
        assert eval(settings["policy_kwargs"], {"nn": nn}) == eval(sweeps.policy_kwargs(), {"nn": nn}), env_id


def test_the_shipped_entries_are_the_papers_with_the_chosen_overrides_on_the_studied_tasks():
    """
    The entries of ``CHOSEN_TASKS`` (the four MuJoCo tasks, and the recheck tasks where a choice was not worse) in
    the shipped ``qfunctional_td3.yml`` are the paper's with the overrides of their ``CHOSEN_BY_TASK`` variant; every
    other entry, the constrained tasks' included, is the paper's. The overrides change settings the paper's entries
    write out, and ``warmup_distribution``, which they leave at SB3's uniform warm-up (writing it out there would
    change the digest of every run trained on the paper's entries).
    """
    from sb3_qfunctional.envs.restricted import CONSTRAINED_TASKS

    paper = yaml.safe_load(hyperparams_file("qfunctional_td3", "paper").read_text())
    shipped = yaml.safe_load(hyperparams_file("qfunctional_td3").read_text())
    assert set(ablations.CHOSEN_TASKS) <= set(shipped)
    assert {ablations.CHOSEN_BY_TASK[task] for task in mujoco_100k.TASKS} <= set(ablations.PER_TASK_CANDIDATES)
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


def test_a_run_records_the_library_versions_of_its_start_and_any_installed_while_it_trained(tmp_path, monkeypatch):
    from sb3_qfunctional.compare import runs

    readings = iter([{"torch": "2.13.0", "mujoco": "4.2.0"}, {"torch": "2.13.0", "mujoco": "4.1.0"}])
    monkeypatch.setattr(runs, "library_versions", lambda: next(readings))  # one reading as it starts, one at its end
    arguments = dict(env_id="Pendulum-v1", seeds=1, steps=100, eval_freq=100, eval_episodes=1, log_folder=tmp_path)
    run = run_all(variants=[Variant("td3", "td3", ("learning_starts:50", "batch_size:16"))], **arguments)[0]
    record = json.loads((run.folder / "run.json").read_text())
    assert record["libraries"] == {"torch": "2.13.0", "mujoco": "4.2.0"}  # what the training process loaded
    assert record["libraries_changed_during_run"] == {"mujoco": ["4.2.0", "4.1.0"]}
    assert ", mujoco 4.2.0; run on " in record["machine"]  # its machine line names the same versions


def test_compare_runs_resume_and_stop(tmp_path, monkeypatch):
    arguments = dict(env_id="Pendulum-v1", seeds=1, steps=200, eval_freq=100, eval_episodes=1, log_folder=tmp_path)
    variant = Variant("td3", "td3", ("learning_starts:100", "batch_size:32"))
    first = run_all(variants=[variant], **arguments)[0]
    assert first.finished and not first.reused and first.cpu_seconds > 0
    record = json.loads((first.folder / "run.json").read_text())
    assert record["returncode"] == 0 and record["command"] == first.command and "yaml_entry_sha256" in record["settings"]
    assert record["libraries"]["torch"] == th.__version__ and record["libraries"]["gymnasium"] == gym.__version__
    assert "libraries_changed_during_run" not in record
    again = run_all(variants=[variant], **arguments)[0]
    assert again.reused and again.wall_seconds == first.wall_seconds
    # a process that listed the run as pending before another one finished it: takes the record, trains nothing
    late = Run(variant, 0, first.folder, command=first.command)
    modified = (first.folder / "run.json").stat().st_mtime_ns
    assert run_one(late).reused and (first.folder / "run.json").stat().st_mtime_ns == modified
    monkeypatch.chdir(tmp_path)  # the same folder spelled relative to the working directory: still reused
    assert run_all(variants=[variant], **{**arguments, "log_folder": Path(".")})[0].reused
    changed = Variant("td3", "td3", ("learning_starts:100", "batch_size:16"))  # other settings in a finished run's folder
    with pytest.raises(ValueError, match="holds a finished run with other settings"):
        run_all(variants=[changed], **arguments)
    (tmp_path / "Pendulum-v1_200" / "STOP").touch()
    other = Variant("td3_small", "td3", ("learning_starts:100", "batch_size:16"))
    stopped = run_all(variants=[other], **arguments)
    assert stopped[0].returncode is None and not stopped[0].reused
    assert "STOP exists, so no new runs were started" in run_counts(stopped)
    with pytest.raises(ValueError, match="label"):
        Variant("td3 fast", "td3")
    with pytest.raises(ValueError, match="unique"):
        run_all(variants=[variant, variant], **arguments)


def test_finished_runs_are_archived_and_reused_from_the_archive_on_another_machine(tmp_path):
    import shutil

    archive = tmp_path / "results" / "runs"
    arguments = dict(env_id="Pendulum-v1", seeds=1, steps=200, eval_freq=100, eval_episodes=1, archive_folder=archive)
    variant = Variant("td3", "td3", ("learning_starts:100", "batch_size:32"))
    first = run_all(variants=[variant], log_folder=tmp_path / "logs", **arguments)[0]
    assert first.finished and first.archive == archive / "Pendulum-v1_200" / f"td3_seed0-{first.archive_digest()}"
    record = json.loads((first.archive / "run.json").read_text())
    assert record["command"] == portable(first.command) and record["returncode"] == 0
    assert str(tmp_path) not in json.dumps(record["command"]) and "<run folder>" in record["command"]
    assert record["machine"].startswith(machine.machine_description(dated=False) + "; run on ")
    # a new machine: no log folder at all, only the committed archive
    elsewhere = run_all(variants=[variant], log_folder=tmp_path / "other_logs", **arguments)[0]
    assert elsewhere.reused and elsewhere.archived and elsewhere.cpu_seconds == first.cpu_seconds
    for got, expected in zip(elsewhere.evaluations("Pendulum-v1"), first.evaluations("Pendulum-v1"), strict=True):
        np.testing.assert_array_equal(got, expected)
    # the CPU time at each evaluation, measured by the training process, is archived with the evaluations
    cpu, measured = first.evaluation_cpu_seconds("Pendulum-v1")
    assert measured and cpu.shape == (2,) and 0 < cpu[0] < cpu[1] <= first.cpu_seconds
    archived_cpu, archived_measured = elsewhere.evaluation_cpu_seconds("Pendulum-v1")
    assert archived_measured and archived_cpu.tolist() == cpu.tolist()
    (first.archive / EVALUATION_CLOCK_FILE).unlink()  # archived before the clock existed: the total, spread by steps
    spread, spread_measured = elsewhere.evaluation_cpu_seconds("Pendulum-v1")
    assert not spread_measured and spread.tolist() == pytest.approx([first.cpu_seconds / 2, first.cpu_seconds])
    with pytest.raises(FileNotFoundError, match="keeps no model"):
        elsewhere.model_path("Pendulum-v1")
    record["machine"] = "another machine"
    (first.archive / "run.json").write_text(json.dumps(record))
    reused = run_all(variants=[variant], log_folder=tmp_path / "x", train=False, **arguments)
    assert "1 of them trained on another machine" in run_counts(reused)
    # other settings are not taken from the archive: that run has its own archive folder, and is trained
    changed = Variant("td3", "td3", ("learning_starts:100", "batch_size:16"))
    other = run_all(variants=[changed], log_folder=tmp_path / "x", train=False, **arguments)[0]
    assert other.returncode is None and other.archive != first.archive
    tampered = {**record, "command": [*record["command"], "--extra"]}  # a record that does not match its folder
    (first.archive / "run.json").write_text(json.dumps(tampered))
    with pytest.raises(ValueError, match="holds the record of another command"):
        run_all(variants=[variant], log_folder=tmp_path / "z", train=False, **arguments)
    (first.archive / "run.json").write_text(json.dumps(record))
    # trained again (--rerun): the new run replaces the archived one, in one rename
    rerun = run_all(variants=[variant], log_folder=tmp_path / "logs", rerun=True, **arguments)[0]
    assert json.loads((rerun.archive / "run.json").read_text())["cpu_seconds"] == rerun.cpu_seconds
    assert sorted(path.name for path in rerun.archive.parent.iterdir()) == sorted({first.archive.name})
    # a run that finished before the archive existed is archived when a later call reads its record
    shutil.rmtree(first.archive)
    again = run_all(variants=[variant], log_folder=tmp_path / "logs", **arguments)[0]
    assert again.reused and not again.archived and json.loads((first.archive / "run.json").read_text())["returncode"] == 0
    # a reconstructed record without timings: reported as not recorded
    record.update(wall_seconds=None, cpu_seconds=None)
    (first.archive / "run.json").write_text(json.dumps(record))
    runs = run_all(variants=[variant], log_folder=tmp_path / "y", train=False, **arguments)
    assert runs[0].archived and np.isnan(runs[0].cpu_seconds)
    table, _ = write_results(runs, "Pendulum-v1", 200, "table", tmp_path, bootstrap_reps=10)
    assert "| td3 | 1 |" in "\n".join(table) and "not recorded" in "\n".join(table)


def test_a_failed_run_is_reported_with_its_error_and_retrained(tmp_path):
    arguments = dict(env_id="Pendulum-v1", seeds=1, steps=200, eval_freq=100, eval_episodes=1, log_folder=tmp_path)
    broken = Variant("td3", "td3", ('policy_kwargs:"dict(rank=3)"',))  # TD3's policy has no rank: the run fails
    failed = run_all(variants=[broken], **arguments)[0]
    assert failed.returncode not in (None, 0) and failed.stderr_tail
    reported = run_all(variants=[broken], train=False, **arguments)[0]  # a later --report-only call still shows it
    assert reported.returncode == failed.returncode and reported.stderr_tail == failed.stderr_tail
    text = "\n".join(unfinished_lines([reported]))
    assert f"Run td3 seed 0 failed (exit {failed.returncode})" in text and "rank" in text  # the error itself


def test_a_run_locked_by_a_live_process_is_left_to_it(tmp_path):
    import os

    arguments = dict(env_id="Pendulum-v1", seeds=1, steps=200, eval_freq=100, eval_episodes=1, log_folder=tmp_path)
    variant = Variant("td3", "td3", ("learning_starts:100", "batch_size:32"))
    lock = tmp_path / "Pendulum-v1_200" / "td3_seed0.lock"
    lock.parent.mkdir()
    lock.write_text(str(os.getpid()))  # this test's process is alive: another worker holds the run
    assert run_all(variants=[variant], **arguments)[0].returncode is None
    lock.write_text("999999999")  # a dead process's lock is taken over
    assert run_all(variants=[variant], **arguments)[0].finished and not lock.exists()


def test_sweeps_only_trains_the_listed_variants_and_reports_the_rest_as_not_run(tmp_path):
    arguments = ["--smoke", "--sweeps", "rank", "--log-folder", str(tmp_path / "logs"), "--output-dir", str(tmp_path)]
    with pytest.raises(SystemExit):
        sweeps.main([*arguments, "--only", "legendre_rank9"])
    text = sweeps.main([*arguments, "--only", "legendre_rank1"]).read_text()
    assert "| legendre_rank1 | 1 |" in text and text.count("not run yet") == 3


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


def test_iqm_intervals_are_the_same_each_time_a_report_is_rewritten():
    finals = {"a": np.array([1.0, 5.0, 2.0, 9.0, 3.0]), "b": np.array([0.0, 1.0, 0.5])}
    np.random.seed(1)
    first = iqm_with_ci(finals, reps=500)
    after = np.random.rand()
    np.random.seed(2)  # another global state: the same intervals, and the global generator is left as it was
    assert iqm_with_ci(finals, reps=500) == first
    np.random.seed(1)
    assert np.random.rand() == after
    assert first["a"][1] < first["a"][0] < first["a"][2]  # a real interval around the point estimate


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


def test_a_run_s_settings_hash_only_the_yaml_entry_it_trains_with(tmp_path):
    yaml_file = tmp_path / "td3.yml"
    yaml_file.write_text("Hopper-v5:\n  n_timesteps: 1000\n  policy: 'MlpPolicy'\nWalker2d-v5:\n  n_timesteps: 10\n")
    digest = yaml_entry_digest(yaml_file, "Hopper-v5")
    yaml_file.write_text(yaml_file.read_text() + "Ant-v5:\n  n_timesteps: 5\n")  # another env's entry added
    assert yaml_entry_digest(yaml_file, "Hopper-v5") == digest
    yaml_file.write_text(yaml_file.read_text().replace("n_timesteps: 1000", "n_timesteps: 2000"))  # its own changed
    assert yaml_entry_digest(yaml_file, "Hopper-v5") != digest
    assert yaml_entry_digest(yaml_file, "Walker2d-v5") != yaml_entry_digest(yaml_file, "Hopper-v5")
    yaml_file.write_text(yaml_file.read_text() + "default:\n  n_timesteps: 7\n")
    assert yaml_entry_digest(yaml_file, "Pendulum-v1") == yaml_entry_digest(yaml_file, "default")
    assert yaml_entry_digest(tmp_path / "absent.yml", "Hopper-v5") == "none"


def test_the_default_archive_folder_is_not_git_ignored():
    """The archive is committed with the results: a .gitignore rule that hides it loses every run with the machine."""
    root = Path(__file__).resolve().parents[1]
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout")
    archive = DEFAULT_OUTPUT_DIR / ARCHIVE_FOLDER_NAME / "Hopper-v5_100000" / "td3_seed0-0123456789abcdef" / "run.json"
    ignored = subprocess.run(["git", "check-ignore", "-q", str(archive)], cwd=root, check=False)
    assert ignored.returncode == 1, f"{archive} is git-ignored: see `git check-ignore -v {archive}`"


def test_regenerating_a_report_keeps_its_hand_written_notes(tmp_path):
    path = tmp_path / "report.md"
    reports.write_report(path, ["# Report", "", "| a | 1 |"])
    notes = [f"{reports.HAND_NOTES_HEADING}; keep them)", "", "- seed 100 was killed and resumed"]
    path.write_text(path.read_text() + "\n" + "\n".join(notes) + "\n")
    reports.write_report(path, ["# Report", "", "| a | 2 |"])
    assert path.read_text().splitlines() == ["# Report", "", "| a | 2 |", "", *notes]
    reports.write_report(path, ["# Report", "", *notes[:1], "- new notes"])  # a report that writes its own: as is
    assert path.read_text().splitlines() == ["# Report", "", *notes[:1], "- new notes"]


def test_summaries_average_the_evaluations_every_run_has(tmp_path):
    """A run rebuilt with its last evaluation only must not truncate the others' curves to their first point."""
    from sb3_qfunctional.compare.statistics import summarise

    variant, runs = Variant("td3", "td3"), []
    for seed, (timesteps, returns) in enumerate([([100, 200, 300], [1.0, 2.0, 3.0]), ([300], [5.0])]):
        archive = tmp_path / f"seed{seed}"
        archive.mkdir()
        np.savez(archive / "evaluations.npz", timesteps=np.array(timesteps), results=np.array(returns)[:, None])
        runs.append(Run(variant, seed, tmp_path, returncode=0, archive=archive, archived=True))
    summary = summarise(runs, "Pendulum-v1", 300)
    assert summary.curves["td3"][0].tolist() == [300]
    assert summary.final_returns["td3"].tolist() == [3.0, 5.0]
    summary = summarise(runs[:1], "Pendulum-v1", 300)
    assert summary.curves["td3"][0].tolist() == [100, 200, 300] and summary.final_returns["td3"].tolist() == [3.0]
    np.savez(tmp_path / "seed1" / "evaluations.npz", timesteps=np.array([250]), results=np.array([[5.0]]))
    with pytest.raises(ValueError, match="no evaluation step in common"):
        summarise(runs, "Pendulum-v1", 300)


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
