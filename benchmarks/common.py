"""
What several benchmark scripts share, so that no script imports another: loading a trained agent, the states its
policy visits, the Q-values of any agent's critic, the edge of the action box, the algorithms of a study against RL
Zoo's TD3 and SAC, the learning-curve panels of a study over several tasks, against steps and against CPU-minutes,
and the table of returns at an equal CPU budget, and the CPU time of a block of gradient updates.
"""

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from sb3_qfunctional import QFunctional, QFunctionalTD3
from sb3_qfunctional.compare.cli import apply_smoke_settings
from sb3_qfunctional.compare.reports import draw_curves, save_figure
from sb3_qfunctional.compare.runs import Run, Variant
from sb3_qfunctional.compare.statistics import Summary, iqm_with_ci

#: the algorithm of a study's recommended Q-functional (its ``variant`` column: ``chosen``)
CHOSEN = "qfunctional_td3"
#: |coordinate| beyond which an action counts as at the edge of the box (``[-1, 1]`` units), where a polynomial's
#: extrapolation errors are largest
EDGE = 0.9


def load_agent(path: str, env_id: str, **kwargs: Any) -> Any:
    """A trained QFunctionalTD3: a ``.zip``, or a compare-tool run folder (its final model); ``kwargs`` go to ``load``."""
    if Path(path).is_dir():
        return Run(Variant("agent", "qfunctional_td3"), 0, Path(path)).load_model(env_id, device="cpu", **kwargs)
    return QFunctionalTD3.load(path, device="cpu", **kwargs)


def collect_states(model: Any, env_id: str, n_states: int, seed: int) -> np.ndarray:
    """``[n_states, obs_dim]`` observations visited by the agent's deterministic policy (episodes back to back)."""
    env = gym.make(env_id)
    states: list[np.ndarray] = []
    obs, _ = env.reset(seed=seed)
    while len(states) < n_states:
        states.append(obs)
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return np.asarray(states, dtype=np.float32)


def q_shared(model: Any, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """Q-values ``[n, K]`` of ``K`` actions (``[K, d]``, in the policy's ``[-1, 1]`` scale) shared by ``n`` states."""
    if isinstance(model, QFunctional | QFunctionalTD3):
        coefficients = model.policy.q_net(obs).mean(dim=0)  # mean of the critics' coefficients = mean of their Q
        return model.policy.evaluate_shared(coefficients, model.policy.basis(actions))
    n_states, n_actions = obs.shape[0], actions.shape[0]
    pairs_obs = obs.repeat_interleave(n_actions, dim=0)
    return model.critic.q1_forward(pairs_obs, actions.repeat(n_states, 1)).view(n_states, n_actions)


def q_paired(model: Any, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """Q-values ``[n]`` of one action per state (``actions``: ``[n, d]``, in ``[-1, 1]``)."""
    if isinstance(model, QFunctional | QFunctionalTD3):
        coefficients = model.policy.q_net(obs).mean(dim=0)
        return model.policy.evaluate_paired(coefficients, model.policy.basis(actions))
    return model.critic.q1_forward(obs, actions).squeeze(-1)


def plot_tasks(summaries: dict[str, Summary], path: Path) -> None:
    """The learning curves of a study over several tasks: one panel per task, each label in one colour throughout."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [task for task, summary in summaries.items() if summary.curves]
    figure, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 4.2), squeeze=False)
    labels = sorted({label for task in tasks for label in summaries[task].curves})
    colors = {label: f"C{index % 10}" for index, label in enumerate(labels)}
    for axis, task in zip(axes[0], tasks, strict=True):
        draw_curves(axis, summaries[task].curves, colors)
        axis.set_title(task)
    save_figure(figure, path, dpi=100)


def plot_cpu_curves(curves: dict[str, dict[str, list[tuple[Any, ...]]]], path: Path, n_points: int = 200) -> None:
    """
    Returns against the training process's CPU-minutes: one panel per task (``draw_cpu_curves``), each label in one
    colour throughout.

    :param curves: task -> label -> one ``(seed, timesteps, cpu_seconds, returns, cpu_measured)`` per run
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [task for task, by_label in curves.items() if by_label]
    figure, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 4.2), squeeze=False)
    labels = sorted({label for task in tasks for label in curves[task]})
    colors = {label: f"C{index % 10}" for index, label in enumerate(labels)}
    for axis, task in zip(axes[0], tasks, strict=True):
        draw_cpu_curves(axis, curves[task], colors, n_points)
        axis.set_title(task)
    save_figure(figure, path, dpi=100)


