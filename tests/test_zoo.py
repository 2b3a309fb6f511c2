"""RL Zoo integration: the entry module, this package's YAMLs, --optimize with several workers."""

import argparse
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import optuna
import pytest
import yaml
from stable_baselines3 import DDPG, SAC, TD3

from sb3_qfunctional import QFunctional, QFunctionalTD3
from sb3_qfunctional.zoo import HYPERPARAMS_SETS, hyperparams_file, main, register, with_default_conf_file
from tests import postgres

ALGOS = ["qfunctional", "qfunctional_td3", "td3", "ddpg", "sac"]
BASELINES = ["td3", "ddpg", "sac", "crossq"]
ALGOS_BY_NAME = {"qfunctional": QFunctional, "qfunctional_td3": QFunctionalTD3}
BASELINE_CLASSES = {"td3": TD3, "ddpg": DDPG, "sac": SAC}
PAPER_TASKS = [
    "Pendulum-v1",
    "Reacher-v5",
    "LunarLanderContinuous-v3",
    "BipedalWalker-v3",
    "Hopper-v5",
    "Walker2d-v5",
    "Ant-v5",
    "Humanoid-v5",
    "HalfCheetah-v5",  # not one of the paper's 8 tasks, but in every paper YAML
]
TINY = ["-params", "learning_starts:50", "batch_size:32", "buffer_size:2000", "n_action_samples:50", "n_bootstrap_samples:50"]


def test_register_adds_both_algorithms_and_their_samplers():
    register()
    from rl_zoo3 import hyperparams_opt, utils

    assert utils.ALGOS["qfunctional"] is QFunctional and utils.ALGOS["qfunctional_td3"] is QFunctionalTD3
    assert {"qfunctional", "qfunctional_td3"} <= set(hyperparams_opt.HYPERPARAMS_SAMPLER)
    assert {"qfunctional", "qfunctional_td3"} <= set(hyperparams_opt.HYPERPARAMS_CONVERTER)


@pytest.mark.parametrize("algo", [QFunctional, QFunctionalTD3])
def test_sampled_hyperparameters_build_a_model_and_convert_back(algo):
    from sb3_qfunctional.common.action_optimizers import ACTION_OPTIMIZERS
    from sb3_qfunctional.common.torch_layers import NORMALIZATIONS
    from sb3_qfunctional.zoo.hyperparams_opt import ACTION_OPTIMIZERS as SAMPLED_OPTIMIZERS
    from sb3_qfunctional.zoo.hyperparams_opt import NORMALIZATIONS as SAMPLED_NORMALIZATIONS
    from sb3_qfunctional.zoo.hyperparams_opt import (
        convert_qfunctional_params,
        convert_qfunctional_td3_params,
        sample_qfunctional_params,
        sample_qfunctional_td3_params,
    )

    sampler, converter = (
        (sample_qfunctional_params, convert_qfunctional_params)
        if algo is QFunctional
        else (sample_qfunctional_td3_params, convert_qfunctional_td3_params)
    )
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    seen = set()
    for _ in range(12):
        trial = study.ask()
        hyperparams = sampler(trial, 1, 1, {})
        assert converter(trial.params) == hyperparams
        seen |= {hyperparams.get("action_optimizer"), hyperparams["policy_kwargs"]["normalization"]}
        model = algo("QFPolicy", "Pendulum-v1", buffer_size=500, **{**hyperparams, "learning_starts": 10})
        model.learn(20)
        study.tell(trial, 0.0)
    # the trials vary the options (12 draws show a normalisation and two optimizers) and choose among all there are
    assert len(seen & set(NORMALIZATIONS)) >= 1 and len(seen & set(ACTION_OPTIMIZERS)) >= 2
    assert set(SAMPLED_OPTIMIZERS.values()) == {None, *ACTION_OPTIMIZERS}
    assert set(SAMPLED_NORMALIZATIONS.values()) == {None, *NORMALIZATIONS}


