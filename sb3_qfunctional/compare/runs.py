"""
The runs of a comparison: the ``Variant`` and ``Run`` model, the training subprocesses (``run_all``, ``run_one``), the
locks that keep two calls from training one run, the signals that stop a run (a killed one is resumed from its
checkpoint), and the archive that finished runs are reused from on any machine. See ``sb3_qfunctional.compare.cli``
for the rules as a user sees them.
"""

import datetime
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Collection, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_qfunctional.compare.machine import library_versions, machine_description
from sb3_qfunctional.zoo.checkpoints import Checkpoint, find_checkpoint
from sb3_qfunctional.zoo.config import hyperparams_file, zoo_train_config
from sb3_qfunctional.zoo.evaluation_clock import EVALUATION_CLOCK_FILE
from sb3_qfunctional.zoo.run_identity import resumable, run_identity, training_version, yaml_entry_digest

TRAINING_THREADS = 1  # torch's intra-op threads in each training process (set through OMP_NUM_THREADS)


@dataclass(frozen=True)
class Variant:
    """
    One line of a comparison: an RL Zoo algorithm with this package's YAML settings and optional overrides.

    :param label: name in tables and plots, and of the run folders (letters, digits, ``_``, ``-``, ``.``)
    :param algo: the zoo's algorithm name (``qfunctional_td3``, ``td3``, ...)
    :param params: overrides passed to the zoo's ``-params`` (``key:value`` strings)
    :param folder: name of the run folders (``<folder>_seed<n>``) when not ``label``: two tools whose variants have
        the same algorithm and overrides under different labels share their runs by naming the same folder
    :param hyperparams: which of this package's hyperparameter sets (``sb3_qfunctional.zoo.HYPERPARAMS_SETS``) the
        YAML file comes from
    :param archived_entry: for runs trained with an earlier version of the YAML entry: that entry's
        ``yaml_entry_sha256`` (16 hex digits, from the runs' archived ``run.json``). The variant's runs are then taken
        from the archive only, under that digest, and never trained (the entry they name is gone); ``""``: the
        entry as it is now
    """

    label: str
    algo: str
    params: tuple[str, ...] = ()
    folder: str = ""
    hyperparams: str = "default"
    archived_entry: str = ""

    def __post_init__(self) -> None:
        for name in (self.label, self.folder or self.label):
            if not name or not all(char.isalnum() or char in "_-." for char in name):
                raise ValueError(f"Variant label and folder must be letters, digits, '_', '-' or '.', got {name!r}")
        if self.archived_entry and not (
            len(self.archived_entry) == 16 and all(char in "0123456789abcdef" for char in self.archived_entry)
        ):
            raise ValueError(f"archived_entry must be a yaml_entry_sha256 (16 hex digits), got {self.archived_entry!r}")
        self.yaml_file()  # an unknown hyperparameter set is an error here, not in the zoo process

    def yaml_file(self) -> Path:
        """This package's YAML file for the variant's algorithm and set (when it does not exist, the zoo's own)."""
        return hyperparams_file(self.algo, self.hyperparams)


