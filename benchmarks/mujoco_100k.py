"""
The sample-efficiency study: the recommended ``QFunctionalTD3`` against RL Zoo's tuned TD3 and SAC on four MuJoCo tasks
at 100k steps.

    python -m benchmarks.mujoco_100k --seeds 3

(3 seeds is what the results file reports; ``--seeds 5``, the default, adds seeds 3-4 where the intervals overlap.)

Every (task, algorithm, seed) is one compare-tool run (``python -m sb3_qfunctional.compare``: same log folder, same
folders, resumable and lockable, so the two tools share runs), with this package's default hyperparameter set:
``hyperparams/qfunctional_td3.yml`` (the recommended settings: ``variant`` ``chosen``) and the zoo's own tuned
``td3.yml`` / ``sac.yml`` entries, moved from the -v4 to the -v5 ids (``variant`` ``zoo``). ``--with-paper`` adds
``QFunctionalTD3`` with the paper's settings (``variant`` ``paper``). Deterministic evaluation every 10k steps over
10 episodes; the final return is the last evaluation.

Reported with rliable (Agarwal et al., 2021):

- per task, the IQM of the final return with a 95 % stratified-bootstrap confidence interval;
- over the four tasks, the IQM of normalised scores: ``(return - random) / (TD3's IQM - random)``, so that a uniform
  random policy scores 0 and TD3 1 on each task (``random``: the mean return of uniform random actions over 10
  episodes, measured here);
- the probability of improvement of the chosen configuration over TD3 and over SAC, with its confidence interval;
- learning curves.

Aggregates use the tasks where every algorithm has finished runs, and the same number of seeds per task (the smallest,
TD3's scale taken over those seeds too); a task where TD3 does not beat the random policy has no scale and is left
out, with a line in the report saying so.
CPU cost, as users pay it (the training process's CPU time, evaluations included, over every attempt of a resumed
run):

- the IQM of each algorithm's return at an equal CPU budget of ``--cpu-budget-minutes`` (20): per seed, the last
  evaluation that finished within it;
- returns against CPU-minutes (``mujoco_100k_cpu.png``).

CPU time depends on the processor: the report names the CPU models the runs trained on.

Writes ``mujoco_100k.{md,png,csv}``, ``mujoco_100k_cpu.png`` and ``mujoco_100k_curves.csv`` to ``--output-dir``. The
first CSV has one row per finished run, with the columns ``env,algo,variant,seed,steps,final_return,cpu_seconds``
(the run's total CPU seconds). The curves CSV has one row per evaluation, with the columns
``env,algo,variant,seed,steps,cpu_seconds,return,cpu_measured``: the CPU seconds when that evaluation finished, as
the run's clock measured them (``cpu_measured`` 1), or, for a run archived before runs kept that clock, its total
spread over the steps in proportion (``cpu_measured`` 0).
"""

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

from benchmarks.common import (
    CHOSEN,
    CpuCurves,
    Entry,
    add_study_arguments,
    check_study_arguments,
    cpu_budget_lines,
    cpu_curves,
    entries,
    plot_cpu_curves,
    plot_tasks,
)
from sb3_qfunctional.compare.cli import add_run_arguments, run_from_args
from sb3_qfunctional.compare.reports import RESULTS_HEADER, report_header, results_row, unfinished_lines, write_report
from sb3_qfunctional.compare.runs import Run
from sb3_qfunctional.compare.statistics import bootstrap_iqm, iqm_with_ci, seeded_bootstrap, summarise

TASKS = ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5")
CSV_COLUMNS = "env,algo,variant,seed,steps,final_return,cpu_seconds"
CURVES_COLUMNS = "env,algo,variant,seed,steps,cpu_seconds,return,cpu_measured"
MIN_AGGREGATE_SEEDS = 2  # an IQM with its bootstrap interval needs more than one seed per task


