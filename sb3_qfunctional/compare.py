"""
Side-by-side comparison of algorithms through RL Zoo, with this package's YAML settings:

    python -m sb3_qfunctional.compare --env Pendulum-v1 --algos qfunctional_td3 td3 sac ddpg --seeds 3 --steps 20000

``--hyperparams default`` (the default) takes ``hyperparams/{algo}.yml``: the recommended Q-functional settings and
RL Zoo's tuned settings for the baselines; ``--hyperparams paper`` takes ``hyperparams/paper/{algo}.yml``, the paper's
Tables 2 and 3 for all of them (the Figure 4 reproduction).

Each (algorithm, seed) is one ``python -m sb3_qfunctional.zoo train`` process (``--jobs`` at a time, one torch thread
each); the zoo's EvalCallback evaluates the deterministic policy every ``--eval-freq`` steps. Written to
``--output-dir`` as ``compare_<env>_<steps>.{md,png,csv}``: learning curves (mean over seeds, with a band of one
standard error), final returns (mean ± std, and the IQM with a 95 % bootstrap confidence interval from ``rliable``),
and environment steps per second (per second of wall clock and per second of the process's CPU time).

Runs are resumable: each one trains in ``<log-folder>/<env>_<steps>/<algo>_seed<seed>`` and, when it finishes, leaves a
``run.json`` there with its command, timings, the hash of the YAML entry it trains with (its env's, or ``default``)
and the package version. A later call
with the same settings reuses a finished run instead of training it again (``--rerun`` retrains; a finished run of
other settings in the folder is an error, never silently deleted), so a long comparison can be spread over several
sessions; a lock file beside each run folder keeps two calls on one log folder from training the same run, and
``--report-only`` writes the report from the runs that have finished so far, listing the ones that have not.
``touch <log-folder>/<env>_<steps>/STOP`` lets the running runs finish but starts no new ones.

Runs also survive being killed: each one saves a checkpoint to resume from every ``--save-freq`` steps (by default at
each evaluation; ``sb3_qfunctional/experiment_manager.py``), and a run whose process was killed (the whole call
killed, or the run's process stopped by a signal) is resumed from its last checkpoint by the next call, not trained
again. Its ``run.json`` then counts the time of every attempt up to the checkpoint it resumed from, and lists the
steps it resumed at. A run that failed with an error is trained again from the start.

Finished runs are also archived, so that a study outlives the machine it ran on: each one copies its record and its
``evaluations.npz`` (a few kB, no model) to ``--archive-folder`` (default ``<output-dir>/runs``, committed with the
results, so never git-ignored) as ``<env>_<steps>/<run folder>-<hash of its command and settings>/``. A later call, on
any machine, reuses
an archived run whose command (less the paths) and settings are the same, when its log folder holds no finished run;
the report names the machines that trained the reused runs. An archived run has no model: the tools that load trained
models (``policy_quality``, ``sampling_sweep``) need its log folder.
"""

import argparse
import contextlib
import datetime
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Collection, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_qfunctional.common.checkpoints import Checkpoint, find_checkpoint
from sb3_qfunctional.reporting import command_line, library_versions, machine_description, save_figure, write_report
from sb3_qfunctional.run_identity import yaml_entry_digest

