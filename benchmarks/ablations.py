"""
Ablations for the sample-efficiency study: which changes to the paper's ``QFunctionalTD3`` settings make it learn
faster at a 100k-step budget (the options of CrossQ's critic, action optimizers, and ordinary keywords).

    python -m benchmarks.ablations --env Hopper-v5 --steps 100000 --seeds 3 --first-seed 100 --eval-episodes 10

Every variant is the paper's setting for the task (``hyperparams/paper/qfunctional_td3.yml``) with the overrides
listed in ``VARIANTS``; each override set is named once and the variants build on each other, so the table reads as
a path from the paper's settings to the chosen one. Settings are chosen on seeds that are not reported (100 and up,
by default): the study's reported runs use seeds 0-2 (0-4 where intervals overlap).

Runs go through the compare tool's machinery (one zoo process per run, resumable and lockable: see
``python -m sb3_qfunctional.compare --help``); ``--only`` trains a subset, and the report always covers every variant,
the ones not run yet included. Writes ``ablations_<env>_<steps>.{csv,md,png}`` to ``--output-dir``.
"""

import argparse
from pathlib import Path

from sb3_qfunctional.compare.cli import add_run_arguments, apply_smoke_settings, require_whole_basis_default, run_from_args
from sb3_qfunctional.compare.reports import report_header, settings_line, write_report, write_results
from sb3_qfunctional.compare.runs import Variant

ALGO = "qfunctional_td3"


def policy_kwargs(**overrides: str) -> str:
    """
    The zoo override of the paper YAML's ``policy_kwargs`` for ``qfunctional_td3`` (the same for every task up to 9
    action dimensions; Humanoid-v5's also writes out ``interaction_order=None``) with entries added or replaced; each
    value is Python source, as the zoo evaluates it (``normalization="'layer_norm'"``). Without an ``interaction_order``
    it takes the class default, the whole basis up to 9 action dimensions: ``main`` refuses such a variant beyond.
    """
    entries = {"basis": "'legendre'", "rank": "3", "net_arch": "[256, 256]", "activation_fn": "nn.Tanh", "n_critics": "2"}
    entries.update(overrides)
    return 'policy_kwargs:"dict(' + ", ".join(f"{key}={value}" for key, value in entries.items()) + ')"'


FAST = ("learning_rate:0.001", "learning_starts:5000")
CROSSQ = (*FAST, "target_network:False", policy_kwargs(normalization="'batch_renorm'"))

