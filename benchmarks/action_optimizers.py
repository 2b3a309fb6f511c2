"""
Policy quality in higher dimensions: how good is the action each way of maximising picks, and what does it cost?

For action dimensions 3, 6, 8 and 17 (Hopper, Walker2d/HalfCheetah, Ant and Humanoid), a rank-3 Legendre Q-functional
with a randomly initialised [256, 256] tanh coefficient network (the task's observation size; observations drawn from
N(0, 1)) gives each of ``--states`` states its own Q(s, .). Per state, each method picks an action:

- ``uniform``: the best of 1000 uniform samples (the paper's policy);
- ``cem``, ``coordinate`` and ``gradient``: the same 1000 samples, then ``action_optimizer="cem"`` /
  ``"coordinate"`` / ``"gradient"`` with their default settings (``sb3_qfunctional.common.action_optimizers``).

``--interaction-orders 1 2 whole`` measures each of these bases in turn (``interaction_order=m``: only the terms that
couple at most ``m`` action dimensions; ``whole``, the default: every term), each with its own random network.

Two measures of the picked action, both under the state's own Q:

- the paper's Figure 2 metric: the fraction of 10,000 uniform random actions whose Q is below it;
- the gap to the best action a long optimisation finds (gradient ascent from the best 32 of 10,000 uniform samples,
  100 steps; the best of that and of every method's pick), as a share of the spread between that best and the median
  random action: ``(Q* - Q) / (Q* - Q_median)``, 0 for the best action, 1 for a median one.

Cost: the wall-clock time of one selection (the 1000-sample GEMM, and the refinement), one torch thread, median over
``--repeats``: for one state (``predict``) and for 512 states (one target refinement in an update, batch 512).

    python -m benchmarks.action_optimizers

A trained agent's coefficient network can replace the random one: ``--agent <model.zip> <env id>`` (its states are
collected by running its deterministic policy).

Returns: ``--returns-agent <model.zip> <env id>`` evaluates a trained agent's deterministic policy over ``--episodes``
episodes once per method, the same Q-functional acting through each (``load(path, action_optimizer=method,
action_optimizer_kwargs=None)``: the method's default settings, whatever the agent was trained with). The episodes
start from the same seeded states for every method. An agent with an action constraint keeps it, and the
refinements it rejects fall back to the best feasible sample, so this also measures constrained agents, which the
quality table cannot (it maximises over the whole box).

Writes ``action_optimizers.{md,csv}`` (and ``action_optimizer_returns.csv`` with ``--returns-agent``) to
``--output-dir``.
"""

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import cast

import torch as th

from benchmarks.common import collect_states, load_agent
from sb3_qfunctional.common.action_optimizers import ACTION_OPTIMIZERS, GradientAscentOptimizer, make_action_optimizer
from sb3_qfunctional.common.bases import LegendreBasis, evaluate_paired, evaluate_shared
from sb3_qfunctional.common.torch_layers import EnsembleMLP
from sb3_qfunctional.compare.machine import command_line, machine_description
from sb3_qfunctional.compare.reports import write_report

#: action dimension -> (a task with it, its observation size)
TASKS = {3: ("Hopper-v5", 11), 6: ("Walker2d-v5", 17), 8: ("Ant-v5", 105), 17: ("Humanoid-v5", 348)}
METHODS = ("uniform", *sorted(ACTION_OPTIMIZERS))
N_SAMPLES = 1000
CSV_COLUMNS = "source,action_dim,method,fraction_below,normalised_gap,ms_predict,ms_update"
RETURNS_COLUMNS = "source,action_dim,method,episodes,mean_return,std_return,cpu_seconds_per_episode"

Coefficients = Callable[[th.Tensor], th.Tensor]  # observations [B, obs] -> coefficients [B, F]


def select(method: str, coefficients: th.Tensor, basis: LegendreBasis, generator: th.Generator) -> th.Tensor:
    """The action ``[B, d]`` each method picks for coefficients ``[B, F]`` (fresh uniform samples from ``generator``)."""
    candidates = th.rand(N_SAMPLES, basis.action_dim, generator=generator) * 2 - 1
    q_values = evaluate_shared(coefficients, basis(candidates))  # [B, K]: the first stage, one GEMM
    if method == "uniform":
        return candidates[q_values.argmax(dim=1)]
    optimizer = make_action_optimizer(method)
    assert optimizer is not None
    actions, _ = optimizer.refine(coefficients, basis, candidates, q_values, generator)
    return actions