DEFAULT_LOG_FOLDER = Path("logs/compare")
DEFAULT_OUTPUT_DIR = Path("benchmarks/results")
ARCHIVE_FOLDER_NAME = "runs"  # the archive's default place: <output dir>/runs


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
    """

    label: str
    algo: str
    params: tuple[str, ...] = ()
    folder: str = ""
    hyperparams: str = "default"

    def __post_init__(self) -> None:
        for name in (self.label, self.folder or self.label):
            if not name or not all(char.isalnum() or char in "_-." for char in name):
                raise ValueError(f"Variant label and folder must be letters, digits, '_', '-' or '.', got {name!r}")
        self.yaml_file()  # an unknown hyperparameter set is an error here, not in the zoo process

    def yaml_file(self) -> Path:
        """This package's YAML file for the variant's algorithm and set (when it does not exist, the zoo's own)."""
        from sb3_qfunctional.zoo import hyperparams_file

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

        from sb3_qfunctional.zoo import register

        register()
        return ALGOS[self.variant.algo].load(self.model_path(env_id), **kwargs)

    def load_record(self) -> None:
        """
        Take the outcome of an earlier call from this folder's ``run.json``: a finished run (``reused``), or a failed
        one (its exit status and stderr, to report; it is trained again). A finished run of different settings is an
        error rather than something to delete. Where the folder holds no finished run, the archive's run of the same
        command and settings is taken instead (``archived``); a finished run that the archive lacks is archived.
        """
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
        Copy a finished run's record (its command made portable) and ``evaluations.npz`` to the archive: written in a
        temporary folder, then renamed, so that an archive folder is complete or absent.
        """
        if self.archive is None:
            return
        self.archive.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{self.archive.name}.", dir=self.archive.parent))
        shutil.copyfile(self._zoo_folder(self.env_id) / "evaluations.npz", staging / "evaluations.npz")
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
        package version. Only that entry counts, so that adding or editing another env's entry leaves finished runs
        reusable.
        """
        from sb3_qfunctional import __version__

        return {"yaml_entry_sha256": yaml_entry_digest(self.variant.yaml_file(), self.env_id), "sb3_qfunctional": __version__}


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
    saved by the same command line, YAML entry for the env and package version: ``sb3_qfunctional.run_identity``),
    when the last attempt was killed (no ``run.json``, or one that says a signal stopped it). None after an error, or
    when there is no such checkpoint.
    """
    from sb3_qfunctional.run_identity import legacy_run_identity, resumable, run_identity, zoo_train_config

    if run.returncode is not None and run.returncode >= 0:
        return None
    checkpoint = run.checkpoint()
    if checkpoint is None:
        return None
    arguments, config = zoo_train_config(run.command[4:])  # after "... zoo train": what the zoo's manager sees
    identities = run_identity(arguments, config, run.env_id), legacy_run_identity(arguments, config)
    return checkpoint if resumable(checkpoint, *identities) else None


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
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    checkpoint = resumable_checkpoint(run) if resume else None
    previous_attempts: dict[str, Any] = {"resumed_at_steps": [], "cpu_seconds": 0.0, "wall_seconds": 0.0}
    if checkpoint is None:
        shutil.rmtree(run.folder, ignore_errors=True)
        run.folder.mkdir(parents=True)
    else:
        previous_attempts = {
            "resumed_at_steps": [*_read_record(run.folder).get("resumed_at_steps", []), checkpoint.num_timesteps],
            "cpu_seconds": checkpoint.state["cpu_seconds"],
            "wall_seconds": checkpoint.state["wall_seconds"],
        }
    mode = "w" if checkpoint is None else "a"  # a resumed run's logs go on after the killed attempt's
    # What the training process loads: read as it starts, since an install during a long run changes what is on disk
    libraries = library_versions()
    start = time.perf_counter()
    with open(run.folder / "stdout.txt", mode) as stdout, open(run.folder / "stderr.txt", mode) as stderr:
        if checkpoint is not None:
            print(f"--- resumed at step {checkpoint.num_timesteps} ---", file=stderr, flush=True)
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
    run.machine = machine_description(libraries=libraries)  # the versions the run trained with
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
    pending = [run for run in runs if not run.finished and (only is None or run.variant.label in only)]
    stop_file = root / "STOP"
    if train and pending and stop_file.exists():
        print(f"{stop_file} exists: no new runs start (delete it to train)", file=sys.stderr)

    def start(run: Run) -> Run:
        return run if stop_file.exists() else run_one(run, recheck=not rerun)

    if train and pending:
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            list(pool.map(start, pending))
    return runs


@dataclass
class Summary:
    """Per-variant results of finished runs: curves ``[n_seeds, n_evals]``, final returns, steps per second."""

    curves: dict[str, tuple[np.ndarray, np.ndarray]]
    final_returns: dict[str, np.ndarray]
    wall_speed: dict[str, float]
    cpu_speed: dict[str, float]


def summarise(runs: Sequence[Run], env_id: str, steps: int) -> Summary:
    summary = Summary({}, {}, {}, {})
    labels = list(dict.fromkeys(run.variant.label for run in runs))
    for label in labels:
        done = [run for run in runs if run.variant.label == label and run.finished]
        if not done:
            continue
        series = [run.evaluations(env_id) for run in done]
        # The evaluations every run has (a run rebuilt from a results file may keep only its last one), so that
        # each curve point and the final return average the same steps of every seed.
        common = series[0][0]
        for timesteps, _ in series[1:]:
            common = np.intersect1d(common, timesteps)
        if len(common) == 0:
            raise ValueError(f"The finished runs of {label} on {env_id} have no evaluation step in common")
        returns = np.stack([values[np.isin(timesteps, common)] for timesteps, values in series])
        summary.curves[label] = (common, returns)
        summary.final_returns[label] = returns[:, -1]
        summary.wall_speed[label] = _mean_speed(steps, [run.wall_seconds for run in done])
        summary.cpu_speed[label] = _mean_speed(steps, [run.cpu_seconds for run in done])
    return summary


def _mean_speed(steps: int, seconds: list[float]) -> float:
    """Mean steps per second over the runs whose time is recorded (NaN when none is)."""
    known = [steps / value for value in seconds if np.isfinite(value)]
    return float(np.mean(known)) if known else float("nan")


#: The seed of every bootstrap in the reports, so that a report rewritten from the same runs has the same intervals.
BOOTSTRAP_SEED = 0


@contextlib.contextmanager
def seeded_bootstrap() -> Iterator[None]:
    """
    Seeds rliable's bootstraps with ``BOOTSTRAP_SEED`` for the block. Its stratified bootstraps draw from numpy's
    global generator (they ignore ``random_state=``), so that one is seeded, and its state restored after.
    """
    state = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        yield
    finally:
        np.random.set_state(state)


def bootstrap_iqm(scores: dict[str, np.ndarray], reps: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """
    rliable's IQM of each ``[runs, tasks]`` score array and its 95 % stratified-bootstrap interval, seeded
    (``seeded_bootstrap``): ``(point, intervals)``, as ``get_interval_estimates`` returns them.
    """
    from rliable import library as rly
    from rliable import metrics

    with seeded_bootstrap():
        return rly.get_interval_estimates(
            scores, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=reps, confidence_interval_size=0.95
        )


def iqm_with_ci(final_returns: dict[str, np.ndarray], reps: int) -> dict[str, tuple[float, float, float]]:
    """
    IQM over seeds and its 95 % stratified-bootstrap confidence interval, per algorithm (rliable). The bootstrap is
    seeded (``BOOTSTRAP_SEED``): the same returns give the same interval.
    """
    scores = {algo: values.reshape(-1, 1) for algo, values in final_returns.items()}
    point, intervals = bootstrap_iqm(scores, reps)
    return {algo: (float(point[algo][0]), float(intervals[algo][0, 0]), float(intervals[algo][1, 0])) for algo in scores}


def draw_curves(axis: Any, curves: dict[str, tuple[np.ndarray, np.ndarray]], colors: dict[str, str] | None = None) -> None:
    """
    Mean learning curve of each label with a band of one standard error over seeds, on a matplotlib axis.

    :param colors: a colour per label (so a label shown in several panels keeps its colour); default: the cycle
    """
    for label, (timesteps, returns) in curves.items():  # returns: [n_seeds, n_evals]
        mean = returns.mean(axis=0)
        stderr = returns.std(axis=0, ddof=1) / np.sqrt(len(returns)) if len(returns) > 1 else np.zeros_like(mean)
        single = len(timesteps) == 1  # a single evaluation (a rebuilt run) is a point, not a line
        (line,) = axis.plot(
            timesteps,
            mean,
            label=f"{label} ({len(returns)} seeds)",
            color=(colors or {}).get(label),
            marker="o" if single else None,
        )
        if single:
            axis.errorbar(timesteps, mean, yerr=stderr, color=line.get_color(), capsize=3)
        else:
            axis.fill_between(timesteps, mean - stderr, mean + stderr, alpha=0.25, color=line.get_color())
    axis.set_xlabel("environment steps")
    axis.set_ylabel("deterministic evaluation return")
    axis.legend(fontsize=8)


def plot_curves(curves: dict[str, tuple[np.ndarray, np.ndarray]], title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(7, 4.5))
    draw_curves(axis, curves)
    axis.set_title(f"{title}: mean over seeds, band = one standard error")
    save_figure(figure, path)


RESULTS_HEADER = (
    "| variant | seeds | final return, mean ± std | IQM [95 % bootstrap CI] | env steps/s (wall) | env steps/s (CPU) |"
)


def write_results(
    runs: Sequence[Run], env_id: str, steps: int, name: str, output_dir: Path, bootstrap_reps: int
) -> tuple[list[str], Summary]:
    """
    Write ``<name>.png`` (curves) and ``<name>.csv`` (one row per evaluation) and return the markdown table lines
    (results, then the runs that did not finish or were not run) and the summary.
    """
    summary = summarise(runs, env_id, steps)
    output_dir.mkdir(parents=True, exist_ok=True)
    if summary.curves:
        plot_curves(summary.curves, env_id, output_dir / f"{name}.png")
    with open(output_dir / f"{name}.csv", "w") as csv_file:
        csv_file.write("variant,seed,timesteps,mean_return\n")
        for label in summary.curves:  # each run's own evaluations (the curves keep the steps every run has)
            for run in runs:
                if run.variant.label == label and run.finished:
                    timesteps, returns = run.evaluations(env_id)
                    csv_file.writelines(f"{label},{run.seed},{t},{r}\n" for t, r in zip(timesteps, returns, strict=True))
    iqm = iqm_with_ci(summary.final_returns, bootstrap_reps) if summary.final_returns else {}
    lines = [RESULTS_HEADER, "|---|---|---|---|---|---|"]
    lines += [results_row(label, summary, iqm) for label in summary.final_returns]
    lines += unfinished_lines(runs)
    if summary.curves:
        lines += ["", f"![learning curves]({name}.png)"]
    return lines, summary


def results_row(label: str, summary: Summary, iqm: dict[str, tuple[float, float, float]]) -> str:
    """One row of the ``RESULTS_HEADER`` table (``not run yet`` when the label has no finished run)."""
    if label not in summary.final_returns:
        return f"| {label} | 0 | not run yet | | | |"
    values = summary.final_returns[label]
    point, low, high = iqm[label]
    spread = values.std(ddof=1) if len(values) > 1 else 0.0
    return (
        f"| {label} | {len(values)} | {values.mean():.1f} ± {spread:.1f} | {point:.1f} [{low:.1f}, {high:.1f}] "
        f"| {_speed_text(summary.wall_speed[label])} | {_speed_text(summary.cpu_speed[label])} |"
    )


def _speed_text(speed: float) -> str:
    return f"{speed:.0f}" if np.isfinite(speed) else "not recorded"


def unfinished_lines(runs: Sequence[Run]) -> list[str]:
    """Report lines for the runs not run yet, those stopped by a signal, and those that failed (with their stderr)."""
    lines = []
    not_run = [f"{run.variant.label} seed {run.seed}" for run in runs if run.returncode is None]
    if not_run:
        lines += ["", f"Not run yet: {', '.join(not_run)}."]
    stopped = [(run, run.returncode) for run in runs if run.returncode is not None and run.returncode < 0]
    if stopped:
        names = ", ".join(f"{run.variant.label} seed {run.seed} ({signal.Signals(-code).name})" for run, code in stopped)
        lines += [
            "",
            f"Stopped by a signal before finishing (resumed from its last checkpoint by the next call, or "
            f"trained again where it has none): {names}.",
        ]
    for run in runs:
        if run.returncode is not None and run.returncode > 0:
            lines += ["", f"Run {run.variant.label} seed {run.seed} failed (exit {run.returncode}):", "", "```"]
            lines += [run.stderr_tail.strip() or "(no stderr)", "```"]
    return lines


def require_at_least(
    parser: argparse.ArgumentParser, args: argparse.Namespace, names: tuple[str, ...], minimum: int = 1
) -> None:
    """A clear ``parser.error`` for the first of the integer options ``names`` (attribute names) below ``minimum``."""
    for name in names:
        if getattr(args, name) < minimum:
            parser.error(f"--{name.replace('_', '-')} must be at least {minimum}, got {getattr(args, name)}")


def add_run_arguments(parser: argparse.ArgumentParser, seeds: int, steps: int, env: str, hyperparams: str = "default") -> None:
    """The options shared by the compare tool and the benchmark scripts built on it."""
    from sb3_qfunctional.zoo import HYPERPARAMS_SETS

    parser.add_argument("--env", default=env)
    parser.add_argument(
        "--hyperparams", default=hyperparams, choices=sorted(HYPERPARAMS_SETS),
        help="; ".join(f"{name}: {text}" for name, text in HYPERPARAMS_SETS.items()) + f" (default: {hyperparams})",
    )  # fmt: skip
    parser.add_argument("--seeds", type=int, default=seeds, help="how many seeds")
    parser.add_argument("--first-seed", type=int, default=0, help="the seeds are first-seed, first-seed + 1, ...")
    parser.add_argument("--steps", type=int, default=steps)
    parser.add_argument("--eval-freq", type=int, default=None, help="default: steps / 10")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument(
        "--save-freq", type=int, default=None,
        help="steps between the checkpoints a killed run resumes from (default: --eval-freq; 0: none)",
    )  # fmt: skip
    parser.add_argument("--jobs", type=int, default=2, help="training processes at a time")
    parser.add_argument("--params", nargs="*", default=[], help="passed to every run's -params (e.g. learning_starts:100)")
    parser.add_argument("--log-folder", type=Path, default=DEFAULT_LOG_FOLDER)
    parser.add_argument("--output-dir", type=Path, default=DEFAULT_OUTPUT_DIR)
    parser.add_argument(
        "--archive-folder", type=Path, default=None,
        help=f"where finished runs' records and evaluations are archived and reused from (default: <output-dir>/"
        f"{ARCHIVE_FOLDER_NAME})",
    )  # fmt: skip
    parser.add_argument("--bootstrap-reps", type=int, default=2000)
    parser.add_argument("--rerun", action="store_true", help="retrain runs that have already finished")
    parser.add_argument("--report-only", action="store_true", help="train nothing; report the runs finished so far")


def apply_smoke_settings(args: argparse.Namespace) -> None:
    """
    For a benchmark script's ``--smoke`` run: a toy budget on Pendulum-v1 (300 steps, one seed, 100 warm-up steps),
    and a temporary log folder and output folder unless given, so no toy result lands in the committed results or
    mixes with real runs.
    """
    args.env, args.steps, args.seeds, args.eval_freq, args.eval_episodes = "Pendulum-v1", 300, 1, 100, 1
    args.params = ["learning_starts:100", "batch_size:32"]
    if args.log_folder == DEFAULT_LOG_FOLDER or args.output_dir == DEFAULT_OUTPUT_DIR:
        folder = Path(tempfile.mkdtemp(prefix="smoke-"))
        args.log_folder = folder / "logs" if args.log_folder == DEFAULT_LOG_FOLDER else args.log_folder
        args.output_dir = folder if args.output_dir == DEFAULT_OUTPUT_DIR else args.output_dir
        print(f"smoke run: writing to {args.output_dir}, training in {args.log_folder}")


def run_from_args(args: argparse.Namespace, variants: Sequence[Variant], only: Collection[str] | None = None) -> list[Run]:
    """``run_all`` with the options of ``add_run_arguments`` (``--eval-freq`` defaults to a tenth of the steps)."""
    if args.eval_freq is None:
        args.eval_freq = max(args.steps // 10, 1)
    if args.save_freq is None:
        args.save_freq = args.eval_freq
    return run_all(
        args.env, variants, args.seeds, args.steps, args.eval_freq, args.eval_episodes, args.log_folder,
        jobs=args.jobs, rerun=args.rerun, train=not args.report_only, only=only, first_seed=args.first_seed,
        save_freq=args.save_freq, archive_folder=args.archive_folder or args.output_dir / ARCHIVE_FOLDER_NAME,
    )  # fmt: skip


def settings_line(args: argparse.Namespace) -> str:
    from sb3_qfunctional.zoo import HYPERPARAMS_SETS

    folder = "hyperparams/" if args.hyperparams == "default" else f"hyperparams/{args.hyperparams}/"
    return (
        f"Settings: this package's `{folder}{{algo}}.yml` ({HYPERPARAMS_SETS[args.hyperparams]})"
        + (f", with `-params {' '.join(args.params)}`" if args.params else "")
        + f". Deterministic evaluation every {args.eval_freq} steps over {args.eval_episodes} episodes; final = last "
        "evaluation. Steps/s: training steps over the process's wall clock and over its CPU time (one torch thread; "
        "start-up, random warm-up and evaluations included). The CPU figure is the one to compare when runs shared the "
        "cores with other work."
    )


def report_header(title: str, module: str, argv: list[str] | None, jobs: int, runs: Sequence[Run]) -> list[str]:
    """The first lines of a report on training runs: its title, the exact command, the machine and the run counts."""
    return [
        f"# {title}",
        "",
        f"Command: `{command_line(module, argv)}`",
        "",
        f"Machine: {machine_description()}; {jobs} training processes at a time, one torch thread each; {run_counts(runs)}",
    ]


def run_counts(runs: Sequence[Run]) -> str:
    reused = sum(run.reused for run in runs)
    trained = sum(run.finished and not run.reused for run in runs)
    text = f"{trained} runs trained by this call, {reused} reused from earlier calls with the same command"
    here = machine_description(dated=False)
    machines = [run.machine.split("; run on ")[0] or "a machine not recorded" for run in runs if run.reused]
    elsewhere = Counter(machine for machine in machines if machine != here)
    text += "".join(f"; {count} of them trained on {machine}" for machine, count in elsewhere.items())
    stop_files = {run.folder.parent / "STOP" for run in runs if (run.folder.parent / "STOP").exists()}
    return text + "".join(f"; {path} exists, so no new runs were started" for path in sorted(stop_files))


def main(argv: list[str] | None = None) -> Path:
    """Run the comparison; returns the markdown report's path."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser, seeds=3, steps=20_000, env="Pendulum-v1")
    parser.add_argument("--algos", nargs="+", default=["qfunctional_td3", "td3", "sac", "ddpg"])
    args = parser.parse_args(argv)
    variants = [Variant(algo, algo, tuple(args.params), hyperparams=args.hyperparams) for algo in args.algos]
    runs = run_from_args(args, variants)
    name = f"compare_{args.env}_{args.steps}"
    table, _ = write_results(runs, args.env, args.steps, name, args.output_dir, args.bootstrap_reps)
    title = f"{args.env}: {', '.join(args.algos)} ({args.seeds} seeds, {args.steps} steps)"
    lines = [
        *report_header(title, "sb3_qfunctional.compare", argv, args.jobs, runs),
        "",
        settings_line(args),
        "",
        *table,
    ]
    report = args.output_dir / f"{name}.md"
    return write_report(report, lines)


if __name__ == "__main__":
    main()