#: label -> (what it changes, its zoo ``-params`` overrides of the paper's settings)
VARIANTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "paper": ("the paper's Table 2 settings", ()),
    "lr1e-3": ("learning rate 1e-3 (the baselines' rate)", ("learning_rate:0.001",)),
    "lr1e-3_ls5k": ("and 5k random warm-up steps (CrossQ's)", FAST),
    "lr3e-4_ls5k": ("learning rate 3e-4, 5k warm-up", ("learning_rate:0.0003", "learning_starts:5000")),
    "layer_norm": ("lr1e-3_ls5k with LayerNorm in the coefficient networks",
                   (*FAST, policy_kwargs(normalization="'layer_norm'"))),
    "crossq": ("lr1e-3_ls5k with batch renorm and no target network (CrossQ's critic)", CROSSQ),
    "crossq_relu": ("crossq with ReLU", (*FAST, "target_network:False",
                                         policy_kwargs(normalization="'batch_renorm'", activation_fn="nn.ReLU"))),
    "crossq_gradient": ("crossq, the action taken refined by gradient ascent",
                        (*CROSSQ, "action_optimizer:'gradient'")),
    "crossq_cem": ("crossq, the action taken refined by CEM", (*CROSSQ, "action_optimizer:'cem'")),
    "crossq_gradient_targets": ("crossq_gradient, and the targets' maximisers refined too (about 10x the update cost)",
                                (*CROSSQ, "action_optimizer:'gradient'", "action_optimizer_kwargs:dict(refine_targets=True)")),
    "crossq_utd2": ("crossq with 2 gradient steps per env step", (*CROSSQ, "gradient_steps:2")),
    "nstep3": ("lr1e-3_ls5k with 3-step returns (SB3's NStepReplayBuffer)", (*FAST, "n_steps:3")),
    "utd2": ("lr1e-3_ls5k with 2 gradient steps per env step", (*FAST, "gradient_steps:2")),
    "bs256": ("lr1e-3_ls5k with batches of 256 (RL Zoo's TD3 and SAC; the paper's 512 costs twice the update)",
              (*FAST, "batch_size:256")),
    "gradient": ("lr1e-3_ls5k, the action taken refined by gradient ascent", (*FAST, "action_optimizer:'gradient'")),
    "normalize": ("lr1e-3_ls5k with observations normalised by SB3's VecNormalize (the zoo's `normalize`; rewards "
                  "as they are)", (*FAST, 'normalize:"dict(norm_obs=True, norm_reward=False)"')),
    "relu": ("lr1e-3_ls5k with ReLU in the coefficient networks", (*FAST, policy_kwargs(activation_fn="nn.ReLU"))),
    "top100": ("lr1e-3_ls5k, the target the mean of the top 10 % (100 of 1000) samples, not 1 %",
               (*FAST, "top_n:100")),
    "rank2": ("lr1e-3_ls5k with a rank-2 basis (quadratic in the action)", (*FAST, policy_kwargs(rank="2"))),
    "multiscale": ("lr1e-3_ls5k, each candidate a uniform one scaled by its own U(0, 1) factor (calm actions too)",
                   (*FAST, policy_kwargs(sample_distribution="'multiscale'"))),
    "multiscale_warmup": ("multiscale, and the random warm-up drawn from it too (calm warm-up data)",
                          (*FAST, policy_kwargs(sample_distribution="'multiscale'"), "warmup_distribution:'multiscale'")),
    "multiscale_warmup_fourier": ("multiscale_warmup with the Fourier basis (features of one norm everywhere in the box, "
                                  "so noise in the coefficients does not favour edge actions; `benchmarks/edge_bias.py`)",
                                  (*FAST, policy_kwargs(basis="'fourier'", sample_distribution="'multiscale'"),
                                   "warmup_distribution:'multiscale'")),
    "multiscale_warmup_min": ("multiscale_warmup, acting on the minimum over the critics, as SAC's actor does "
                              "(candidates where they disagree rank lower)",
                              (*FAST, policy_kwargs(sample_distribution="'multiscale'", acting_reduction="'min'"),
                               "warmup_distribution:'multiscale'")),
    "double_q": ("lr1e-3_ls5k, the target's candidates chosen by the online networks, valued by the target ones",
                 (*FAST, "double_q:True")),
    "fourier": ("lr1e-3_ls5k with the Fourier basis (uniform candidates and warm-up)",
                (*FAST, policy_kwargs(basis="'fourier'"))),
    "mixed_warmup_fourier": ("fourier, the candidates and the warm-up half uniform, half multiscale (the uniform "
                             "coverage Hopper needs, and calm actions for Ant)",
                             (*FAST, policy_kwargs(basis="'fourier'", sample_distribution="'mixed'"),
                              "warmup_distribution:'mixed'")),
    # The screen of 2026-12-23 (issue 39, the rule in benchmarks/results/ablations_HalfCheetah-v5_100k.md): the tanh
    # units of the trained critics sit in tanh's flat regions, and bang-bang actions are never candidates.
    "relu_layer_norm": ("lr1e-3_ls5k with ReLU and LayerNorm (after each hidden linear layer) in the coefficient "
                        "networks", (*FAST, policy_kwargs(activation_fn="nn.ReLU", normalization="'layer_norm'"))),
    "residual_128x1": ("lr1e-3_ls5k with one SimBa residual block of width 128 (inner 512, ReLU, LayerNorm) as the "
                       "coefficient network", (*FAST, policy_kwargs(architecture="'residual'", net_arch="[128]",
                                                                    activation_fn="nn.ReLU"))),
    "bang_off_bang": ("lr1e-3_ls5k, a quarter of the candidates (acting and targets) with every coordinate in "
                      "{-1, 0, 1}", (*FAST, policy_kwargs(sample_distribution="'bang_off_bang'"))),
    "relu_layer_norm_bs256": ("relu_layer_norm with batches of 256 (half its update's cost)",
                              (*FAST, "batch_size:256",
                               policy_kwargs(activation_fn="nn.ReLU", normalization="'layer_norm'"))),
    "relu_layer_norm_bs256_gradient": ("relu_layer_norm_bs256, the action taken refined by gradient ascent",
                                       (*FAST, "batch_size:256",
                                        policy_kwargs(activation_fn="nn.ReLU", normalization="'layer_norm'"),
                                        "action_optimizer:'gradient'")),
    # Issue 39's amendment of 2026-12-24 (ablations_HalfCheetah-v5_100k.md): the candidate's networks on Ant-v5's own
    # per-task choice.
    "relu_layer_norm_multiscale_warmup_fourier": ("multiscale_warmup_fourier with relu_layer_norm's networks",
                                                  (*FAST, policy_kwargs(basis="'fourier'", activation_fn="nn.ReLU",
                                                                        normalization="'layer_norm'",
                                                                        sample_distribution="'multiscale'"),
                                                   "warmup_distribution:'multiscale'")),
    # Issue 40's 5 % check of a basis for large d (the rule in ablations_Walker2d-v5_100k.md): the additive terms
    # only, the interaction order the Humanoid-v5 rule takes (humanoid_cost.md).
    "order1": ("lr1e-3_ls5k, the basis cut to its additive terms (interaction_order=1: 19 features at d = 6, "
               "against 84)", (*FAST, policy_kwargs(interaction_order="1"))),
    "multiscale_warmup_fourier_order1": ("multiscale_warmup_fourier, the basis cut to its additive terms "
                                         "(interaction_order=1: 50 features at d = 8, against 330)",
                                         (*FAST, policy_kwargs(basis="'fourier'", sample_distribution="'multiscale'",
                                                               interaction_order="1"),
                                          "warmup_distribution:'multiscale'")),
    # The Humanoid-v5 amendment of 2026-12-25 (the rule in humanoid_cost.md): order1's tanh units sat beyond |2| on
    # Humanoid-v5's unscaled observations, so its screen tries the networks the other MuJoCo entries ship with.
    "relu_layer_norm_order1": ("relu_layer_norm, the basis cut to its additive terms (interaction_order=1: 52 features "
                               "at d = 17, against 1140)",
                               (*FAST, policy_kwargs(activation_fn="nn.ReLU", normalization="'layer_norm'",
                                                     interaction_order="1"))),
}  # fmt: skip