def random_return(env_id: str, episodes: int = 10, seed: int = 0) -> float:
    """The mean return of uniformly random actions (the 0 of the normalised score)."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    returns = []
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns))


def aggregate_scores(
    finals: dict[str, dict[str, np.ndarray]], baseline: str, randoms: dict[str, float]
) -> tuple[dict[str, np.ndarray], list[str], int, list[str], list[str]]:
    """
    Normalised scores ``[n_seeds, n_tasks]`` per algorithm, over the tasks where every algorithm has at least
    ``MIN_AGGREGATE_SEEDS`` runs, with the same number of seeds on each (the smallest, the first seeds of each):
    ``(return - random) / (IQM of baseline - random)``, the baseline's IQM taken over those same seeds (so that its
    own normalised IQM is 1 on each task). A task where every algorithm has runs but some have fewer seeds is left
    out rather than cutting every task down to its seed count; a task where the baseline does not beat the random
    policy has no scale, and is left out too.

    :param finals: task -> algorithm label -> final returns ``[n_seeds]``, in seed order
    :return: the scores, the tasks used, the number of seeds, the tasks left out for want of a scale, and the tasks
        left out for want of seeds
    """
    from rliable import metrics

    labels = sorted({label for per_task in finals.values() for label in per_task})
    tasks = [task for task, per_task in finals.items() if all(label in per_task for label in labels)]
    if not tasks or baseline not in labels:
        return {}, [], 0, [], []
    seeds = {task: min(len(finals[task][label]) for label in labels) for task in tasks}
    short = [task for task in tasks if seeds[task] < MIN_AGGREGATE_SEEDS]
    tasks = [task for task in tasks if task not in short]
    if not tasks:
        return {}, [], 0, [], short
    n_seeds = min(seeds[task] for task in tasks)
    scales = {task: metrics.aggregate_iqm(finals[task][baseline][:n_seeds].reshape(-1, 1)) - randoms[task] for task in tasks}
    unscaled = [task for task in tasks if not scales[task] > 0]
    tasks = [task for task in tasks if task not in unscaled]
    scores = {}
    for label in labels:
        columns = [(finals[task][label][:n_seeds] - randoms[task]) / scales[task] for task in tasks]
        if columns:
            scores[label] = np.stack(columns, axis=1)
    return scores, tasks, n_seeds, unscaled, short


def main(argv: list[str] | None = None) -> Path:
    """Train (or reuse) every run and write the study's report; returns the markdown report's path."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser, seeds=5, steps=100_000, env="Hopper-v5")
    parser.set_defaults(eval_episodes=10)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    add_study_arguments(parser, cpu_budget_minutes=20.0)
    args = parser.parse_args(argv)
    check_study_arguments(parser, args)
    if args.smoke:
        args.tasks = [args.env]  # the toy task
    table = entries(args.with_paper)
    kinds = {entry.variant.label: entry.kind for entry in table}
    runs: dict[str, list[Run]] = {}
    for task in args.tasks:
        args.env = task
        runs[task] = run_from_args(args, [entry.variant for entry in table], only=args.only)

    summaries = {task: summarise(task_runs, task, args.steps) for task, task_runs in runs.items()}
    finals = {task: summary.final_returns for task, summary in summaries.items() if summary.final_returns}
    randoms = {task: random_return(task) for task in finals}
    args.output_dir.mkdir(parents=True, exist_ok=True)
    with open(args.output_dir / "mujoco_100k.csv", "w") as csv_file:
        csv_file.write(CSV_COLUMNS + "\n")
        for task, task_runs in runs.items():
            for run in task_runs:
                if run.finished:
                    _, returns = run.evaluations(task)
                    label = run.variant.label
                    csv_file.write(
                        f"{task},{run.variant.algo},{kinds[label]},{run.seed},{args.steps},{returns[-1]},{run.cpu_seconds}\n"
                    )
    curves = cpu_curves(runs)
    write_curves_csv(args.output_dir / "mujoco_100k_curves.csv", curves, {entry.variant.label: entry for entry in table})

    title = f"Sample efficiency at {args.steps} steps: QFunctionalTD3 against RL Zoo's TD3 and SAC"
    every_run = [run for task_runs in runs.values() for run in task_runs]
    lines = [
        *report_header(title, "benchmarks.mujoco_100k", argv, args.jobs, every_run),
        "",
        "Settings: this package's default `hyperparams/{algo}.yml`: the recommended Q-functional settings, and RL Zoo's "
        "own tuned `td3.yml` and `sac.yml` entries (its shared MuJoCo -v4 entry, applied to the -v5 ids)"
        + (", and `hyperparams/paper/qfunctional_td3.yml` for qfunctional_td3_paper" if args.with_paper else "")
        + f". Deterministic evaluation every {args.eval_freq} steps over {args.eval_episodes} episodes; final = last "
        "evaluation.",
    ]
    for task, task_runs in runs.items():
        summary = summaries[task]
        iqm = iqm_with_ci(summary.final_returns, args.bootstrap_reps) if summary.final_returns else {}
        random_text = f"; a uniform random policy scores {randoms[task]:.1f}" if task in randoms else ""
        lines += ["", f"## {task}{random_text}", "", RESULTS_HEADER, "|---|---|---|---|---|---|"]
        lines += [results_row(entry.variant.label, summary, iqm) for entry in table]
        lines += unfinished_lines(task_runs)
    lines += aggregate_lines(finals, randoms, args.bootstrap_reps)
    lines += cpu_budget_lines(curves, runs, args.cpu_budget_minutes, args.bootstrap_reps)
    if finals:
        plot_tasks(summaries, args.output_dir / "mujoco_100k.png")
        lines += ["", "![learning curves](mujoco_100k.png)"]
        plot_cpu_curves(curves, args.output_dir / "mujoco_100k_cpu.png")
        lines += ["", "![returns against CPU-minutes](mujoco_100k_cpu.png)"]
    return write_report(args.output_dir / "mujoco_100k.md", lines)