def long_optimisation(coefficients: th.Tensor, basis: LegendreBasis, generator: th.Generator) -> th.Tensor:
    """The best action found by gradient ascent from the best 32 of 10,000 uniform samples, 100 steps: ``[B, d]``."""
    candidates = th.rand(10_000, basis.action_dim, generator=generator) * 2 - 1
    q_values = evaluate_shared(coefficients, basis(candidates))
    optimizer = GradientAscentOptimizer(n_starts=32, n_iterations=100, step_size=0.2)
    actions, _ = optimizer.refine(coefficients, basis, candidates, q_values)
    return actions


def milliseconds(method: str, coefficients: th.Tensor, basis: LegendreBasis, repeats: int) -> float:
    """Median wall-clock time of one ``select`` call, in ms."""
    generator = th.Generator().manual_seed(0)
    select(method, coefficients, basis, generator)  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        select(method, coefficients, basis, generator)
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def measure(
    source: str, coefficient_fn: Coefficients, observations: th.Tensor, basis: LegendreBasis, repeats: int
) -> list[dict[str, object]]:
    """One row per method for one source of Q-functionals (a random network, or a trained agent)."""
    generator = th.Generator().manual_seed(1)
    with th.no_grad():
        coefficients = coefficient_fn(observations)  # [B, F]
        random_actions = th.rand(10_000, basis.action_dim, generator=generator) * 2 - 1
        q_random = evaluate_shared(coefficients, basis(random_actions))  # [B, 10000]
        picks = {method: select(method, coefficients, basis, generator) for method in METHODS}
        q_picks = {method: evaluate_paired(coefficients, basis(actions)) for method, actions in picks.items()}
        q_long = evaluate_paired(coefficients, basis(long_optimisation(coefficients, basis, generator)))
        q_best = th.stack([q_long, *q_picks.values()]).amax(dim=0)  # [B]
        q_median = q_random.median(dim=1).values
        one_state = coefficient_fn(observations[:1])
        batch = coefficient_fn(observations[:512].repeat(-(-512 // len(observations)), 1)[:512])
        rows = []
        for method in METHODS:
            fraction = (q_random < q_picks[method].unsqueeze(1)).float().mean(dim=1)
            gap = (q_best - q_picks[method]) / (q_best - q_median).clamp(min=1e-12)
            rows.append(
                dict(
                    source=source,
                    action_dim=basis.action_dim,
                    method=method,
                    fraction_below=float(fraction.mean()),
                    normalised_gap=float(gap.mean()),
                    ms_predict=milliseconds(method, one_state, basis, repeats),
                    ms_update=milliseconds(method, batch, basis, max(1, repeats // 10)),
                )
            )
    return rows


def parse_order(parser: argparse.ArgumentParser, order: str) -> int | None:
    """``--interaction-orders``' values: ``whole`` (``None``) or a positive integer."""
    if order == "whole":
        return None
    if not order.isdigit() or int(order) < 1:
        parser.error(f"--interaction-orders: each is 'whole' or a positive integer, got {order!r}")
    return int(order)


def random_network(obs_dim: int, basis: LegendreBasis, seed: int) -> Coefficients:
    th.manual_seed(seed)
    network = EnsembleMLP(1, obs_dim, basis.n_features, [256, 256], th.nn.Tanh)
    return lambda observations: network(observations.unsqueeze(0))[0]


def agent_source(path: str, env_id: str, n_states: int) -> tuple[str, Coefficients, th.Tensor, LegendreBasis]:
    """A trained Q-functional's mean-of-critics coefficient network and states from its own policy."""
    model = load_agent(path, env_id)
    basis = model.policy.basis
    if not isinstance(basis, LegendreBasis):
        raise SystemExit(f"--agent {path}: this benchmark measures Legendre bases, the agent has {type(basis).__name__}")
    states = th.as_tensor(collect_states(model, env_id, n_states, seed=0))
    return f"{env_id} agent {path}", lambda obs: model.policy.q_net(obs).mean(dim=0), states, basis


def agent_returns(path: str, env_id: str, episodes: int) -> list[dict[str, object]]:
    """One row per method: the agent's deterministic return when it acts through that method, and its CPU cost."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    rows = []
    for method in METHODS:
        # The optimizer's settings go too: an agent trained with one optimizer keeps no settings meant for it
        optimizer = None if method == "uniform" else method
        model = load_agent(path, env_id, action_optimizer=optimizer, action_optimizer_kwargs=None)
        env = make_vec_env(env_id, n_envs=1, seed=0)  # the same start states for every method
        start = time.process_time()
        returns, _ = evaluate_policy(model, env, n_eval_episodes=episodes, deterministic=True, return_episode_rewards=True)
        returns = cast(list[float], returns)  # (return_episode_rewards: one return per episode)
        cpu_seconds = time.process_time() - start
        env.close()
        rows.append(
            dict(
                source=f"{env_id} agent {path}",
                action_dim=model.policy.action_dim,
                method=method,
                episodes=episodes,
                mean_return=float(statistics.mean(returns)),
                std_return=float(statistics.pstdev(returns)),
                cpu_seconds_per_episode=cpu_seconds / episodes,
            )
        )
    return rows


def write_csv(path: Path, columns: str, rows: list[dict[str, object]]) -> None:
    with open(path, "w") as csv_file:
        csv_file.write(columns + "\n")
        csv_file.writelines(",".join(str(row[key]) for key in columns.split(",")) + "\n" for row in rows)


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dims", nargs="+", type=int, default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--interaction-orders", nargs="+", default=["whole"], metavar="ORDER",
                        help="the random networks' bases: 'whole' (every rank-3 term) or an interaction_order")  # fmt: skip
    parser.add_argument("--states", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=50, help="timed calls for one state (a tenth for 512 states)")
    parser.add_argument("--agent", nargs=2, action="append", default=[], metavar=("MODEL", "ENV"),
                        help="a trained QFunctionalTD3 (a .zip, or a compare-tool run folder) and its env id")  # fmt: skip
    parser.add_argument("--returns-agent", nargs=2, action="append", default=[], metavar=("MODEL", "ENV"),
                        help="a trained QFunctionalTD3 whose deterministic return is measured with each method")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes per method (--returns-agent)")
    parser.add_argument("--output-dir", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--smoke", action="store_true", help="a toy run in seconds (for the tests)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.dims, args.states, args.repeats = [3], 8, 2
    orders = [parse_order(parser, order) for order in args.interaction_orders]
    th.set_num_threads(1)
    rows = []
    for dim in args.dims:
        task, obs_dim = TASKS[dim]
        observations = th.randn(args.states, obs_dim, generator=th.Generator().manual_seed(dim))
        for order in orders:
            basis = LegendreBasis(dim, 3, interaction_order=order)
            label = "" if order is None else f"; interaction_order={order}: {basis.n_features} features"  # (no comma: CSV)
            rows += measure(f"random network ({task} sizes{label})", random_network(obs_dim, basis, dim), observations,
                            basis, args.repeats)  # fmt: skip
    for path, env_id in args.agent:
        source, coefficient_fn, states, basis = agent_source(path, env_id, args.states)
        rows += measure(source, coefficient_fn, states, basis, args.repeats)

    return_rows = [row for path, env_id in args.returns_agent for row in agent_returns(path, env_id, args.episodes)]

    args.output_dir.mkdir(parents=True, exist_ok=True)
    write_csv(args.output_dir / "action_optimizers.csv", CSV_COLUMNS, rows)
    if return_rows:
        write_csv(args.output_dir / "action_optimizer_returns.csv", RETURNS_COLUMNS, return_rows)
    lines = [
        "# Maximising Q(s, .) in higher dimensions: uniform samples, CEM, coordinate and gradient refinement",
        "",
        f"Command: `{command_line('benchmarks.action_optimizers', argv)}`",
        "",
        f"Machine: {machine_description()}; one torch thread.",
        "",
        f"{args.states} states per source; a rank-3 Legendre basis (the whole basis unless the source names an "
        f"interaction order); {N_SAMPLES} uniform samples in the first stage of every method. Optimizer settings: the "
        "defaults (CEM: 64 samples, 6 elites, 2 iterations; coordinate: 1 start, 2 sweeps of 33 values per dimension; "
        "gradient: 4 starts, 10 steps of 0.1 with backtracking).",
        "",
        "| source | d | method | beats this share of random actions | gap to the best found | ms per predict (1 state) "
        "| ms per update (512 states) |",
        "|---|---|---|---|---|---|---|",
        *(
            f"| {row['source']} | {row['action_dim']} | {row['method']} | {100 * float(row['fraction_below']):.2f} % "  # type: ignore[arg-type]
            f"| {float(row['normalised_gap']):.3f} | {float(row['ms_predict']):.2f} | {float(row['ms_update']):.1f} |"  # type: ignore[arg-type]
            for row in rows
        ),
    ]
    if return_rows:
        lines += [
            "",
            f"## Returns: each trained agent acting through each method ({args.episodes} deterministic episodes)",
            "",
            "The same agent, loaded with `action_optimizer=<method>` (and its default settings); episodes from the same "
            "seeded start states.",
            "",
            "| source | d | method | return, mean ± std | CPU s per episode |",
            "|---|---|---|---|---|",
            *(
                f"| {row['source']} | {row['action_dim']} | {row['method']} | {float(row['mean_return']):.1f} ± "  # type: ignore[arg-type]
                f"{float(row['std_return']):.1f} | {float(row['cpu_seconds_per_episode']):.1f} |"  # type: ignore[arg-type]
                for row in return_rows
            ),
        ]
    return write_report(args.output_dir / "action_optimizers.md", lines)


if __name__ == "__main__":
    main()