@dataclass
class Run:
    """One training run (a variant and a seed) and what it left behind in its folder."""

    variant: Variant
    seed: int
    folder: Path
    command: list[str] = field(default_factory=list)
    wall_seconds: float = float("nan")
    cpu_seconds: float = float("nan")
    returncode: int | None = None  # None: not run (yet)
    stderr_tail: str = ""
    reused: bool = False
    archive: Path | None = None  # where the finished run's record and evaluations are archived (None: not archived)
    archived: bool = False  # reused from the archive rather than from its log folder
    machine: str = ""  # the machine that trained it, where recorded
    monitor: dict[str, float] = field(default_factory=dict)  # training-episode totals (``monitor_totals``)

    @property
    def finished(self) -> bool:
        return self.returncode == 0

    @property
    def env_id(self) -> str:
        """The env of the run's command (``""`` while it has none)."""
        return self.command[self.command.index("--env") + 1] if "--env" in self.command[:-1] else ""

    def checkpoint(self) -> Checkpoint | None:
        """The newest complete checkpoint in the run's newest zoo folder (the one its command resumes), if any."""
        try:
            return find_checkpoint(self._zoo_folder(self.env_id))
        except (FileNotFoundError, ValueError):  # no zoo folder yet (or no command)
            return None

    def _zoo_folder(self, env_id: str) -> Path:
        folders = sorted(
            self.folder.glob(f"{self.variant.algo}/{env_id}_*"), key=lambda path: int(path.name.rsplit("_", 1)[1])
        )
        if not folders:
            raise FileNotFoundError(f"no zoo log folder for {self.variant.label} seed {self.seed} under {self.folder}")
        return folders[-1]

    def evaluations(self, env_id: str) -> tuple[np.ndarray, np.ndarray]:
        """Timesteps ``[n_evals]`` and mean deterministic returns ``[n_evals]`` from the zoo's ``evaluations.npz``."""
        if self.archived and self.archive is not None:
            path = self.archive / "evaluations.npz"
        else:
            path = self._zoo_folder(env_id) / "evaluations.npz"
        data = np.load(path)
        return data["timesteps"], data["results"].mean(axis=1)

    def evaluation_cpu_seconds(self, env_id: str) -> tuple[np.ndarray, bool]:
        """
        The training process's CPU seconds when each evaluation of ``evaluations`` finished, and whether they were
        measured: from the run's clock (``zoo.evaluation_clock.EVALUATION_CLOCK_FILE``) where it has one for every
        evaluation (measured); otherwise the run's total ``cpu_seconds`` spread over the steps in proportion (a run
        archived before the clock existed), not measured.
        """
        timesteps, _ = self.evaluations(env_id)
        folder = self.archive if self.archived and self.archive is not None else self._zoo_folder(env_id)
        path = folder / EVALUATION_CLOCK_FILE
        if path.exists():
            clock = json.loads(path.read_text())
            if [int(step) for step in clock["timesteps"]] == [int(step) for step in timesteps]:
                return np.asarray(clock["cpu_seconds"], dtype=float), True
        final_steps = float(timesteps[-1]) if len(timesteps) else float("nan")
        return self.cpu_seconds * np.asarray(timesteps, dtype=float) / final_steps, False

    def model_path(self, env_id: str) -> Path:
        """The final model the zoo saved (``<env>.zip``), for loading with ``Algorithm.load``."""
        if self.archived:
            raise FileNotFoundError(
                f"{self.variant.label} seed {self.seed} was reused from the archive {self.archive}, which keeps no "
                f"model; train it here (--rerun, or delete its archive folder) to have one under {self.folder}"
            )
        return self._zoo_folder(env_id) / f"{env_id}.zip"

    def load_model(self, env_id: str, **kwargs: Any) -> Any:
        """The final model, loaded with the zoo's class for this run's algorithm (``kwargs`` go to ``load``)."""
        from rl_zoo3.utils import ALGOS

        from sb3_qfunctional.zoo.cli import register

        register()
        return ALGOS[self.variant.algo].load(self.model_path(env_id), **kwargs)

    def load_record(self) -> None:
        """
        Take the outcome of an earlier call from this folder's ``run.json``: a finished run (``reused``), or a failed
        one (its exit status and stderr, to report; it is trained again). A finished run of different settings is an
        error rather than something to delete. Where the folder holds no finished run, the archive's run of the same
        command and settings is taken instead (``archived``); a finished run that the archive lacks is archived.
        """
        if self.variant.archived_entry:  # its log folder may hold a run of the entry as it is now: only the archive
            self._load_archived()
            return
        record = _read_record(self.folder)
        if not record or record.get("returncode") != 0:
            if self._load_archived():
                return
        if not record:
            return
        same_command = comparable(record.get("command") or []) == comparable(self.command)
        settings = record.get("settings", self.settings)  # absent from records of older versions
        if record.get("returncode") == 0 and not (same_command and settings == self.settings):
            raise ValueError(
                f"{self.folder} holds a finished run with other settings (command {record.get('command')}, "
                f"settings {settings}); use another --log-folder, or --rerun to replace it"
            )
        if record.get("returncode") == 0:
            self._reuse(record)
            if self.archive is not None and not _read_record(self.archive):
                self.save_to_archive(record)  # finished before archiving existed, or archived elsewhere
        else:
            self.returncode = record.get("returncode")
            self.stderr_tail = _read_tail(self.folder / "stderr.txt")

    def _load_archived(self) -> bool:
        """Take the run from the archive when it holds a finished run of the same command and settings."""
        record = _read_record(self.archive) if self.archive is not None else {}
        if record.get("returncode") != 0:
            return False
        if record.get("command") != portable(self.command) or record.get("settings") != self.settings:
            raise ValueError(f"{self.archive} holds the record of another command or settings than its name says")
        self._reuse(record)
        self.archived = True
        return True

    def _reuse(self, record: dict[str, Any]) -> None:
        """Take a finished run's times, machine and monitor totals from its record."""
        self.wall_seconds, self.cpu_seconds = _seconds(record["wall_seconds"]), _seconds(record["cpu_seconds"])
        self.returncode, self.reused, self.machine = 0, True, record.get("machine", "")
        self.monitor = record.get("monitor", {})

    def archive_digest(self) -> str:
        """The hash (16 hex digits) of the run's portable command and settings that names its archive folder."""
        identity = json.dumps({"command": portable(self.command), "settings": self.settings}, sort_keys=True)
        return hashlib.sha256(identity.encode()).hexdigest()[:16]

    def save_to_archive(self, record: dict[str, Any]) -> None:
        """
        Copy a finished run's record (its command made portable), ``evaluations.npz`` and the CPU clock of its
        evaluations (where it has one) to the archive: written in a temporary folder, then renamed, so that an archive
        folder is complete or absent.
        """
        if self.archive is None:
            return
        self.archive.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{self.archive.name}.", dir=self.archive.parent))
        zoo_folder = self._zoo_folder(self.env_id)
        shutil.copyfile(zoo_folder / "evaluations.npz", staging / "evaluations.npz")
        if (zoo_folder / EVALUATION_CLOCK_FILE).exists():
            shutil.copyfile(zoo_folder / EVALUATION_CLOCK_FILE, staging / EVALUATION_CLOCK_FILE)
        record = {**record, "command": portable(self.command)}
        (staging / "run.json").write_text(json.dumps(record, indent=1) + "\n")
        if self.archive.exists():  # the same command and settings trained again (--rerun): the new run replaces it
            replaced = self.archive.with_name(f".{self.archive.name}.replaced")
            shutil.rmtree(replaced, ignore_errors=True)
            self.archive.rename(replaced)
            shutil.rmtree(replaced)
        staging.rename(self.archive)

    @property
    def settings(self) -> dict[str, str]:
        """
        What the command line does not show: the hash of the YAML entry the zoo trains this run's env with, and the
        training version of the run's algorithm (``zoo.run_identity.training_version``: bumped by the changes to the
        Q-functionals' code that alter what they train; fixed for the other algorithms). Only that entry counts, so
        that adding or editing another env's entry leaves finished runs reusable.
        """
        return {
            "yaml_entry_sha256": self.variant.archived_entry or yaml_entry_digest(self.variant.yaml_file(), self.env_id),
            "sb3_qfunctional": training_version(self.variant.algo),
        }