@pytest.mark.parametrize("algo", ALGOS)
def test_each_paper_yaml_covers_the_paper_tasks_and_says_where_its_numbers_come_from(algo):
    text = hyperparams_file(algo, "paper").read_text()
    assert text.startswith("# ") and "Table" in text.split("\n\n")[0]
    assert sorted(yaml.safe_load(text)) == sorted(PAPER_TASKS)


def test_hyperparameter_files_sit_in_the_top_level_folder_and_ship_in_the_package():
    repository = Path(__file__).parents[1] / "hyperparams"
    assert hyperparams_file("td3").resolve() == (repository / "td3.yml").resolve()  # an editable install maps it
    assert hyperparams_file("td3", "paper").resolve() == (repository / "paper" / "td3.yml").resolve()
    with pytest.raises(ValueError, match=r"Unknown hyperparameter set 'tuned'.*default.*paper"):
        hyperparams_file("td3", "tuned")
    assert sorted(HYPERPARAMS_SETS) == ["default", "paper"]


def test_a_checkout_that_is_not_installed_finds_the_top_level_hyperparameter_folder(monkeypatch):
    import importlib.resources

    def not_installed(package):
        raise ModuleNotFoundError(f"No module named {package!r}")  # what a bare checkout on sys.path gives

    monkeypatch.setattr(importlib.resources, "files", not_installed)
    repository = Path(__file__).parents[1] / "hyperparams"
    assert hyperparams_file("td3") == (repository / "td3.yml").resolve() and hyperparams_file("td3").is_file()
    assert hyperparams_file("qfunctional_td3", "paper") == (repository / "paper" / "qfunctional_td3.yml").resolve()


