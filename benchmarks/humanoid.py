"""
The Humanoid-v5 study (the paper's claim that Q-functionals do best on the tasks with the most action dimensions,
d = 17 here): the recommended ``QFunctionalTD3`` against RL Zoo's tuned TD3 and SAC, the same step budget for all.

    python -m benchmarks.humanoid --steps 300000 --seeds 3

Every (algorithm, seed) is one compare-tool run, as in ``benchmarks.mujoco_100k`` (same log folder and run folders,
resumable and lockable; a run killed at the end of a session resumes from its last 10k-step checkpoint, its CPU time
added across the pieces): this package's ``hyperparams/qfunctional_td3.yml`` Humanoid-v5 entry (the recommended
configuration for d = 17, ``variant`` ``chosen``) and the ``td3.yml`` / ``sac.yml`` Humanoid-v5 entries (RL Zoo's
-v4 ones on the -v5 id, ``variant`` ``zoo``). ``--with-paper`` adds ``QFunctionalTD3`` with the paper's Humanoid
settings (the whole rank-3 basis, 1140 features, batch 512: ``variant`` ``paper``). ``qfunctional_td3_tanh``
(``variant`` ``first_rule``) is the configuration the study's first rule fixed (``humanoid_cost.md``: tanh networks,
``interaction_order=1``), which the entry held until its amendment's screen replaced it: its runs come from the
archive only (``Variant.archived_entry``), under the entry they were trained with. Seeds 0-2 by default
(``--seeds 5`` where the intervals overlap); deterministic evaluation every 10k steps (``--eval-freq``) over 10
episodes, each with a checkpoint; final = last evaluation.

Reports the IQM of the final return with a 95 % stratified-bootstrap CI per algorithm (rliable), the median
CPU-minutes per run and the IQM at an equal CPU budget (``--cpu-budget-minutes``), and learning curves against steps
and against CPU-minutes (the two panels of ``humanoid.png``).

Writes ``humanoid.{md,png,csv}`` to ``--output-dir``; the CSV has one row per finished run, with exactly the columns
``env,algo,variant,seed,steps,final_return``.
"""

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import (
    CHOSEN,
    Entry,
    add_study_arguments,
    check_study_arguments,
    cpu_budget_lines,
    cpu_curves,
    draw_cpu_curves,
    entries,
)
from sb3_qfunctional.compare.cli import add_run_arguments, run_from_args
from sb3_qfunctional.compare.reports import (
    RESULTS_HEADER,
    draw_curves,
    report_header,
    results_row,
    save_figure,
    unfinished_lines,
    write_report,
)
from sb3_qfunctional.compare.runs import Variant
from sb3_qfunctional.compare.statistics import iqm_with_ci, summarise

TASK = "Humanoid-v5"
CSV_COLUMNS = "env,algo,variant,seed,steps,final_return"
#: The Humanoid-v5 entry of ``hyperparams/qfunctional_td3.yml`` before the amendment of 2026-12-25 (its
#: ``yaml_entry_sha256``, as the archived runs of it record it)
FIRST_RULE_ENTRY = "4e71eda0abf7c7b0"
FIRST_RULE = Entry(Variant("qfunctional_td3_tanh", CHOSEN, folder=CHOSEN, archived_entry=FIRST_RULE_ENTRY), "first_rule")


def main(argv: list[str] | None = None) -> Path:
    """Train (or reuse) every run and write the study's report; returns the markdown report's path."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser, seeds=3, steps=300_000, env=TASK)
    parser.set_defaults(eval_episodes=10, eval_freq=10_000)  # and a checkpoint at each evaluation
    add_study_arguments(parser, cpu_budget_minutes=60.0)
    args = parser.parse_args(argv)
    check_study_arguments(parser, args)
    table = [*entries(args.with_paper), FIRST_RULE]
    kinds = {entry.variant.label: entry.kind for entry in table}
    runs = run_from_args(args, [entry.variant for entry in table], only=args.only)
    summary = summarise(runs, args.env, args.steps)

    args.output_dir.mkdir(parents=True, exist_ok=True)
    with open(args.output_dir / "humanoid.csv", "w") as csv_file:
        csv_file.write(CSV_COLUMNS + "\n")
        for run in runs:
            if run.finished:
                _, returns = run.evaluations(args.env)
                label = run.variant.label
                csv_file.write(f"{args.env},{run.variant.algo},{kinds[label]},{run.seed},{args.steps},{returns[-1]}\n")

    iqm = iqm_with_ci(summary.final_returns, args.bootstrap_reps) if summary.final_returns else {}
    title = f"{args.env} at {args.steps} steps: QFunctionalTD3 against RL Zoo's TD3 and SAC"
    lines = [
        *report_header(title, "benchmarks.humanoid", argv, args.jobs, runs),
        "",
        "Settings: this package's default `hyperparams/{algo}.yml`: the recommended Q-functional configuration for "
        "this task, and RL Zoo's own tuned `td3.yml` and `sac.yml` entries (its -v4 entry on the -v5 id); "
        f"{FIRST_RULE.variant.label}: the `qfunctional_td3.yml` entry as the study's first rule fixed it (tanh networks, "
        f"yaml_entry_sha256 {FIRST_RULE_ENTRY}), from the archive"
        + (", and `hyperparams/paper/qfunctional_td3.yml` for qfunctional_td3_paper" if args.with_paper else "")
        + f". The same {args.steps}-step budget for every algorithm. Deterministic evaluation every {args.eval_freq} "
        f"steps over {args.eval_episodes} episodes; final = last evaluation.",
        "",
        RESULTS_HEADER,
        "|---|---|---|---|---|---|",
        *[results_row(entry.variant.label, summary, iqm) for entry in table],
        *unfinished_lines(runs),
    ]
    curves = cpu_curves({args.env: runs})
    lines += cpu_budget_lines(curves, {args.env: runs}, args.cpu_budget_minutes, args.bootstrap_reps)
    if summary.curves:
        plot(summary.curves, curves.get(args.env, {}), args.env, args.output_dir / "humanoid.png")
        lines += ["", "![learning curves against steps and CPU-minutes](humanoid.png)"]
    return write_report(args.output_dir / "humanoid.md", lines)


def plot(
    step_curves: dict[str, tuple[np.ndarray, np.ndarray]], by_label: dict[str, list[tuple[Any, ...]]], title: str, path: Path
) -> None:
    """Two panels: the learning curves against steps, and against the training process's CPU-minutes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (steps_axis, cpu_axis) = plt.subplots(1, 2, figsize=(11, 4.2))
    colors = {label: f"C{index % 10}" for index, label in enumerate(sorted(step_curves))}
    draw_curves(steps_axis, step_curves, colors)
    steps_axis.set_title(f"{title}: return against steps")
    draw_cpu_curves(cpu_axis, by_label, colors)
    cpu_axis.set_title(f"{title}: return against CPU-minutes")
    save_figure(figure, path, dpi=100)


if __name__ == "__main__":
    main()