def _read_record(folder: Path) -> dict[str, Any]:
    try:
        return dict(json.loads((folder / "run.json").read_text()))
    except (OSError, ValueError):
        return {}


def monitor_totals(folder: Path) -> dict[str, float]:
    """
    Totals over the training episodes in the ``*.monitor.csv`` files under ``folder`` (SB3's ``Monitor``): the number
    of episodes, of steps (``l``) and the sum of every other numeric column but the return and the time (the
    ``info_keywords``, e.g. ``episode_violations``). An unfinished last episode is not in them.
    """
    import csv

    totals: dict[str, float] = {"episodes": 0.0, "steps": 0.0}
    for path in sorted(folder.glob("**/*.monitor.csv")):
        with open(path) as handle:
            handle.readline()  # the JSON header
            for row in csv.DictReader(handle):
                totals["episodes"] += 1
                totals["steps"] += float(row["l"])
                for key, value in row.items():
                    if key not in ("r", "l", "t"):
                        try:
                            totals[key] = totals.get(key, 0.0) + float(value)
                        except (TypeError, ValueError):
                            pass  # not a number (e.g. a bool logged as text)
    return totals


def _seconds(value: float | None) -> float:
    """A recorded duration; NaN where the record has none (a run reconstructed from a committed CSV)."""
    return float("nan") if value is None else float(value)