#: The variant the study chose, by the rules written down before its runs: ``lr1e-3_ls5k`` first (the notes of
#: ``benchmarks/results/ablations_Hopper-v5_100k.md`` and ``ablations_Ant-v5_50k.md``), then ReLU and LayerNorm on top
#: of it, by issue 39's screen and confirmation (the notes of ``ablations_HalfCheetah-v5_100k.md``).
CHOSEN = "relu_layer_norm"
#: The variant each task's entry in the shipped ``hyperparams/qfunctional_td3.yml`` takes: on the study's four tasks the
#: chosen one, or the task's own choice under the per-task rule written on 2026-12-21 (the notes of
#: ``ablations_Hopper-v5_100k.md``: one of ``PER_TASK_CANDIDATES``); on each recheck task (Pendulum-v1,
#: LunarLanderContinuous-v3) the latest choice its recheck found not worse than the paper's settings; on Humanoid-v5 the
#: configuration the rule of ``humanoid_cost.md`` fixed from cost alone. Every other entry there keeps the paper's
#: settings.
CHOSEN_BY_TASK = {
    "Hopper-v5": CHOSEN,
    "Walker2d-v5": CHOSEN,
    "HalfCheetah-v5": CHOSEN,
    # the per-task rule of 2026-12-21 (ablations_Hopper-v5_100k.md), kept by issue 39's amendment of 2026-12-24 04:50
    "Ant-v5": "multiscale_warmup_fourier",
    "Pendulum-v1": CHOSEN,  # its recheck found relu_layer_norm not worse (ablations_Pendulum-v1_20k.md)
    "LunarLanderContinuous-v3": "lr1e-3_ls5k",
    # the rule of humanoid_cost.md (issue 40) fixed order1 before any Humanoid-v5 run; its amendment of 2026-12-25
    # screened this against it on seeds 100-101 (ablations_Humanoid-v5_100k.md)
    "Humanoid-v5": "relu_layer_norm_order1",
}
CHOSEN_TASKS = tuple(CHOSEN_BY_TASK)
#: The variants the per-task rule chooses among.
PER_TASK_CANDIDATES = ("lr1e-3_ls5k", "fourier", "multiscale_warmup_fourier")
#: The variant ``QFunctionalTD3``'s class defaults hold: the latest chosen one that both rechecks found not worse
#: (``relu_layer_norm`` was worse on LunarLanderContinuous-v3, so they keep ``lr1e-3_ls5k``).
CLASS_DEFAULTS = "lr1e-3_ls5k"


