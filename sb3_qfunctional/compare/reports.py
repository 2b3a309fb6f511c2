"""
The reports of a comparison: learning-curve plots, the Markdown tables of final returns and speeds (with the runs not
finished yet, stopped by a signal or failed), the header that names the command and the machine, and the writing of a
report that keeps its hand-written notes.
"""

import argparse
import signal
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_qfunctional.compare.machine import command_line, machine_description
from sb3_qfunctional.compare.runs import TRAINING_THREADS, Run
from sb3_qfunctional.compare.statistics import Summary, iqm_with_ci, summarise
from sb3_qfunctional.zoo.config import HYPERPARAMS_SETS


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
    not_run = [
        f"{run.variant.label} seed {run.seed}" for run in runs if run.returncode is None and not run.variant.archived_entry
    ]
    if not_run:
        lines += ["", f"Not run yet: {', '.join(not_run)}."]
    gone = [f"{run.variant.label} seed {run.seed}" for run in runs if run.returncode is None and run.variant.archived_entry]
    if gone:
        lines += ["", f"Not in the archive, and not trainable (their YAML entry has changed since): {', '.join(gone)}."]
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


def settings_line(args: argparse.Namespace) -> str:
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
        # The machine as the runs trained on it (their threads, not this process's), as the run records name it
        f"Machine: {machine_description(threads=TRAINING_THREADS)}; {counted(jobs, 'training process', 'es')} at a time, "
        f"{counted(TRAINING_THREADS, 'torch thread')} each; {run_counts(runs)}",
    ]


def counted(number: int, noun: str, plural: str = "s") -> str:
    """``number`` and ``noun``, the noun in the plural unless the number is 1: ``counted(2, "torch thread")``."""
    return f"{number} {noun}{'' if number == 1 else plural}"


def run_counts(runs: Sequence[Run]) -> str:
    reused = sum(run.reused for run in runs)
    trained = sum(run.finished and not run.reused for run in runs)
    text = f"{counted(trained, 'run')} trained by this call, {reused} reused from earlier calls with the same command"
    here = machine_description(dated=False, threads=TRAINING_THREADS)  # compared with the runs' records
    machines = [run.machine.split("; run on ")[0] or "a machine not recorded" for run in runs if run.reused]
    elsewhere = Counter(machine for machine in machines if machine != here)
    text += "".join(f"; {count} of them trained on {machine}" for machine, count in elsewhere.items())
    stop_files = {run.folder.parent / "STOP" for run in runs if (run.folder.parent / "STOP").exists()}
    return text + "".join(f"; {path} exists, so no new runs were started" for path in sorted(stop_files))


HAND_NOTES_HEADING = "## Notes (added by hand"  # the start of a report's hand-written last section


def write_report(path: Path, lines: list[str]) -> Path:
    """
    Write a markdown report (one line each) and print it; returns ``path``. A hand-written last section of the
    report being replaced (from a line that starts with ``HAND_NOTES_HEADING`` to the end) is kept at the end of the
    new one, so that regenerating a report never loses its notes.
    """
    if path.is_file() and not any(line.startswith(HAND_NOTES_HEADING) for line in lines):
        old = path.read_text().splitlines()
        start = next((index for index, line in enumerate(old) if line.startswith(HAND_NOTES_HEADING)), None)
        if start is not None:
            lines = [*lines, "", *old[start:]]
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return path


def save_figure(figure: Any, path: Path, dpi: int = 120) -> None:
    """Lay out, save and close a matplotlib figure (closed, so many plots in one process do not pile up)."""
    import matplotlib.pyplot as plt

    figure.tight_layout()
    figure.savefig(path, dpi=dpi)
    plt.close(figure)