def _read_tail(path: Path, n_chars: int = 3000) -> str:
    try:
        return path.read_text()[-n_chars:]
    except OSError:
        return ""


def comparable(command: Sequence[str]) -> list[str]:
    """
    A run's command without the interpreter's path and the checkpoint interval (which does not change the result),
    and with the log folder resolved (however it was spelled).
    """
    command = list(command[1:])
    if "--save-freq" in command[:-1]:
        index = command.index("--save-freq")
        del command[index : index + 2]
    for index, argument in enumerate(command[:-1]):
        if argument == "-f":
            command[index + 1] = str(Path(command[index + 1]).resolve())
    return command


def portable(command: Sequence[str]) -> list[str]:
    """
    ``comparable`` without this machine's paths, for the archive: the run folder becomes ``<run folder>`` (the
    archive's own folder names the run) and the YAML file its path from the ``hyperparams`` folder (its contents are
    compared through the settings' hash).
    """
    command = comparable(command)
    for index, argument in enumerate(command[:-1]):
        if argument == "-f":
            command[index + 1] = "<run folder>"
        elif argument == "--conf-file":
            parts = Path(command[index + 1]).parts
            if "hyperparams" in parts:
                command[index + 1] = "/".join(parts[len(parts) - 1 - parts[::-1].index("hyperparams") :])
    return command


def train_command(
    env_id: str,
    variant: Variant,
    seed: int,
    steps: int,
    eval_freq: int,
    eval_episodes: int,
    folder: Path,
    save_freq: int = 0,
) -> list[str]:
    """The zoo command line of one run (``save_freq`` > 0: save a checkpoint to resume from every so many steps)."""
    command = [sys.executable, "-m", "sb3_qfunctional.zoo", "train", "--algo", variant.algo, "--env", env_id]
    command += ["-n", str(steps), "--seed", str(seed), "-f", str(folder)]
    command += ["--eval-freq", str(eval_freq), "--eval-episodes", str(eval_episodes), "--n-eval-envs", "1"]
    if save_freq > 0:
        command += ["--save-freq", str(save_freq)]
    if variant.yaml_file().is_file():
        command += ["--conf-file", str(variant.yaml_file())]
    if variant.params:
        command += ["-params", *variant.params]
    return command


def run_one(run: Run, recheck: bool = True) -> Run:
    """
    Train one run in a fresh folder (one torch thread) and record its wall-clock and CPU time in ``run.json``.
    A lock file beside the folder keeps a second process (another call on the same log folder) from training the
    same run at the same time: that process skips it. With ``recheck``, a run that another process finished in the
    meantime is taken from its record instead of trained again.
    """
    lock = run.folder.with_name(run.folder.name + ".lock")
    if not _acquire(lock):
        return run
    try:
        if recheck:
            run.load_record()  # another process may have finished it since this call looked
            if run.finished:
                return run
        return _train(run, resume=recheck)  # --rerun (no recheck) trains from the start
    finally:
        lock.unlink(missing_ok=True)


def _acquire(lock: Path) -> bool:
    """Create ``lock`` holding this process's id; False if a live process holds it (a dead one's lock is taken over)."""
    lock.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(2):
        try:
            descriptor = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                os.kill(int(lock.read_text() or "0"), 0)
                return False  # held by a live process
            except (ProcessLookupError, ValueError):
                lock.unlink(missing_ok=True)  # stale: its process is gone
                continue
            except PermissionError:
                return False  # a live process of another user
        with os.fdopen(descriptor, "w") as handle:
            handle.write(str(os.getpid()))
        return True
    return False