def chosen_overrides(variant: str = CHOSEN) -> dict[str, object]:
    """A variant's overrides as the zoo's ``-params`` reads them (``learning_rate:0.001`` -> ``0.001``)."""
    from rl_zoo3.utils import StoreDict

    parser = argparse.ArgumentParser()
    parser.add_argument("-params", nargs="+", action=StoreDict, default={})
    overrides: dict[str, object] = parser.parse_args(["-params", *VARIANTS[variant][1]]).params
    return overrides


def bounds_nothing(variant: str) -> bool:
    """Whether the variant overrides ``policy_kwargs`` without an ``interaction_order`` (``require_whole_basis_default``)."""
    return any(item.startswith("policy_kwargs:") and "interaction_order" not in item for item in VARIANTS[variant][1])


def ablation_variants(params: list[str]) -> list[Variant]:
    """Every variant, on top of the paper's settings and the command line's ``--params``."""
    return [Variant(label, ALGO, (*overrides, *params), hyperparams="paper") for label, (_, overrides) in VARIANTS.items()]


def main(argv: list[str] | None = None) -> Path:
    """Train (or reuse) the requested variants and write the ablation table; returns the markdown report's path."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser, seeds=3, steps=100_000, env="Hopper-v5", hyperparams="paper")
    parser.add_argument(
        "--only", nargs="+", default=None, metavar="LABEL", choices=list(VARIANTS),
        help="train only these variants (the report covers all)",
    )  # fmt: skip
    parser.add_argument("--smoke", action="store_true", help="a toy run in seconds (for the tests)")
    args = parser.parse_args(argv)
    if args.smoke:
        apply_smoke_settings(args)
    if args.hyperparams != "paper":
        parser.error("--hyperparams: the ablations are defined on top of the paper's settings")
    unbounded = [label for label in args.only or VARIANTS if bounds_nothing(label)]
    if unbounded:
        require_whole_basis_default(parser, args.env, f"the policy_kwargs of {unbounded}")
    runs = run_from_args(args, ablation_variants(args.params), only=args.only)
    budget = f"{args.steps // 1000}k" if args.steps % 1000 == 0 else str(args.steps)
    name = f"ablations_{args.env}_{budget}"
    table, _ = write_results(runs, args.env, args.steps, name, args.output_dir, args.bootstrap_reps)
    title = f"Ablations on {args.env} ({ALGO}, seeds {args.first_seed}-{args.first_seed + args.seeds - 1}, {args.steps} steps)"
    lines = [
        *report_header(title, "benchmarks.ablations", argv, args.jobs, runs),
        "",
        settings_line(args).replace("{algo}.yml", f"{ALGO}.yml"),
        "",
        "| variant | what it changes | overrides (zoo `-params`) |",
        "|---|---|---|",
        *(f"| {label} | {text} | `{' '.join(overrides) or '-'}` |" for label, (text, overrides) in VARIANTS.items()),
        "",
        *table,
    ]
    return write_report(args.output_dir / f"{name}.md", lines)


if __name__ == "__main__":
    main()
