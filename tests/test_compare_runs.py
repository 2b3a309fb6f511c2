"""The compare tool's runs: they resume, stop, lock, archive and are reused; the reports keep their notes."""

import json
import shutil
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_qfunctional.compare import machine, reports
from sb3_qfunctional.compare.cli import ARCHIVE_FOLDER_NAME, DEFAULT_OUTPUT_DIR
from sb3_qfunctional.compare.reports import run_counts, unfinished_lines, write_results
from sb3_qfunctional.compare.runs import Run, Variant, portable, run_all, run_one, train_command
from sb3_qfunctional.compare.statistics import iqm_with_ci
from sb3_qfunctional.zoo import hyperparams_file
from sb3_qfunctional.zoo.evaluation_clock import EVALUATION_CLOCK_FILE
from sb3_qfunctional.zoo.run_identity import yaml_entry_digest


def test_machine_description_names_the_library_versions(monkeypatch):
    import stable_baselines3

    assert f"stable-baselines3 {stable_baselines3.__version__}" in machine.machine_description()
    assert f"gymnasium {gym.__version__}" in machine.machine_description()
    monkeypatch.setattr(machine, "LIBRARIES", ("torch", "no-such-package-here"))
    assert machine.library_versions() == {"torch": th.__version__, "no-such-package-here": "not installed"}


def test_a_run_records_the_library_versions_of_its_start_and_any_installed_while_it_trained(tmp_path, monkeypatch):
    from sb3_qfunctional.compare import runs

    readings = iter([{"torch": "2.13.0", "mujoco": "4.2.0"}, {"torch": "2.13.0", "mujoco": "4.1.0"}])
    monkeypatch.setattr(runs, "library_versions", lambda: next(readings))  # one reading as it starts, one at its end
    arguments = dict(env_id="Pendulum-v1", seeds=1, steps=100, eval_freq=100, eval_episodes=1, log_folder=tmp_path)
    threads = th.get_num_threads()
    th.set_num_threads(3)  # this process's threads, not the training process's (which is given one)
    try:
        run = run_all(variants=[Variant("td3", "td3", ("learning_starts:50", "batch_size:16"))], **arguments)[0]
    finally:
        th.set_num_threads(threads)
    record = json.loads((run.folder / "run.json").read_text())
    assert record["libraries"] == {"torch": "2.13.0", "mujoco": "4.2.0"}  # what the training process loaded
    assert record["libraries_changed_during_run"] == {"mujoco": ["4.2.0", "4.1.0"]}
    assert ", mujoco 4.2.0; run on " in record["machine"]  # its machine line names the same versions
    assert f"torch {th.__version__} (1 threads)" in record["machine"]  # and the training process's threads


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
    threads = th.get_num_threads()
    th.set_num_threads(3)  # a report written by a process with other threads than the training ones
    try:
        assert "trained on" not in run_counts([again])  # is still on the machine the run trained on
    finally:
        th.set_num_threads(threads)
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


@pytest.mark.slow  # among the longest of the default run (pytest --durations)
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
    assert record["machine"].startswith(machine.machine_description(dated=False, threads=1) + "; run on ")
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


def test_runs_of_an_entry_changed_since_are_reported_from_the_archive_and_never_trained(tmp_path, monkeypatch):
    from sb3_qfunctional.compare import runs as runs_module

    archive = tmp_path / "runs"
    arguments = dict(env_id="Pendulum-v1", seeds=1, steps=200, eval_freq=100, eval_episodes=1, archive_folder=archive)
    params = ("learning_starts:100", "batch_size:32")
    first = run_all(variants=[Variant("td3", "td3", params)], log_folder=tmp_path / "logs", **arguments)[0]
    trained_with = first.settings["yaml_entry_sha256"]
    monkeypatch.setattr(runs_module, "yaml_entry_digest", lambda *_: "feedfacefeedface")  # the entry is edited
    now = run_all(variants=[Variant("td3", "td3", params)], log_folder=tmp_path / "new", train=False, **arguments)[0]
    assert now.returncode is None  # the entry as it is now has no finished run
    # the earlier entry's runs, under its digest: from the archive, though the log folder holds a run of other settings
    (tmp_path / "logs" / "Pendulum-v1_200" / "td3_seed0" / "run.json").write_text(
        json.dumps({**json.loads((first.folder / "run.json").read_text()), "settings": now.settings})
    )
    before = Variant("td3_before", "td3", params, folder="td3", archived_entry=trained_with)
    reused = run_all(variants=[before], log_folder=tmp_path / "logs", **arguments)[0]
    assert reused.archived and reused.archive == first.archive and reused.cpu_seconds == first.cpu_seconds
    np.testing.assert_array_equal(reused.evaluations("Pendulum-v1")[1], first.evaluations("Pendulum-v1")[1])
    # one the archive lacks is not trained: the entry it names is gone
    lost = Variant("td3_lost", "td3", params, archived_entry="0123456789abcdef")
    missing = run_all(variants=[lost], log_folder=tmp_path / "logs", **arguments)[0]
    assert missing.returncode is None and not missing.folder.exists()
    assert "not trainable (their YAML entry has changed since): td3_lost seed 0" in " ".join(unfinished_lines([missing]))
    assert "Not run yet" not in " ".join(unfinished_lines([missing]))
    with pytest.raises(ValueError, match="16 hex digits"):
        Variant("td3_bad", "td3", archived_entry="not-a-digest")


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


def test_a_resumed_run_records_every_resume_even_those_of_attempts_killed_with_the_tool(tmp_path, monkeypatch):
    """Attempt 1 was killed, attempt 2 resumed at 150 and was killed with the tool (no run.json), attempt 3 resumes."""
    import sys

    from sb3_qfunctional.compare import runs
    from sb3_qfunctional.zoo.run_identity import run_identity

    variant = Variant("qf", "qfunctional_td3", ("learning_starts:100",))
    run = Run(variant, 0, tmp_path / "qf_seed0")
    run.command = train_command("Pendulum-v1", variant, 0, 1200, 300, 1, run.folder, save_freq=300)
    arguments = run.command[4:]
    checkpoint = run.folder / "qfunctional_td3" / "Pendulum-v1_1" / "checkpoint_300"
    checkpoint.mkdir(parents=True)
    state = {"num_timesteps": 300, "files": [], "cpu_seconds": 7.0, "wall_seconds": 9.0}
    metadata = run_identity(arguments, arguments[arguments.index("--conf-file") + 1], "Pendulum-v1")
    (checkpoint / "state.json").write_text(json.dumps({**state, "metadata": metadata}))
    (run.folder / "stderr.txt").write_text(f"a warning\n{runs.RESUME_MARKER.format(150)}\nanother line\n")
    started, popen = [], subprocess.Popen

    def zoo(command, **kwargs):  # the zoo's training process, as if killed again at once (its checkpoint left)
        if command != run.command:  # the machine description's own calls
            return popen(command, **kwargs)
        started.append(command)
        return popen([sys.executable, "-c", "pass"], **kwargs)

    monkeypatch.setattr(runs.subprocess, "Popen", zoo)
    run.returncode = -9
    runs._train(run)
    record = json.loads((run.folder / "run.json").read_text())
    assert started == [run.command] and record["resumed_at_steps"] == [150, 300]
    assert record["cpu_seconds"] >= 7.0 and record["returncode"] < 0  # not finished: the checkpoint is still there
    assert runs.earlier_resumes(run.folder) == [150, 300]  # this attempt's marker, for the next one
    assert runs.earlier_resumes(tmp_path / "missing") == []
