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
and the training version of its algorithm (``sb3_qfunctional.zoo.run_identity``). A later call
with the same settings reuses a finished run instead of training it again (``--rerun`` retrains; a finished run of
other settings in the folder is an error, never silently deleted), so a long comparison can be spread over several
sessions; a lock file beside each run folder keeps two calls on one log folder from training the same run, and
``--report-only`` writes the report from the runs that have finished so far, listing the ones that have not.
``touch <log-folder>/<env>_<steps>/STOP`` lets the running runs finish but starts no new ones.

Runs also survive being killed: each one saves a checkpoint to resume from every ``--save-freq`` steps (by default at
each evaluation; ``sb3_qfunctional.zoo.experiment_manager``), and a run whose process was killed (the whole call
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
import tempfile
from collections.abc import Collection, Sequence
from pathlib import Path

from sb3_qfunctional.compare.reports import report_header, settings_line, write_report, write_results
from sb3_qfunctional.compare.runs import Run, Variant, run_all
from sb3_qfunctional.zoo.config import HYPERPARAMS_SETS

DEFAULT_LOG_FOLDER = Path("logs/compare")
DEFAULT_OUTPUT_DIR = Path("benchmarks/results")
ARCHIVE_FOLDER_NAME = "runs"  # the archive's default place: <output dir>/runs


def require_at_least(
    parser: argparse.ArgumentParser, args: argparse.Namespace, names: tuple[str, ...], minimum: int = 1
) -> None:
    """A clear ``parser.error`` for the first of the integer options ``names`` (attribute names) below ``minimum``."""
    for name in names:
        if getattr(args, name) < minimum:
            parser.error(f"--{name.replace('_', '-')} must be at least {minimum}, got {getattr(args, name)}")


def require_whole_basis_default(parser: argparse.ArgumentParser, env_id: str, overrides: str) -> None:
    """
    A usage error for a task of more than ``AUTO_WHOLE_BASIS_MAX_DIM`` action dimensions, where ``overrides`` (a
    ``policy_kwargs`` without ``interaction_order``) would take the class default's bounded basis
    (``interaction_order="auto"``) instead of the paper entry's whole one.
    """
    import gymnasium as gym

    import sb3_qfunctional.envs  # noqa: F401  (registers the constrained tasks)
    from sb3_qfunctional.common.bases import AUTO_WHOLE_BASIS_MAX_DIM

    env = gym.make(env_id)
    action_dim = gym.spaces.flatdim(env.action_space)
    env.close()
    if action_dim > AUTO_WHOLE_BASIS_MAX_DIM:
        parser.error(
            f"--env {env_id} has {action_dim} action dimensions: {overrides} leave interaction_order to the class "
            f"default, which bounds the basis beyond {AUTO_WHOLE_BASIS_MAX_DIM} dimensions, so they would not change "
            "the paper's whole basis alone"
        )


def add_run_arguments(parser: argparse.ArgumentParser, seeds: int, steps: int, env: str, hyperparams: str = "default") -> None:
    """The options shared by the compare tool and the benchmark scripts built on it."""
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