def draw_cpu_curves(
    axis: Any, by_label: dict[str, list[tuple[Any, ...]]], colors: dict[str, str], n_points: int = 200
) -> None:
    """
    One task's returns against CPU-minutes on ``axis``: per label, the mean over seeds of the return of each seed's
    last evaluation so far (a step curve per seed), from the CPU time of the last seed's first evaluation to the CPU
    time every seed reached, with the range over seeds shaded. Where the seeds' CPU ranges do not overlap (runs on
    different processors), each seed's own step curve is drawn instead. Runs whose CPU time was not recorded are left
    out.
    """
    for label, every_seed in by_label.items():
        seeds = [seed for seed in every_seed if np.isfinite(seed[2]).all()]  # a run whose CPU time is unknown
        if not seeds:
            continue
        end = min(float(cpu[-1]) for _, _, cpu, _, _ in seeds) / 60
        start = max(float(cpu[0]) for _, _, cpu, _, _ in seeds) / 60
        if start >= end and len(seeds) > 1:
            for index, (_, _, cpu, returns, _) in enumerate(seeds):
                axis.step(cpu / 60, returns, where="post", color=colors[label], alpha=0.6,
                          label=f"{label} (each seed)" if index == 0 else None)  # fmt: skip
            continue
        grid = np.linspace(start, end, n_points)
        held = np.stack([returns[np.searchsorted(cpu / 60, grid, side="right") - 1]
                         for _, _, cpu, returns, _ in seeds])  # fmt: skip
        axis.plot(grid, held.mean(axis=0), color=colors[label], label=label)
        axis.fill_between(grid, held.min(axis=0), held.max(axis=0), color=colors[label], alpha=0.15)
    axis.set_xlabel("CPU-minutes (training process)")
    axis.set_ylabel("deterministic return")
    axis.legend(fontsize=8)


def add_study_arguments(parser: argparse.ArgumentParser, cpu_budget_minutes: float) -> None:
    """The options of a study against RL Zoo's TD3 and SAC (``entries``), beside the compare tool's run options."""
    parser.add_argument("--with-paper", action="store_true", help="add QFunctionalTD3 with the paper's settings")
    parser.add_argument("--only", nargs="+", default=None, metavar="LABEL", help="train only these algorithms")
    parser.add_argument("--smoke", action="store_true", help="a toy run in seconds on Pendulum-v1 (for the tests)")
    parser.add_argument("--cpu-budget-minutes", type=float, default=cpu_budget_minutes,
                        help="the equal CPU budget of the report")  # fmt: skip


def check_study_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Apply ``--smoke``'s toy settings, and reject what a study cannot compare (``parser.error``)."""
    if args.smoke:
        apply_smoke_settings(args)
    if args.hyperparams != "default":
        parser.error("--hyperparams: the study compares the default sets (use --with-paper for the paper's settings)")
    if not args.cpu_budget_minutes > 0:
        parser.error(f"--cpu-budget-minutes must be positive, got {args.cpu_budget_minutes}")


@dataclass(frozen=True)
class Entry:
    """One algorithm of the study: its compare-tool variant and its ``variant`` column in the CSV."""

    variant: Variant
    kind: str


def entries(with_paper: bool) -> list[Entry]:
    """The study's algorithms; the folders are the compare tool's, so its runs are shared."""
    table = [
        Entry(Variant(CHOSEN, CHOSEN), "chosen"),
        Entry(Variant("td3", "td3"), "zoo"),
        Entry(Variant("sac", "sac"), "zoo"),
    ]
    if with_paper:
        table.append(Entry(Variant("qfunctional_td3_paper", CHOSEN, hyperparams="paper"), "paper"))
    return table


#: task -> label -> one ``(seed, timesteps, cpu_seconds, returns, cpu_measured)`` per finished run
CpuCurves = dict[str, dict[str, list[tuple[int, np.ndarray, np.ndarray, np.ndarray, bool]]]]


def cpu_curves(runs: dict[str, list[Run]]) -> CpuCurves:
    """Each finished run's evaluations with the CPU seconds at each (``Run.evaluation_cpu_seconds``)."""
    curves: CpuCurves = {}
    for task, task_runs in runs.items():
        for run in task_runs:
            if run.finished:
                timesteps, returns = run.evaluations(task)
                cpu, measured = run.evaluation_cpu_seconds(task)
                curves.setdefault(task, {}).setdefault(run.variant.label, []).append(
                    (run.seed, timesteps, cpu, returns, measured)
                )
    return curves


