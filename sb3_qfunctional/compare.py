"""
Side-by-side comparison of algorithms through RL Zoo, with this package's YAML settings:

    python -m sb3_qfunctional.compare --env Pendulum-v1 --algos qfunctional_td3 td3 sac ddpg --seeds 3 --steps 20000

Each (algorithm, seed) is one ``python -m sb3_qfunctional.zoo train`` process (``--jobs`` at a time, one torch thread
each); the zoo's EvalCallback evaluates the deterministic policy every ``--eval-freq`` steps. Written to
``--output-dir`` as ``compare_<env>_<steps>.{md,png,csv}``: learning curves (mean over seeds, with a band of one
standard error), final returns (mean ± std, and the IQM with a 95 % bootstrap confidence interval from ``rliable``),
and environment steps per second (training wall clock, evaluations included).
"""

import argparse
import datetime
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_qfunctional.reporting import command_line, machine_description


@dataclass
class Run:
    """One training run and what it left behind."""

    algo: str
    seed: int
    log_folder: Path
    wall_seconds: float = 0.0
    returncode: int = 0
    stderr_tail: str = ""

    def evaluations(self, env_id: str) -> tuple[np.ndarray, np.ndarray]:
        """Timesteps ``[n_evals]`` and mean deterministic returns ``[n_evals]`` from the zoo's ``evaluations.npz``."""
        files = sorted(self.log_folder.glob(f"{self.algo}/{env_id}_*/evaluations.npz"))
        if not files:
            raise FileNotFoundError(f"no evaluations for {self.algo} seed {self.seed} under {self.log_folder}")
        data = np.load(files[-1])
        return data["timesteps"], data["results"].mean(axis=1)


