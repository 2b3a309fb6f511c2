"""
Where the CPU time of one gradient update goes: QFunctionalTD3's coefficient networks, its bootstrap GEMM and its
top-n selection, against RL Zoo's SAC, at the action dimensions of HalfCheetah-v5 (6) and Humanoid-v5 (17).

    python -m benchmarks.update_profile --updates 50 --blocks 3

Every model is built on the task itself and its replay buffer filled with ``--learning-starts`` random steps. The
update's cost is the fastest of ``--blocks`` blocks of ``--updates`` gradient steps (process CPU time, one torch
thread, no profiler); its split is read from ``torch.profiler`` over one more block, as each operator's share of the
block's self CPU time, with the operators grouped by what they compute (``CATEGORIES``):

- QFunctionalTD3's ensemble layers run as ``baddbmm`` (forward) and ``bmm`` (backward), so those, the activations and
  the LayerNorms are its networks; its one ``mm`` per update is the bootstrap GEMM (the next states' coefficients of
  both critics against the ``n_bootstrap_samples`` candidates' features), and ``topk`` the top-n mean of the target;
- SAC's ``nn.Linear`` layers run as ``addmm`` and ``mm``: all of them are networks (actor and critics).

The report lists each configuration's largest operators beside the split, so that the grouping can be checked.
Configurations: QFunctionalTD3 with its class defaults (rank-3 Legendre basis, two [256, 256] critics, 1000
bootstrap samples), with tanh and no normalisation (the paper's networks) or ReLU and LayerNorm (``relu_layer_norm``,
issue 39's candidate), at batch 512 and 256, and the latter with ``interaction_order=1`` too, as are both networks at
batch 512 (the two arms of the Humanoid-v5 screen);
SAC with RL Zoo's MuJoCo settings (SB3's defaults for what an update costs: batch 256, [256, 256] networks).
Writes ``update_profile.md`` to ``--output-dir`` (``benchmarks/results``).
"""

import argparse
from collections import defaultdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3 import SAC
from torch import nn
from torch.profiler import ProfilerActivity, profile

from benchmarks.common import fastest_ms_per_update, train_block
from sb3_qfunctional import QFunctionalTD3
from sb3_qfunctional.compare.machine import command_line, machine_description
from sb3_qfunctional.compare.reports import write_report

TASKS = ("HalfCheetah-v5", "Humanoid-v5")
#: label -> (activation, normalization, interaction_order, batch size); SAC is added on every task
QF_CONFIGURATIONS: dict[str, tuple[type[nn.Module], str | None, int | None, int]] = {
    "QF tanh, batch 512": (nn.Tanh, None, None, 512),
    "QF ReLU+LayerNorm, batch 512": (nn.ReLU, "layer_norm", None, 512),
    "QF ReLU+LayerNorm, batch 256": (nn.ReLU, "layer_norm", None, 256),
    "QF ReLU+LayerNorm, order 1, batch 256": (nn.ReLU, "layer_norm", 1, 256),
    # the two arms of the Humanoid-v5 screen (humanoid_cost.md's amendment), at the entry's batch
    "QF tanh, order 1, batch 512": (nn.Tanh, None, 1, 512),
    "QF ReLU+LayerNorm, order 1, batch 512": (nn.ReLU, "layer_norm", 1, 512),
}
SAC_LABEL = "SAC (RL Zoo)"
#: category -> the operators it holds (self CPU time), besides the optimizers' own ``Optimizer.step#...`` ranges, which
#: go to "optimizer"; everything else is "other"
CATEGORIES = {
    "networks": ("aten::bmm", "aten::baddbmm", "aten::addmm", "aten::native_layer_norm",
                 "aten::native_layer_norm_backward", "aten::clamp_min", "aten::threshold_backward", "aten::tanh",
                 "aten::tanh_backward", "aten::relu"),
    "bootstrap GEMM": ("aten::mm",),
    "top-n selection": ("aten::topk",),
    "optimizer": ("aten::_fused_adam_", "aten::_foreach_add_", "aten::_foreach_mul_", "aten::_foreach_addcmul_",
                  "aten::_foreach_addcdiv_", "aten::_foreach_sqrt", "aten::_foreach_div_"),
}  # fmt: skip
#: SAC has no bootstrap GEMM: its ``mm`` are the backward passes of its linear layers
SAC_NETWORK_OPS = ("aten::mm",)