def write_curves_csv(path: Path, curves: CpuCurves, table: dict[str, Entry]) -> None:
    """One row per evaluation: ``CURVES_COLUMNS``."""
    with open(path, "w") as csv_file:
        csv_file.write(CURVES_COLUMNS + "\n")
        for task, by_label in curves.items():
            for label, seeds in by_label.items():
                entry = table[label]
                for seed, timesteps, cpu, returns, measured in seeds:
                    for step, seconds, value in zip(timesteps, cpu, returns, strict=True):
                        csv_file.write(
                            f"{task},{entry.variant.algo},{entry.kind},{seed},{int(step)},{seconds},{value},{int(measured)}\n"
                        )


def aggregate_lines(finals: dict[str, dict[str, np.ndarray]], randoms: dict[str, float], reps: int) -> list[str]:
    """The aggregate normalised IQM and the probabilities of improvement (rliable), as report lines."""
    from rliable import library as rly
    from rliable import metrics

    scores, tasks, n_seeds, unscaled, short = aggregate_scores(finals, "td3", randoms)
    lines = ["", "## Aggregate over tasks (random = 0, TD3's IQM = 1 on each task)", ""]
    if short:
        lines += [f"Left out for now: {', '.join(short)}, where some algorithm has fewer than {MIN_AGGREGATE_SEEDS} "
                  "finished seeds.", ""]  # fmt: skip
    if unscaled:
        lines += [f"Left out: {', '.join(unscaled)}, where TD3's IQM does not beat the random policy (no scale).", ""]
    if not scores:
        return [*lines, f"Not enough finished runs yet: every algorithm needs at least {MIN_AGGREGATE_SEEDS} seeds on "
                "a common task."]  # fmt: skip
    point, intervals = bootstrap_iqm(scores, reps)
    lines += [f"Tasks: {', '.join(tasks)}; {n_seeds} seeds each.", "", "| algorithm | normalised IQM [95 % CI] |",
              "|---|---|"]  # fmt: skip
    lines += [f"| {label} | {point[label][0]:.2f} [{intervals[label][0, 0]:.2f}, {intervals[label][1, 0]:.2f}] |"
              for label in scores]  # fmt: skip
    pairs = {f"{CHOSEN} > {other}": (scores[CHOSEN], scores[other]) for other in ("td3", "sac")
             if CHOSEN in scores and other in scores}  # fmt: skip
    if pairs:
        with seeded_bootstrap():
            improvement, improvement_ci = rly.get_interval_estimates(pairs, metrics.probability_of_improvement, reps=reps)
        lines += ["", "| probability of improvement | P [95 % CI] |", "|---|---|"]
        lines += [f"| {name} | {float(np.squeeze(improvement[name])):.2f} [{improvement_ci[name][0, 0]:.2f}, "
                  f"{improvement_ci[name][1, 0]:.2f}] |" for name in pairs]  # fmt: skip
    return lines


if __name__ == "__main__":
    main()