def train_command(args: argparse.Namespace, algo: str, seed: int, log_folder: Path) -> list[str]:
    command = [sys.executable, "-m", "sb3_qfunctional.zoo", "train", "--algo", algo, "--env", args.env]
    command += ["-n", str(args.steps), "--seed", str(seed), "-f", str(log_folder)]
    command += ["--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes), "--n-eval-envs", "1"]
    if args.params:
        command += ["-params", *args.params]
    return command


def run_one(args: argparse.Namespace, run: Run) -> Run:
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    start = time.perf_counter()
    process = subprocess.run(
        train_command(args, run.algo, run.seed, run.log_folder), env=environment, capture_output=True, text=True
    )
    run.wall_seconds = time.perf_counter() - start
    run.returncode = process.returncode
    run.stderr_tail = process.stderr[-3000:]
    return run


def iqm_with_ci(final_returns: dict[str, np.ndarray], reps: int) -> dict[str, tuple[float, float, float]]:
    """IQM over seeds and its 95 % stratified-bootstrap confidence interval, per algorithm (rliable)."""
    from rliable import library as rly
    from rliable import metrics

    scores = {algo: values.reshape(-1, 1) for algo, values in final_returns.items()}
    point, intervals = rly.get_interval_estimates(
        scores, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=reps, confidence_interval_size=0.95
    )
    return {algo: (float(point[algo][0]), float(intervals[algo][0, 0]), float(intervals[algo][1, 0])) for algo in scores}


def plot_curves(curves: dict[str, tuple[np.ndarray, np.ndarray]], env_id: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(7, 4.5))
    for algo, (timesteps, returns) in curves.items():  # returns: [n_seeds, n_evals]
        mean = returns.mean(axis=0)
        stderr = returns.std(axis=0, ddof=1) / np.sqrt(len(returns)) if len(returns) > 1 else np.zeros_like(mean)
        axis.plot(timesteps, mean, label=f"{algo} ({len(returns)} seeds)")
        axis.fill_between(timesteps, mean - stderr, mean + stderr, alpha=0.25)
    axis.set_xlabel("environment steps")
    axis.set_ylabel("deterministic evaluation return")
    axis.set_title(f"{env_id}: mean over seeds, band = one standard error")
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> Path:
    """Run the comparison; returns the markdown report's path."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--algos", nargs="+", default=["qfunctional_td3", "td3", "sac", "ddpg"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--eval-freq", type=int, default=None, help="default: steps / 10")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--jobs", type=int, default=2, help="training processes at a time")
    parser.add_argument("--params", nargs="*", default=None, help="passed to the zoo's -params (e.g. learning_starts:100)")
    parser.add_argument("--log-folder", type=Path, default=Path("logs/compare"))
    parser.add_argument("--output-dir", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--bootstrap-reps", type=int, default=2000)
    args = parser.parse_args(argv)
    if args.eval_freq is None:
        args.eval_freq = max(args.steps // 10, 1)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")

    runs = [
        Run(algo, seed, args.log_folder / f"{args.env}_{stamp}" / f"{algo}_seed{seed}")
        for algo in args.algos
        for seed in range(args.seeds)
    ]
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        runs = list(pool.map(lambda run: run_one(args, run), runs))

    failed = [run for run in runs if run.returncode != 0]
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    final_returns: dict[str, np.ndarray] = {}
    speeds: dict[str, list[float]] = {}
    for algo in args.algos:
        done = [run for run in runs if run.algo == algo and run.returncode == 0]
        if not done:
            continue
        series = [run.evaluations(args.env) for run in done]
        n_evals = min(len(timesteps) for timesteps, _ in series)
        curves[algo] = (series[0][0][:n_evals], np.stack([returns[:n_evals] for _, returns in series]))
        final_returns[algo] = curves[algo][1][:, -1]
        speeds[algo] = [args.steps / run.wall_seconds for run in done]

    args.output_dir.mkdir(parents=True, exist_ok=True)
    name = f"compare_{args.env}_{args.steps}"
    if curves:
        plot_curves(curves, args.env, args.output_dir / f"{name}.png")
        with open(args.output_dir / f"{name}.csv", "w") as csv_file:
            csv_file.write("algo,seed,timesteps,mean_return\n")
            for algo, (timesteps, returns) in curves.items():
                for seed, row in enumerate(returns):
                    csv_file.writelines(f"{algo},{seed},{t},{r}\n" for t, r in zip(timesteps, row, strict=True))
    iqm = iqm_with_ci(final_returns, args.bootstrap_reps) if final_returns else {}

    command = command_line("sb3_qfunctional.compare", argv)
    lines = [
        f"# {args.env}: {', '.join(args.algos)} ({args.seeds} seeds, {args.steps} steps)",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {machine_description()}; {args.jobs} training processes at a time, one torch thread each",
        "",
        "Settings: this package's `hyperparams/{algo}.yml` (the paper's Tables 2 and 3)"
        + (f", with `-params {' '.join(args.params)}`" if args.params else "")
        + f". Deterministic evaluation every {args.eval_freq} steps over {args.eval_episodes} episodes; final = last "
        "evaluation. Steps/s is the training process's wall clock (start-up and evaluations included).",
        "",
        "| algorithm | final return, mean ± std | IQM [95 % bootstrap CI] | env steps/s |",
        "|---|---|---|---|",
    ]
    for algo in final_returns:
        point, low, high = iqm[algo]
        values = final_returns[algo]
        lines.append(
            f"| {algo} | {values.mean():.1f} ± {values.std(ddof=1) if len(values) > 1 else 0.0:.1f} "
            f"| {point:.1f} [{low:.1f}, {high:.1f}] | {np.mean(speeds[algo]):.0f} |"
        )
    for run in failed:
        lines += [
            "",
            f"Run {run.algo} seed {run.seed} did not finish (exit {run.returncode}):",
            "",
            "```",
            run.stderr_tail,
            "```",
        ]
    if curves:
        lines += ["", f"![learning curves]({name}.png)"]
    report = args.output_dir / f"{name}.md"
    report.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return report


if __name__ == "__main__":
    main()