def make_model(label: str, env_id: str, learning_starts: int, seed: int) -> Any:
    """One configuration on the task itself (``QF_CONFIGURATIONS`` or SAC)."""
    env = gym.make(env_id)
    if label == SAC_LABEL:
        return SAC("MlpPolicy", env, learning_starts=learning_starts, seed=seed)
    activation_fn, normalization, order, batch_size = QF_CONFIGURATIONS[label]
    policy_kwargs = dict(activation_fn=activation_fn, normalization=normalization, interaction_order=order, n_critics=2)
    return QFunctionalTD3("QFPolicy", env, learning_starts=learning_starts, batch_size=batch_size,
                          policy_kwargs=policy_kwargs, seed=seed)  # fmt: skip


def operator_times(model: Any, n_updates: int) -> tuple[dict[str, float], dict[str, int]]:
    """
    Self CPU milliseconds per update of each operator, over one profiled block of ``n_updates``, and how many times
    each was called in the block.
    """
    with profile(activities=[ProfilerActivity.CPU]) as profiler:
        train_block(model, n_updates)()
    events = profiler.key_averages()
    return {event.key: event.self_cpu_time_total / 1000 / n_updates for event in events}, {
        event.key: event.count for event in events
    }


def check_grouping(label: str, counts: dict[str, int], n_updates: int) -> None:
    """
    The grouping's premise for a Q-functional: its one ``mm`` per update is the bootstrap GEMM (its layers run as
    ``baddbmm``/``bmm``). Another count means the code changed under the grouping: an error, not a wrong report.
    """
    if counts.get("aten::mm", 0) != n_updates:
        raise RuntimeError(
            f"{label}: {counts.get('aten::mm', 0)} aten::mm calls in {n_updates} updates, not one per update: "
            "the bootstrap GEMM can no longer be told apart; update CATEGORIES"
        )


def split(times: dict[str, float], is_sac: bool) -> dict[str, float]:
    """Each category's share of the profiled self CPU time."""
    shares: dict[str, float] = defaultdict(float)
    total = sum(times.values())
    for name, milliseconds in times.items():
        if is_sac and name in SAC_NETWORK_OPS:
            category = "networks"
        elif name.startswith("Optimizer."):
            category = "optimizer"
        else:
            category = next((key for key, names in CATEGORIES.items() if name in names), "other")
        shares[category] += milliseconds / total
    return {category: shares[category] for category in (*CATEGORIES, "other")}


def main(argv: list[str] | None = None) -> Path:
    """Time and profile every configuration on every task and write the report; returns its path."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--updates", type=int, default=50, help="gradient steps per block")
    parser.add_argument("--blocks", type=int, default=3, help="timed blocks per configuration (then one profiled)")
    parser.add_argument("--learning-starts", type=int, default=1000, help="random steps in the buffer first")
    parser.add_argument("--top-operators", type=int, default=5, help="operators listed per configuration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output-dir", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args(argv)
    for name in ("updates", "blocks", "learning_starts", "top_operators"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    th.set_num_threads(1)
    rows, operators = [], []
    labels = [*QF_CONFIGURATIONS, SAC_LABEL]
    for task in args.tasks:
        models = {label: make_model(label, task, args.learning_starts, args.seed) for label in labels}
        milliseconds = fastest_ms_per_update(models, args.learning_starts, args.blocks, args.updates)
        for label, model in models.items():
            times, counts = operator_times(model, args.updates)
            if label != SAC_LABEL:
                check_grouping(label, counts, args.updates)
            shares = split(times, label == SAC_LABEL)
            cells = " | ".join(f"{100 * share:.0f} %" for share in shares.values())
            rows.append(f"| {task} | {label} | {milliseconds[label]:.1f} | {cells} |")
            total = sum(times.values())
            largest = sorted(times.items(), key=lambda item: -item[1])[: args.top_operators]
            listed = ", ".join(f"`{name}` {100 * ms / total:.0f} %" for name, ms in largest)
            operators.append(f"- {task}, {label}: {listed}")
    lines = [
        "# Where an update's CPU time goes",
        "",
        f"Command: `{command_line('benchmarks.update_profile', argv)}`",
        "",
        f"Machine: {machine_description()}",
        "",
        f"CPU ms per update: the fastest of {args.blocks} blocks of {args.updates} gradient steps (process CPU time, "
        f"one torch thread, no profiler), after {args.learning_starts} random steps in the buffer. The shares: each "
        f"group of operators' part of the self CPU time that `torch.profiler` measured over one more block of "
        f"{args.updates} (see the module's docstring for the grouping; the profiler's own overhead is in 'other').",
        "",
        "| task | configuration | CPU ms per update | networks | bootstrap GEMM | top-n selection | optimizer | other |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "The largest operators of each configuration (share of its profiled self CPU time):",
        "",
        *operators,
    ]
    args.output_dir.mkdir(parents=True, exist_ok=True)
    return write_report(args.output_dir / "update_profile.md", lines)


if __name__ == "__main__":
    main()
