"""
The paper's appendix sweeps for ``QFunctionalTD3``: the basis rank (Legendre, rank 1-4; appendix Figure 5), the basis
family at rank 3 (Legendre, polynomial, Fourier; appendix Figure 6), and the precomputed action bank against features
recomputed for every draw (appendix Figures 3-4: return and wall clock).

    python -m benchmarks.sweeps --env Pendulum-v1 --steps 20000 --seeds 3
    python -m benchmarks.sweeps --env LunarLanderContinuous-v3 --steps 100000 --seeds 3 --sweeps rank basis

Every variant is the paper's YAML setting for the task (``hyperparams/paper/qfunctional_td3.yml``; the default
``--hyperparams paper``) with one entry of ``policy_kwargs`` changed, trained through the compare tool's machinery
(one zoo process per run, resumable: see ``python -m sb3_qfunctional.compare --help``). Legendre rank 3 with the bank
is that YAML setting itself: it is shared by the three sweeps, and its runs are the compare tool's
``qfunctional_td3`` runs of ``--hyperparams paper`` (same folders, same command), so a task already compared with the
paper's settings is not trained again.

Writes ``sweeps_<env>_<steps>.{csv,md,png}`` to ``--output-dir``.
"""

import argparse
from pathlib import Path

import numpy as np

from sb3_qfunctional.compare.cli import add_run_arguments, apply_smoke_settings, require_whole_basis_default, run_from_args
from sb3_qfunctional.compare.reports import (
    RESULTS_HEADER,
    draw_curves,
    report_header,
    results_row,
    save_figure,
    settings_line,
    unfinished_lines,
    write_report,
)
from sb3_qfunctional.compare.runs import Variant
from sb3_qfunctional.compare.statistics import iqm_with_ci, summarise

ALGO = "qfunctional_td3"
SWEEPS = ("rank", "basis", "bank")
CSV_COLUMNS = "variant,seed,timesteps,mean_return"


def policy_kwargs(basis: str = "legendre", rank: int = 3, use_action_bank: bool = True) -> str:
    """The YAML's ``policy_kwargs`` (the same for every task of ``qfunctional_td3.yml``) with the swept entries set."""
    bank = "" if use_action_bank else ", use_action_bank=False"
    return f"dict(basis={basis!r}, rank={rank}, net_arch=[256, 256], activation_fn=nn.Tanh, n_critics=2{bank})"


def variant(label: str, params: list[str], hyperparams: str, **kwargs: object) -> Variant:
    overrides = (*params, f'policy_kwargs:"{policy_kwargs(**kwargs)}"')  # type: ignore[arg-type]
    return Variant(label, ALGO, overrides, hyperparams=hyperparams)


def sweep_variants(sweeps: list[str], params: list[str], hyperparams: str = "paper") -> dict[str, list[Variant]]:
    """
    The variants of each requested sweep. The YAML setting, ``legendre_rank3``, appears in each; it overrides
    nothing and trains in the compare tool's ``qfunctional_td3`` folders, sharing their runs.

    :param hyperparams: the hyperparameter set of the YAML setting (the paper's, for the appendix figures)
    """
    baseline = Variant("legendre_rank3", ALGO, tuple(params), folder=ALGO, hyperparams=hyperparams)
    ranks = [baseline if r == 3 else variant(f"legendre_rank{r}", params, hyperparams, rank=r) for r in (1, 2, 3, 4)]
    bases = [variant(f"{basis}_rank3", params, hyperparams, basis=basis) for basis in ("polynomial", "fourier")]
    table = {
        "rank": ranks,
        "basis": [baseline, *bases],
        "bank": [baseline, variant("legendre_rank3_recomputed", params, hyperparams, use_action_bank=False)],
    }
    return {name: table[name] for name in sweeps}


def main(argv: list[str] | None = None) -> Path:
    """Train (or reuse) every variant and write the three tables; returns the markdown report's path."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser, seeds=3, steps=20_000, env="Pendulum-v1", hyperparams="paper")
    parser.add_argument("--sweeps", nargs="+", default=list(SWEEPS), choices=SWEEPS)
    parser.add_argument(
        "--only", nargs="+", default=None, metavar="LABEL",
        help="train only these variants (e.g. to split the sweep over processes or machines); the report covers all",
    )  # fmt: skip
    parser.add_argument("--smoke", action="store_true", help="a toy run in seconds (for the tests)")
    args = parser.parse_args(argv)
    if args.smoke:
        apply_smoke_settings(args)
    require_whole_basis_default(parser, args.env, "the sweeps' basis overrides")
    sweeps = sweep_variants(args.sweeps, args.params, args.hyperparams)
    unique = list({v.label: v for variants in sweeps.values() for v in variants}.values())
    if args.only is not None and set(args.only) - {v.label for v in unique}:
        unknown = sorted(set(args.only) - {v.label for v in unique})
        parser.error(f"--only: unknown variants {unknown}; choose from {[v.label for v in unique]}")
    runs = run_from_args(args, unique, only=args.only)
    summary = summarise(runs, args.env, args.steps)
    iqm = iqm_with_ci(summary.final_returns, args.bootstrap_reps) if summary.final_returns else {}
    name = f"sweeps_{args.env}_{args.steps}"
    args.output_dir.mkdir(parents=True, exist_ok=True)
    with open(args.output_dir / f"{name}.csv", "w") as csv_file:
        csv_file.write(CSV_COLUMNS + "\n")
        for label, (timesteps, returns) in summary.curves.items():
            seeds = [run.seed for run in runs if run.variant.label == label and run.finished]
            for seed, row in zip(seeds, returns, strict=True):
                csv_file.writelines(f"{label},{seed},{t},{r}\n" for t, r in zip(timesteps, row, strict=True))

    title = f"Q-functional sweeps on {args.env} ({ALGO}, {args.seeds} seeds, {args.steps} steps; paper appendix)"
    lines = [
        *report_header(title, "benchmarks.sweeps", argv, args.jobs, runs),
        "",
        settings_line(args).replace("{algo}.yml", f"{ALGO}.yml"),
    ]
    titles = {
        "rank": "Legendre basis, rank 1-4 (appendix Figure 5)",
        "basis": "basis family at rank 3 (appendix Figure 6)",
        "bank": "precomputed bank vs features recomputed for every draw (appendix Figures 3-4)",
    }
    for sweep, variants in sweeps.items():
        lines += ["", f"## {titles[sweep]}", "", RESULTS_HEADER, "|---|---|---|---|---|---|"]
        lines += [results_row(v.label, summary, iqm) for v in variants]
    lines += unfinished_lines(runs)
    if summary.curves:
        plot(sweeps, summary.curves, args.env, args.output_dir / f"{name}.png")
        lines += ["", f"![sweeps]({name}.png)"]
    report = args.output_dir / f"{name}.md"
    return write_report(report, lines)


def plot(sweeps: dict[str, list[Variant]], curves: dict[str, tuple[np.ndarray, np.ndarray]], env_id: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(v.label for variants in sweeps.values() for v in variants))
    colors = {label: f"C{index % 10}" for index, label in enumerate(labels)}  # the YAML setting: one colour throughout
    figure, axes = plt.subplots(1, len(sweeps), figsize=(6 * len(sweeps), 4.5), squeeze=False)
    for axis, (sweep, variants) in zip(axes[0], sweeps.items(), strict=True):
        draw_curves(axis, {v.label: curves[v.label] for v in variants if v.label in curves}, colors)
        axis.set_title(f"{env_id}: {sweep} sweep")
    save_figure(figure, path, dpi=110)


if __name__ == "__main__":
    main()
