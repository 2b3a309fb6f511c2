"""
CPU time per update of QFunctionalTD3 with the whole rank-3 basis and with bounded interaction orders, against RL
Zoo's TD3 and SAC at their own settings, at the action dimensions of Walker2d-v5 (6), Ant-v5 (8) and Humanoid-v5 (17).

    python -m benchmarks.basis_cost --updates 200 --blocks 3

Every model is built on the task itself, its replay buffer filled with ``--learning-starts`` random steps, then its
``train`` is timed in ``--blocks`` interleaved blocks of ``--updates`` gradient steps each (process CPU time, one torch
thread); the table gives the fastest block's CPU milliseconds per update. Settings:

- QFunctionalTD3: the class defaults (the chosen settings of ``hyperparams/qfunctional_td3.yml``: batch 512, two
  [256, 256] tanh critics, 1000 bootstrap samples) with the rank-3 Legendre basis, whole or with
  ``interaction_order`` 2 or 1, at each of ``--batch-sizes`` (512, the default's, and 256, RL Zoo's);
- TD3 and SAC: RL Zoo's tuned MuJoCo entries (``hyperparams/td3.yml``, ``sac.yml``), which keep SB3's defaults for
  everything an update costs: batch 256, [400, 300] networks for TD3 and [256, 256] for SAC, one gradient step per
  env step.

Writes ``basis_cost.md`` to ``--output-dir`` (``benchmarks/results``).
"""

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3 import SAC, TD3

from benchmarks.common import fastest_ms_per_update
from sb3_qfunctional import QFunctionalTD3
from sb3_qfunctional.common.bases import count_features
from sb3_qfunctional.compare.machine import command_line, machine_description
from sb3_qfunctional.compare.reports import write_report

TASKS = ("Walker2d-v5", "Ant-v5", "Humanoid-v5")
#: basis label -> the ``interaction_order`` of the rank-3 basis (``None``: the whole basis)
QF_BASES: dict[str, int | None] = {"whole basis": None, "order 2": 2, "order 1": 1}
BASELINES = ("TD3 (RL Zoo)", "SAC (RL Zoo)")
BATCH_SIZES = (512, 256)


def qf_label(basis: str, batch_size: int) -> str:
    """The table's name of a QFunctionalTD3 configuration."""
    return f"QFunctionalTD3, {basis}, batch {batch_size}"


def make_model(label: str, env_id: str, learning_starts: int, seed: int, qf: dict[str, tuple[int | None, int]]) -> Any:
    """One of the compared configurations, on the task itself (``qf``: label -> (interaction order, batch size))."""
    env = gym.make(env_id)
    if label in qf:
        order, batch_size = qf[label]
        policy_kwargs = dict(n_critics=2, interaction_order=order)
        return QFunctionalTD3("QFPolicy", env, learning_starts=learning_starts, batch_size=batch_size,
                              policy_kwargs=policy_kwargs, seed=seed)  # fmt: skip
    algo = {"TD3 (RL Zoo)": TD3, "SAC (RL Zoo)": SAC}[label]
    return algo("MlpPolicy", env, learning_starts=learning_starts, seed=seed)


def main(argv: list[str] | None = None) -> Path:
    """Time every configuration on every task and write the report; returns its path."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--updates", type=int, default=200, help="gradient steps per timed block")
    parser.add_argument("--blocks", type=int, default=3, help="interleaved blocks per configuration")
    parser.add_argument("--learning-starts", type=int, default=1000, help="random steps in the buffer before timing")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=list(BATCH_SIZES),
                        help="QFunctionalTD3's batch sizes (TD3 and SAC keep RL Zoo's 256)")  # fmt: skip
    parser.add_argument("--output-dir", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    if any(size < 1 for size in args.batch_sizes):
        parser.error(f"--batch-sizes must be positive, got {args.batch_sizes}")
    for name in ("updates", "blocks", "learning_starts"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    qf = {qf_label(basis, size): (order, size) for size in args.batch_sizes for basis, order in QF_BASES.items()}
    labels = [*qf, *BASELINES]
    rows = []
    for task in args.tasks:
        models = {label: make_model(label, task, args.learning_starts, args.seed, qf) for label in labels}
        milliseconds = fastest_ms_per_update(models, args.learning_starts, args.blocks, args.updates)
        action_dim = int(models[labels[0]].action_space.shape[0])
        for label in labels:
            features = count_features("legendre", action_dim, 3, qf[label][0]) if label in qf else None
            rows.append((task, action_dim, label, features, milliseconds[label], milliseconds["SAC (RL Zoo)"]))
    lines = [
        "# CPU time per update: bounded interaction orders against RL Zoo's TD3 and SAC",
        "",
        f"Command: `{command_line('benchmarks.basis_cost', argv)}`",
        "",
        f"Machine: {machine_description()}",
        "",
        f"Each configuration's fastest of {args.blocks} interleaved blocks of {args.updates} gradient steps (process "
        f"CPU time, one torch thread), after {args.learning_starts} random steps in the buffer. QFunctionalTD3: its "
        "class defaults (two [256, 256] tanh critics, 1000 bootstrap samples, top 10; the default batch is 512) with "
        "the rank-3 Legendre basis, at the batch sizes named; TD3 and SAC: RL Zoo's MuJoCo entries (SB3's defaults "
        "for what an update costs: batch 256, [400, 300] and [256, 256] networks).",
        "",
        "| task | d | configuration | features | CPU ms per update | against SAC |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {task} | {d} | {label} | {features if features is not None else '-'} | {ms:.2f} | {ms / sac:.2f}x |"
        for task, d, label, features, ms, sac in rows
    ]
    args.output_dir.mkdir(parents=True, exist_ok=True)
    return write_report(args.output_dir / "basis_cost.md", lines)


if __name__ == "__main__":
    main()