def return_within_budget(cpu: np.ndarray, returns: np.ndarray, budget_seconds: float) -> float:
    """The return of the last evaluation that finished within the budget (NaN where none did)."""
    within = np.flatnonzero(cpu <= budget_seconds)
    return float(returns[within[-1]]) if len(within) else float("nan")


def cpu_budget_lines(curves: CpuCurves, runs: dict[str, list[Run]], minutes: float, reps: int) -> list[str]:
    """The table of the IQM at an equal CPU budget, per task and algorithm, with the CPU models the runs used."""
    lines = [
        "",
        f"## Return at an equal CPU budget of {minutes:g} CPU-minutes",
        "",
        "Per seed, the last evaluation that finished within the budget (the training process's CPU time, evaluations "
        "included); IQM over seeds with its 95 % bootstrap CI. A seed none of whose evaluations finished within it "
        "is left out and counted, and so is a seed whose CPU time was not recorded.",
        "",
        "| task | algorithm | seeds | IQM [95 % CI] | median CPU-minutes per run | CPU time at each evaluation | CPU "
        "models (runs) |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, by_label in curves.items():
        for label, seeds in by_label.items():
            timed = [seed for seed in seeds if np.isfinite(seed[2]).all()]  # a run whose CPU time is known
            values = np.array([return_within_budget(cpu, returns, 60 * minutes) for _, _, cpu, returns, _ in timed])
            finished = values[np.isfinite(values)]
            untimed = f" ({len(seeds) - len(timed)} without CPU time)" if len(timed) < len(seeds) else ""
            done = [run for run in runs[task] if run.finished and run.variant.label == label]
            totals = np.array([run.cpu_seconds for run in done])
            median = f"{np.nanmedian(totals) / 60:.1f}" if np.isfinite(totals).any() else "not recorded"
            lines.append(
                f"| {task} | {label} | {len(finished)}{_left_out(len(values) - len(finished))}{untimed} | "
                f"{_iqm_text(finished, label, reps)} | {median} | {_clock_text(seeds)} | {_cpu_models(done)} |"
            )
    return lines


def _left_out(count: int) -> str:
    return f" ({count} left out)" if count else ""


def _iqm_text(values: np.ndarray, label: str, reps: int) -> str:
    if not len(values):
        return "no evaluation within the budget"
    point, low, high = iqm_with_ci({label: values}, reps)[label]
    return f"{point:.1f} [{low:.1f}, {high:.1f}]"


def _clock_text(seeds: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, bool]]) -> str:
    """How the CPU times of a row's evaluations were obtained, with the number of seeds of each kind."""
    measured = sum(seed[4] for seed in seeds)
    unknown = sum(not seed[4] and not np.isfinite(seed[2]).all() for seed in seeds)
    spread = len(seeds) - measured - unknown
    parts = [f"measured ({measured})"] if measured else []
    parts += [f"the total spread over the steps ({spread})"] if spread else []
    parts += [f"not recorded ({unknown})"] if unknown else []
    return ", ".join(parts)


def _cpu_models(runs: list[Run]) -> str:
    """The CPU models that trained the runs, with their counts (the first field of each run's machine line)."""
    models = [run.machine.split(",")[0] if run.machine else "not recorded" for run in runs]
    return ", ".join(f"{model} ({models.count(model)})" for model in sorted(set(models)))


def fastest_ms_per_update(models: dict[str, Any], learning_starts: int, n_blocks: int, n_updates: int) -> dict[str, float]:
    """
    CPU milliseconds per gradient update of each model, the fastest of ``n_blocks`` interleaved blocks of
    ``n_updates``, after ``learning_starts + 1`` steps of ``learn`` have filled its buffer (the first update is there).
    """
    for model in models.values():
        model.learn(learning_starts + 1)
    updates = {label: train_block(model, n_updates) for label, model in models.items()}
    best = dict.fromkeys(updates, float("inf"))
    for _ in range(n_blocks):
        for label, update in updates.items():
            start = time.process_time()
            update()
            best[label] = min(best[label], (time.process_time() - start) * 1000 / n_updates)
    return best


def train_block(model: Any, n_updates: int) -> Callable[[], Any]:
    """A call that runs ``n_updates`` of ``model``'s gradient steps at its own batch size."""
    return lambda: model.train(gradient_steps=n_updates, batch_size=model.batch_size)