def resumable_checkpoint(run: Run) -> Checkpoint | None:
    """
    The checkpoint that the run's zoo command resumes from, by the zoo's own rule (the newest run folder, a checkpoint
    saved by the same command line, YAML entry for the env and training version: ``zoo.run_identity``),
    when the last attempt was killed (no ``run.json``, or one that says a signal stopped it). None after an error, or
    when there is no such checkpoint.
    """
    if run.returncode is not None and run.returncode >= 0:
        return None
    checkpoint = run.checkpoint()
    if checkpoint is None:
        return None
    arguments, config = zoo_train_config(run.command[4:])  # after "... zoo train": what the zoo's manager sees
    return checkpoint if resumable(checkpoint, run_identity(arguments, config, run.env_id)) else None


#: The line a resumed attempt writes to the run's ``stderr.txt`` (appended to across attempts) before it starts
RESUME_MARKER = "--- resumed at step {} ---"


def earlier_resumes(folder: Path) -> list[int]:
    """
    The steps at which the earlier attempts of the run in ``folder`` resumed, from the markers in its ``stderr.txt``,
    oldest first. Not from its ``run.json``: an attempt killed with the tool that started it writes none, so the record
    would lose the resumes before it.
    """
    pattern = re.compile(re.escape(RESUME_MARKER).replace(r"\{\}", r"(\d+)"))
    try:
        lines = (folder / "stderr.txt").read_text(errors="replace").splitlines()
    except OSError:
        return []
    return [int(match.group(1)) for line in lines if (match := pattern.fullmatch(line))]


def _libraries_changed(at_start: dict[str, str]) -> dict[str, dict[str, list[str]]]:
    """
    ``{"libraries_changed_during_run": {name: [at start, at end]}}`` for the libraries installed anew while the run
    trained (the run loaded the versions of its start; the record says the disk changed under it), else ``{}``.
    """
    at_end = library_versions()
    changed = {}
    for name, version in at_start.items():
        now = at_end.get(name, "not installed")
        if now != version:
            changed[name] = [version, now]
    return {"libraries_changed_during_run": changed} if changed else {}


def _train(run: Run, resume: bool = True) -> Run:
    threads = str(TRAINING_THREADS)
    environment = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads, "MPLBACKEND": "Agg"}
    checkpoint = resumable_checkpoint(run) if resume else None
    previous_attempts: dict[str, Any] = {"resumed_at_steps": [], "cpu_seconds": 0.0, "wall_seconds": 0.0}
    if checkpoint is None:
        shutil.rmtree(run.folder, ignore_errors=True)
        run.folder.mkdir(parents=True)
    else:
        previous_attempts = {
            "resumed_at_steps": [*earlier_resumes(run.folder), checkpoint.num_timesteps],
            "cpu_seconds": checkpoint.state["cpu_seconds"],
            "wall_seconds": checkpoint.state["wall_seconds"],
        }
    mode = "w" if checkpoint is None else "a"  # a resumed run's logs go on after the killed attempt's
    # What the training process loads: read as it starts, since an install during a long run changes what is on disk
    libraries = library_versions()
    start = time.perf_counter()
    with open(run.folder / "stdout.txt", mode) as stdout, open(run.folder / "stderr.txt", mode) as stderr:
        if checkpoint is not None:
            print(RESUME_MARKER.format(checkpoint.num_timesteps), file=stderr, flush=True)
        process = subprocess.Popen(run.command, env=environment, stdout=stdout, stderr=stderr)
        _, status, usage = os.wait4(process.pid, 0)  # wait4: the child's CPU time comes with its exit status
    process.returncode = run.returncode = os.waitstatus_to_exitcode(status)
    run.wall_seconds = time.perf_counter() - start + previous_attempts["wall_seconds"]
    run.cpu_seconds = usage.ru_utime + usage.ru_stime + previous_attempts["cpu_seconds"]
    run.stderr_tail = _read_tail(run.folder / "stderr.txt")
    if run.returncode == 0 and run.checkpoint() is not None:
        # The zoo exits 0 after Ctrl-C too, with its checkpoint left: the run is not finished (the next call resumes).
        run.returncode = -int(signal.SIGINT)
    if run.returncode == 0:  # the zoo's rl_model_<steps>_steps.zip snapshots: not needed once the run is done
        for snapshot in run.folder.glob("*/*/rl_model_*_steps.zip"):
            snapshot.unlink()
    # The versions and the torch threads the run trained with (its process's, not this one's)
    run.machine = machine_description(libraries=libraries, threads=TRAINING_THREADS)
    if run.returncode == 0:
        run.monitor = monitor_totals(run.folder)
    record = {
        "command": run.command,
        "settings": run.settings,
        "libraries": libraries,  # recorded, not compared: an upgrade does not invalidate finished runs
        **_libraries_changed(libraries),
        "machine": run.machine,
        "monitor": run.monitor,
        "returncode": run.returncode,
        "wall_seconds": run.wall_seconds,
        "cpu_seconds": run.cpu_seconds,
        "resumed_at_steps": previous_attempts["resumed_at_steps"],
        "finished_at": datetime.datetime.now().isoformat(timespec="seconds"),
    }
    (run.folder / "run.json").write_text(json.dumps(record, indent=1) + "\n")
    if run.finished:
        run.save_to_archive(record)
    return run


