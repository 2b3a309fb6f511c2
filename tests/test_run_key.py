"""
The run key: what makes a finished run reusable (``compare.runs.Run.settings``, which also names its archive folder)
and a checkpoint resumable (``zoo.run_identity.run_identity``). A Q-functional run is keyed by the training version,
bumped by every change that alters what it trains; a run of SB3's algorithms is not, nor is any run by the package
version.
"""

import functools
import json
from pathlib import Path

import sb3_qfunctional
from sb3_qfunctional.compare.runs import Run, Variant, portable, train_command
from sb3_qfunctional.zoo import run_identity as identity
from sb3_qfunctional.zoo.config import QFUNCTIONAL_ALGOS, hyperparams_file
from sb3_qfunctional.zoo.run_identity import run_identity, training_version, yaml_entry_digest

ROOT = Path(__file__).resolve().parent.parent
ARCHIVE = ROOT / "benchmarks" / "results" / "runs"


def keys(algo: str, tmp_path: Path) -> tuple[dict, str, dict]:
    """A run's settings, its archive folder's hash and the identity its checkpoints are saved with."""
    variant = Variant(algo, algo)
    run = Run(variant, 0, tmp_path / f"{algo}_seed0")
    run.command = train_command("Pendulum-v1", variant, 0, 1000, 500, 1, run.folder)
    arguments = run.command[4:]  # after "python -m sb3_qfunctional.zoo train"
    config = arguments[arguments.index("--conf-file") + 1]
    return run.settings, run.archive_digest(), run_identity(arguments, config, "Pendulum-v1")


def test_a_new_training_version_changes_the_key_of_a_qfunctional_run_and_not_of_a_td3_run(tmp_path, monkeypatch):
    before = {algo: keys(algo, tmp_path) for algo in ("qfunctional_td3", "qfunctional", "td3", "sac")}
    monkeypatch.setattr(identity, "TRAINING_VERSION", "99.0.0")
    after = {algo: keys(algo, tmp_path) for algo in before}
    for algo in ("qfunctional_td3", "qfunctional"):
        assert all(old != new for old, new in zip(before[algo], after[algo], strict=True)), algo
        assert after[algo][0]["sb3_qfunctional"] == "99.0.0"
    for algo in ("td3", "sac"):
        assert before[algo] == after[algo], algo


def test_the_package_version_is_in_no_run_key(tmp_path, monkeypatch):
    before = {algo: keys(algo, tmp_path) for algo in ("qfunctional_td3", "td3")}
    monkeypatch.setattr(sb3_qfunctional, "__version__", "99.0.0")
    assert {algo: keys(algo, tmp_path) for algo in before} == before


def test_the_training_version_is_ours_for_our_algorithms_only():
    assert set(QFUNCTIONAL_ALGOS) == {"qfunctional", "qfunctional_td3"}
    assert {training_version(algo) for algo in QFUNCTIONAL_ALGOS} == {identity.TRAINING_VERSION}
    # the other algorithms keep the value their runs archived before 0.2.0 carry, whatever this package's version
    for algo in ("td3", "ddpg", "sac", "crossq", "tqc", "ppo"):
        assert training_version(algo) == identity.BASELINE_TRAINING_VERSION == "0.1.0"


def archived_records() -> list[tuple[Path, dict]]:
    return [(path.parent, json.loads(path.read_text())) for path in sorted(ARCHIVE.glob("*/*/run.json"))]


def test_every_archive_folder_is_named_by_the_hash_of_its_command_and_settings():
    records = archived_records()
    assert len(records) > 100
    for folder, record in records:
        # a Run with the settings it was archived with, which Run.archive_digest hashes with its portable command
        archived = type("Archived", (Run,), {"settings": record["settings"]})
        run = archived(Variant("any", "td3"), 0, folder, command=["python", *record["command"]])
        assert portable(run.command) == record["command"], folder
        assert folder.name.endswith("-" + run.archive_digest()), folder


@functools.cache
def entry_digest(yaml_file: Path, env_id: str) -> str:
    return yaml_entry_digest(yaml_file, env_id)


def settings_now(record: dict) -> dict:
    """The settings today's code computes for an archived run's command (as ``Run.settings`` does)."""
    command = record["command"]
    algo, env_id = command[command.index("--algo") + 1], command[command.index("--env") + 1]
    conf = command[command.index("--conf-file") + 1] if "--conf-file" in command else None
    yaml_file = ROOT / conf if conf else hyperparams_file(algo)
    return {"yaml_entry_sha256": entry_digest(yaml_file, env_id), "sb3_qfunctional": training_version(algo)}


def name(folder: Path) -> str:
    return f"{folder.parent.name}/{folder.name}"


def is_qfunctional(record: dict) -> bool:
    return record["command"][record["command"].index("--algo") + 1] in QFUNCTIONAL_ALGOS


def test_the_archived_baseline_runs_are_still_found():
    """SB3's algorithms' archived runs keep their keys whatever this package's code becomes (unless their entry is edited)."""
    records = [(folder, record) for folder, record in archived_records() if not is_qfunctional(record)]
    assert len(records) > 20
    assert [name(folder) for folder, record in records if settings_now(record) != record["settings"]] == []


def test_the_archived_qfunctional_runs_of_this_training_version_are_still_found():
    """
    Until ``TRAINING_VERSION`` is bumped, the Q-functionals' archived runs keep their keys too, except those whose
    YAML entry changed since: Ant-v5 seed 0 of the sample-efficiency study (before 0.2.0), that study's seeds 0-4
    on the three tasks whose shipped entries took issue 39's choice (their study is trained again with them), and the
    Humanoid-v5 study's seeds 0-2 of its first rule (not the shipped entry's runs of those seeds, archived beside
    them), which ``benchmarks.humanoid`` reports under the entry they were trained with (``FIRST_RULE``).
    """
    from benchmarks.humanoid import FIRST_RULE_ENTRY

    entry_changed = (
        "Ant-v5_100000/qfunctional_td3_seed0-",
        *(f"{task}_100000/qfunctional_td3_seed{seed}-" for task in ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5")
          for seed in range(5)),
        *(f"Humanoid-v5_100000/qfunctional_td3_seed{seed}-" for seed in range(3)),
    )  # fmt: skip
    # the first rule's runs carry its entry, one per seed; the shipped entry's runs of those seeds are found as they are
    humanoid = [(folder, record) for folder, record in archived_records() if name(folder).startswith(entry_changed[-3:])]
    first_rule = [folder for folder, record in humanoid if record["settings"]["yaml_entry_sha256"] == FIRST_RULE_ENTRY]
    assert sorted(folder.name.split("-")[0] for folder in first_rule) == [f"qfunctional_td3_seed{seed}" for seed in range(3)]
    shipped = [(folder, record) for folder, record in humanoid if folder not in first_rule]
    assert [name(folder) for folder, record in shipped if settings_now(record) != record["settings"]] == []
    records = [
        (folder, record)
        for folder, record in archived_records()
        if is_qfunctional(record) and record["settings"]["sb3_qfunctional"] == identity.TRAINING_VERSION
    ]  # fmt: skip
    stale = sorted(name(folder) for folder, record in records if settings_now(record) != record["settings"])
    assert [folder for folder in stale if not folder.startswith(entry_changed)] == []
    matched = sorted(prefix for prefix in entry_changed for folder in stale if folder.startswith(prefix))
    assert matched == sorted(entry_changed)  # each of them is stale, once