@pytest.mark.parametrize("algo", BASELINES)
def test_default_baselines_are_rl_zoos_own_tuned_entries(algo):
    """
    The baselines' defaults are the zoo's YAML entries, the MuJoCo ones moved from the -v4 to the -v5 ids; a
    constrained task has the entry of the task it wraps.
    """
    import rl_zoo3

    from sb3_qfunctional.envs.restricted import CONSTRAINED_TASKS

    zoo = yaml.safe_load((Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml").read_text())
    ours = yaml.safe_load(hyperparams_file(algo).read_text())
    assert {"Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5"} <= set(ours)
    for env_id, settings in ours.items():
        zoo_id = CONSTRAINED_TASKS.get(env_id, env_id).replace("-v5", "-v4")
        if zoo_id not in zoo:  # a paper task the zoo tunes no entry for: the paper's (test_..._falls_back_...)
            continue
        assert settings == zoo[zoo_id], env_id


@pytest.mark.parametrize("algo", ["td3", "ddpg", "sac"])
def test_where_rl_zoo_tunes_no_entry_for_a_paper_task_the_default_is_the_papers_and_says_so(algo):
    import rl_zoo3

    zoo = yaml.safe_load((Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml").read_text())
    text = hyperparams_file(algo).read_text()
    ours, papers = yaml.safe_load(text), yaml.safe_load(hyperparams_file(algo, "paper").read_text())
    fallbacks = [task for task in PAPER_TASKS if task.replace("-v5", "-v4") not in zoo]
    assert "Reacher-v5" in fallbacks
    for task in fallbacks:
        assert ours[task] == papers[task], task
        # the line above the entry says where it comes from
        line_above = text.split(f"\n{task}:")[0].splitlines()[-1]
        assert line_above.startswith(f"# Not RL Zoo's: the paper's entry (hyperparams/paper/{algo}.yml)"), task


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algorithm_has_a_default_entry_for_each_paper_task(algo):
    entries = yaml.safe_load(hyperparams_file(algo).read_text())
    assert [task for task in PAPER_TASKS if task not in entries and "default" not in entries] == []


def setup_zoo_model(algo: str, env_id: str, config: Path, folder: Path):  # type: ignore[no-untyped-def]
    register()
    from rl_zoo3.exp_manager import ExperimentManager

    manager = ExperimentManager(
        argparse.Namespace(),
        algo,
        env_id,
        str(folder),
        n_timesteps=1,
        eval_freq=-1,
        config=str(config),
        verbose=0,
        hyperparams={"learning_starts": 0, "buffer_size": 1000},  # small, so that many models fit in a test run
    )
    model, _ = manager.setup_experiment()  # type: ignore[misc]
    return model


def slow_but(fast: set[tuple[str, str]], algos: list[str], tasks: list[str]) -> list:  # type: ignore[type-arg]
    """Every (algo, task) pair, marked ``slow`` but for those in ``fast`` (the default run's representatives)."""
    return [
        pytest.param(algo, task, marks=() if (algo, task) in fast else pytest.mark.slow) for algo in algos for task in tasks
    ]


@pytest.mark.parametrize(
    "algo, env_id", slow_but({("qfunctional_td3", "Hopper-v5"), ("td3", "Reacher-v5")}, ALGOS, PAPER_TASKS)
)
def test_every_paper_yaml_entry_builds_through_the_zoo_and_takes_a_step(algo, env_id, tmp_path):
    model = setup_zoo_model(algo, env_id, hyperparams_file(algo, "paper"), tmp_path)
    # An unknown key would have failed in the algorithm's constructor above.
    model.learn(1)
    assert model.num_timesteps == 1


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["qfunctional", "qfunctional_td3", *BASELINES])
def test_every_default_yaml_entry_builds_through_the_zoo_and_takes_a_step(algo, tmp_path):
    for env_id in yaml.safe_load(hyperparams_file(algo).read_text()):
        if algo == "crossq" and env_id != "Hopper-v5":
            continue  # its [2048, 2048] critics are slow to build; the MuJoCo entries are one shared entry
        model = setup_zoo_model(algo, env_id, hyperparams_file(algo), tmp_path / env_id)
        model.learn(1)
        assert model.num_timesteps >= 1, env_id  # SAC's BipedalWalker entry collects train_freq=64 steps at once


@pytest.mark.parametrize(
    "algo, env_id",
    slow_but({("td3", "Reacher-v5")}, ALGOS, PAPER_TASKS[:8]),  # the task RL Zoo tunes none for
)
def test_every_algorithm_trains_on_each_paper_task_with_the_default_yamls(algo, env_id, tmp_path, monkeypatch):
    """``python -m sb3_qfunctional.zoo train --algo ALGO --env TASK``, as a user types it, for a few steps."""
    monkeypatch.chdir(tmp_path)
    tiny = TINY if algo in ALGOS_BY_NAME else TINY[:4]  # the baselines have no sample counts
    main(["train", "--algo", algo, "--env", env_id, "-n", "60", "--eval-freq", "-1", "-f", "logs", *tiny])
    saved = tmp_path / "logs" / algo / f"{env_id}_1" / f"{env_id}.zip"
    model = (ALGOS_BY_NAME.get(algo) or BASELINE_CLASSES[algo]).load(saved)
    assert model.num_timesteps >= 60 and model._n_updates > 0  # SAC's BipedalWalker entry collects 64 steps at once


def test_default_conf_file_is_this_packages_yaml_unless_given():
    assert with_default_conf_file(["--algo", "td3", "--env", "Hopper-v5"])[-1] == str(hyperparams_file("td3"))
    assert with_default_conf_file(["--algo=qfunctional"])[-1] == str(hyperparams_file("qfunctional"))
    assert with_default_conf_file(["--algo", "td3", "--conf-file", "mine.yml"]) == ["--algo", "td3", "--conf-file", "mine.yml"]
    assert with_default_conf_file(["--algo", "ppo"]) == ["--algo", "ppo"]  # no YAML of ours: the zoo's own


@pytest.mark.parametrize("algo", ["qfunctional", "qfunctional_td3"])
def test_zoo_train_then_enjoy(algo, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    main(["train", "--algo", algo, "--env", "Pendulum-v1", "-n", "300", "--eval-freq", "-1", "-f", "logs", *TINY])
    run = tmp_path / "logs" / algo / "Pendulum-v1_1"
    assert (run / "Pendulum-v1.zip").exists()
    config = (run / "Pendulum-v1" / "config.yml").read_text()
    assert "ClipReward" in config and "legendre" in config  # from this package's YAML
    main(["enjoy", "--algo", algo, "--env", "Pendulum-v1", "-f", "logs", "--no-render", "-n", "50"])
    main(["record_video", "--algo", algo, "--env", "Pendulum-v1", "-f", "logs", "-n", "20"])
    assert list((run / "videos").glob("*.mp4"))


def test_conf_file_overrides_the_packages_yaml(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.yml").write_text(
        "Pendulum-v1:\n  n_timesteps: 200\n  policy: 'QFPolicy'\n  learning_starts: 50\n  batch_size: 16\n"
        "  n_action_samples: 37\n  policy_kwargs: \"dict(basis='fourier', rank=2, net_arch=[16])\"\n"
    )
    main(
        [
            "train",
            "--algo",
            "qfunctional",
            "--env",
            "Pendulum-v1",
            "--eval-freq",
            "-1",
            "-f",
            "logs",
            "--conf-file",
            "mine.yml",
        ]
    )
    model = QFunctional.load(tmp_path / "logs" / "qfunctional" / "Pendulum-v1_1" / "Pendulum-v1.zip")
    assert model.n_action_samples == 37 and model.policy.basis.name == "fourier" and model.num_timesteps == 200


def test_discrete_action_env_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cartpole.yml").write_text("CartPole-v1:\n  n_timesteps: 100\n  policy: 'QFPolicy'\n")
    with pytest.raises(ValueError, match=r"need a gymnasium.spaces.Box, got Discrete\(2\)"):
        main(["train", "--algo", "qfunctional", "--env", "CartPole-v1", "-f", "logs", "--conf-file", "cartpole.yml"])


def test_unknown_script_is_a_usage_error():
    with pytest.raises(SystemExit, match="usage"):
        main(["fly"])


def run_two_tuning_workers(storage: str, tmp_path: Path) -> None:
    """Two concurrent ``--optimize`` worker processes on one study in ``storage``, 2 tiny trials each."""
    command = [sys.executable, "-m", "sb3_qfunctional.zoo", "train", "--algo", "qfunctional_td3", "--env", "Pendulum-v1"]
    command += ["-n", "200", "--optimize", "--n-trials", "2", "--n-jobs", "1", "--storage", storage]
    command += ["--study-name", "shared", "--n-evaluations", "1", "--eval-episodes", "1", "-f", str(tmp_path / "logs")]
    command += ["-params", "learning_starts:50", "buffer_size:2000"]
    workers = [
        subprocess.Popen([*command, "--seed", str(seed)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for seed in (1, 2)
    ]
    for worker in workers:
        stdout, stderr = worker.communicate(timeout=600)
        assert worker.returncode == 0, stderr.decode()[-2000:]
        # Each worker ran its own trials and wrote its report (two reports may share a name: the zoo's has seconds).
        assert "Writing report to" in stdout.decode()


def completed_trials(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    return [trial for trial in study.trials if trial.state == optuna.trial.TrialState.COMPLETE]


@pytest.mark.slow  # among the longest of the default run (pytest --durations)
def test_two_workers_share_one_optuna_study(tmp_path):
    storage = tmp_path / "tune.log"  # a JournalStorage file, as rl_zoo3 reads a path ending in .log
    run_two_tuning_workers(str(storage), tmp_path)
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    study = optuna.load_study(study_name="shared", storage=JournalStorage(JournalFileBackend(str(storage))))
    assert len(study.trials) == 4 and len(completed_trials(study)) == 4  # 2 trials from each worker, all complete


def test_console_script_is_installed():
    script = Path(sys.executable).parent / "sb3-qfunctional-zoo"
    assert script.exists()
    result = subprocess.run([str(script), "fly"], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0 and "usage" in result.stderr


@pytest.mark.slow  # four zoo runs; the report's table is also written by the studies' smoke tests
def test_compare_tool_writes_curves_table_and_speeds(tmp_path):
    from sb3_qfunctional.compare.cli import main as compare

    arguments = ["--env", "Pendulum-v1", "--algos", "qfunctional", "td3", "--seeds", "2", "--steps", "300"]
    arguments += ["--eval-freq", "100", "--eval-episodes", "1", "--params", "learning_starts:100", "batch_size:32"]
    report = compare(
        [*arguments, "--bootstrap-reps", "50", "--log-folder", str(tmp_path / "logs"), "--output-dir", str(tmp_path / "out")]
    )
    text = report.read_text()
    assert (
        "| variant | seeds | final return, mean ± std | IQM [95 % bootstrap CI] | env steps/s (wall) | env steps/s (CPU) |"
        in text
    )
    assert text.count("\n| qfunctional |") == 1 and text.count("\n| td3 |") == 1
    assert "failed (exit" not in text and "Stopped by a signal" not in text and "Not run yet" not in text
    assert (tmp_path / "out" / "compare_Pendulum-v1_300.png").stat().st_size > 10_000
    rows = (tmp_path / "out" / "compare_Pendulum-v1_300.csv").read_text().splitlines()
    assert rows[0] == "variant,seed,timesteps,mean_return" and len(rows) == 1 + 2 * 2 * 3  # 2 algos x 2 seeds x 3 evaluations


@pytest.mark.parametrize("algo", ["qfunctional", "qfunctional_td3"])
def test_the_python_paper_settings_are_the_paper_yamls(algo):
    from torch import nn

    from sb3_qfunctional import paper

    settings = paper.hyperparams(algo)
    zoo_only = {"n_timesteps", "policy", "env_wrapper", "policy_kwargs"}
    for env_id, entry in yaml.safe_load(hyperparams_file(algo, "paper").read_text()).items():
        assert {key: value for key, value in entry.items() if key not in zoo_only} == {
            key: value for key, value in settings.items() if key in entry and key not in zoo_only
        }, env_id
        yaml_policy_kwargs = {"n_critics": ALGOS_BY_NAME[algo].default_n_critics, **eval(entry["policy_kwargs"], {"nn": nn})}
        # the YAML writes interaction_order=None out only where the class default differs (Humanoid-v5's d = 17):
        # test_interaction_order checks that every entry takes the whole basis
        yaml_policy_kwargs.setdefault("interaction_order", None)
        assert yaml_policy_kwargs == {key: value for key, value in settings["policy_kwargs"].items() if key != "normalization"}
        assert entry["env_wrapper"] == [{"gymnasium.wrappers.ClipReward": {"min_reward": -20, "max_reward": 20}}]
    # the keys the YAML leaves to the class defaults are the paper's own (no normalisation, a target network)
    assert settings["policy_kwargs"]["normalization"] is None and settings["target_network"] is True
    model = ALGOS_BY_NAME[algo]("QFPolicy", paper.clip_reward(gym.make("Pendulum-v1")), **paper.hyperparams(algo))
    assert model.learning_rate == 1e-4 and model.policy.rank == 3 and model.env.envs[0].env.__class__.__name__ == "ClipReward"
    with pytest.raises(ValueError, match="Unknown algo 'td3'"):
        paper.hyperparams("td3")


@pytest.fixture(scope="module")
def two_trained_runs(tmp_path_factory) -> Path:
    """Tiny qfunctional_td3 and td3 runs on Pendulum-v1 with three evaluations each, in one log folder."""
    folder = tmp_path_factory.mktemp("plots")
    for algo, params in (("qfunctional_td3", TINY), ("td3", TINY[:4])):  # TD3 has no sample counts
        main(["train", "--algo", algo, "--env", "Pendulum-v1", "-n", "300", "--eval-freq", "100", "--eval-episodes", "2",
              "-f", str(folder / "logs"), "--seed", "0", *params])  # fmt: skip
    # (2 episodes per evaluation: the zoo's all_plots cannot reduce one seed's single episode)
    return folder / "logs"


def test_plots_compares_two_algorithms_side_by_side(two_trained_runs, tmp_path, capsys):
    main(["plots", "--algo", "qfunctional_td3", "td3", "--env", "Pendulum-v1", "-f", str(two_trained_runs),
          "--no-million", "--save-figures", str(tmp_path)])  # fmt: skip
    table = capsys.readouterr().out
    rows = [line for line in table.splitlines() if line.startswith("|Pendulum-v1")]
    assert len(rows) == 1
    cells = [cell.strip() for cell in rows[0].strip("|").split("|")]
    assert len(cells) == 3 and all("+/-" in cell and cell != "0.0 +/- 0.0" for cell in cells[1:])  # both algorithms
    assert "QFUNCTIONAL_TD3" in table and "TD3" in table
    assert (tmp_path / "Pendulum-v1.png").stat().st_size > 0


def test_plots_keeps_the_single_algorithm_form_and_points_plot_train_flags_elsewhere(two_trained_runs, tmp_path, capsys):
    main(["plots", "--algo", "qfunctional_td3", "--env", "Pendulum-v1", "-f", str(two_trained_runs),
          "--save-figures", str(tmp_path)])  # fmt: skip
    assert "QFUNCTIONAL_TD3" in capsys.readouterr().out and (tmp_path / "Pendulum-v1.png").exists()
    with pytest.raises(SystemExit, match="plot_train"):
        main(["plots", "--algo", "qfunctional_td3", "--env", "Pendulum-v1", "-f", str(two_trained_runs), "-x", "time"])
    with pytest.raises(SystemExit, match="plots needs -f"):
        main(["plots", "--algo", "td3", "--env", "Pendulum-v1"])
    with pytest.raises(SystemExit, match="--save-figures needs a folder"):
        main(["plots", "--algo", "td3", "--env", "Pendulum-v1", "-f", "logs", "--save-figures"])


@pytest.mark.slow  # a PostgreSQL server and two tuning workers; test_two_workers_share_one_optuna_study shares a file
def test_two_workers_share_one_study_on_a_real_postgresql_server(tmp_path):
    reason = postgres.missing()
    if reason is not None:
        if postgres.REQUIRED:
            pytest.fail(f"CI needs the PostgreSQL tuning test to run: {reason}")
        pytest.skip(f"PostgreSQL tuning test skipped: {reason}")
    with postgres.throwaway_server() as url:
        # As the README says: create the study once, then start the workers (two workers creating Optuna's tables in
        # an empty database at the same moment collide).
        optuna_cli = Path(sys.executable).parent / "optuna"
        create = [str(optuna_cli), "create-study", "--storage", url, "--study-name", "shared", "--direction", "maximize"]
        subprocess.run(create, check=True, capture_output=True, timeout=120)
        run_two_tuning_workers(url, tmp_path)
        study = optuna.load_study(study_name="shared", storage=url)
        assert len(study.trials) == 4 and len(completed_trials(study)) == 4  # 2 trials from each worker, all complete
        assert {trial.number for trial in study.trials} == {0, 1, 2, 3}


@pytest.mark.parametrize("algo", ["qfunctional", "qfunctional_td3", "td3", "sac", "ddpg", "crossq"])
def test_the_constrained_tasks_take_the_settings_of_the_task_they_wrap(algo):
    from sb3_qfunctional.envs.restricted import CONSTRAINED_TASKS

    settings = yaml.safe_load(hyperparams_file(algo).read_text())
    # qfunctional_td3's MuJoCo entries take the ablations' chosen overrides; its constrained entries keep the paper's
    # settings, with which their benchmark was run (test_benchmarks.py checks both)
    wrapped = yaml.safe_load(hyperparams_file(algo, "paper").read_text()) if algo == "qfunctional_td3" else settings
    for task, base_id in CONSTRAINED_TASKS.items():
        if base_id in wrapped:  # (no file has InvertedPendulum-v5)
            assert settings[task] == wrapped[base_id], task
    assert "HopperRestricted-v5" in settings and "HalfCheetahPowerLimit-v5" in settings