def run_all(
    env_id: str,
    variants: Sequence[Variant],
    seeds: int,
    steps: int,
    eval_freq: int,
    eval_episodes: int,
    log_folder: Path,
    jobs: int = 2,
    rerun: bool = False,
    train: bool = True,
    only: Collection[str] | None = None,
    first_seed: int = 0,
    save_freq: int = 0,
    archive_folder: Path | None = None,
) -> list[Run]:
    """
    Train (or reuse) every (variant, seed) run; seed-major order, so an interrupted call leaves whole seeds.

    A file named ``STOP`` in ``<log_folder>/<env>_<steps>`` stops new runs from starting (the running ones
    finish and are recorded), to free the machine without losing work.

    :param rerun: retrain runs that have already finished
    :param train: False to only collect the runs that have finished (the others come back with ``returncode=None``,
        or the exit status of their last failed attempt)
    :param only: train only the variants with these labels (all runs are collected and returned)
    :param first_seed: the seeds are ``first_seed .. first_seed + seeds - 1`` (e.g. 100 for settings chosen on seeds
        that are not reported)
    :param save_freq: steps between the checkpoints that a killed run resumes from (0: none; a killed run is then
        trained again from the start)
    :param archive_folder: where finished runs are archived and looked up (``<archive_folder>/<env>_<steps>/<run
        folder>-<Run.archive_digest>``; None: no archive)
    """
    labels = [variant.label for variant in variants]
    if len(set(labels)) != len(labels):
        raise ValueError(f"Variant labels must be unique, got {labels}")
    root = Path(log_folder) / f"{env_id}_{steps}"
    runs = []
    for seed in range(first_seed, first_seed + seeds):
        for variant in variants:
            name = f"{variant.folder or variant.label}_seed{seed}"
            run = Run(variant, seed, root / name)
            run.command = train_command(env_id, variant, seed, steps, eval_freq, eval_episodes, run.folder, save_freq)
            if archive_folder is not None:  # one folder per command and settings: two studies never share one
                run.archive = Path(archive_folder) / root.name / f"{name}-{run.archive_digest()}"
            if not rerun:
                run.load_record()
            runs.append(run)
    pending = [
        run
        for run in runs
        if not run.finished and not run.variant.archived_entry and (only is None or run.variant.label in only)
    ]
    stop_file = root / "STOP"
    if train and pending and stop_file.exists():
        print(f"{stop_file} exists: no new runs start (delete it to train)", file=sys.stderr)

    def start(run: Run) -> Run:
        return run if stop_file.exists() else run_one(run, recheck=not rerun)

    if train and pending:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            list(pool.map(start, pending))
    return runs
