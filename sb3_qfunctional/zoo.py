"""
RL Zoo with the Q-functional algorithms: ``python -m sb3_qfunctional.zoo <script> [zoo flags]``, or the console
script ``sb3-qfunctional-zoo``.

``<script>`` is ``train``, ``enjoy``, ``record_video``, ``plots`` (the zoo's ``plot_train``), ``all_plots`` or
``plot_from_file``; every flag is the zoo's own. This module only adds ``qfunctional`` and ``qfunctional_td3`` to the
zoo's algorithm and hyperparameter-sampler tables, and, for ``train`` without ``--conf-file``, points the zoo at this
package's ``hyperparams/{algo}.yml``: the recommended Q-functional settings, and RL Zoo's own tuned settings for the
``td3``, ``ddpg``, ``sac`` and ``crossq`` baselines (on the -v5 MuJoCo ids, which the zoo's files lack). The paper's
exact settings are ``hyperparams/paper/{algo}.yml``: pass one as ``--conf-file`` (``hyperparams_file(algo, "paper")``).
"""

import importlib
import importlib.resources
import runpy
import sys
from collections.abc import Callable
from pathlib import Path

from sb3_qfunctional.qfunctional import QFunctional
from sb3_qfunctional.qfunctional_td3 import QFunctionalTD3

#: The hyperparameter sets, one YAML file per algorithm in each: the top-level ``hyperparams/`` folder of the
#: repository, shipped inside the package as ``sb3_qfunctional/hyperparams/``.
HYPERPARAMS_SETS: dict[str, str] = {
    "default": "recommended Q-functional settings; RL Zoo's tuned settings for the baselines",
    "paper": "the paper's Tables 2 and 3, for the Q-functionals and the baselines",
}


def hyperparams_file(algo: str, hyperparams: str = "default") -> Path:
    """
    This package's YAML file of ``algo`` in one hyperparameter set (it may not exist: the zoo's own lookup applies).

    :param algo: the zoo's algorithm name
    :param hyperparams: a key of ``HYPERPARAMS_SETS``
    """
    if hyperparams not in HYPERPARAMS_SETS:
        raise ValueError(f"Unknown hyperparameter set {hyperparams!r}: use one of {sorted(HYPERPARAMS_SETS)}")
    folder = importlib.resources.files("sb3_qfunctional.hyperparams")
    if hyperparams != "default":
        folder = folder / hyperparams
    return Path(str(folder / f"{algo}.yml"))


def register() -> None:
    """Add the Q-functional algorithms and their Optuna samplers to RL Zoo's tables (idempotent)."""
    from rl_zoo3 import hyperparams_opt, utils

    from sb3_qfunctional import hyperparams_opt as samplers

    utils.ALGOS["qfunctional"] = QFunctional
    utils.ALGOS["qfunctional_td3"] = QFunctionalTD3
    hyperparams_opt.HYPERPARAMS_SAMPLER["qfunctional"] = samplers.sample_qfunctional_params
    hyperparams_opt.HYPERPARAMS_SAMPLER["qfunctional_td3"] = samplers.sample_qfunctional_td3_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["qfunctional"] = samplers.convert_qfunctional_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["qfunctional_td3"] = samplers.convert_qfunctional_td3_params


def with_default_conf_file(argv: list[str]) -> list[str]:
    """
    ``train`` arguments with ``--conf-file`` set to this package's YAML for ``--algo`` when the user gave none
    and the package has one (otherwise the zoo's own lookup applies).
    """
    if any(arg in ("--conf-file", "-conf") or arg.startswith("--conf-file=") for arg in argv):
        return argv
    algo = "ppo"  # the zoo's default
    for index, arg in enumerate(argv):
        if arg == "--algo" and index + 1 < len(argv):
            algo = argv[index + 1]
        elif arg.startswith("--algo="):
            algo = arg.split("=", 1)[1]
    conf_file = hyperparams_file(algo)
    return [*argv, "--conf-file", str(conf_file)] if conf_file.is_file() else argv


def _zoo_function(module: str, name: str) -> Callable[[], None]:
    """One of the zoo's script functions, imported only when it runs (its plots need scipy and seaborn)."""

    def run() -> None:
        getattr(importlib.import_module(module), name)()

    return run


def _run_record_video() -> None:
    # The zoo's record_video is a script without a function: run it as __main__.
    runpy.run_module("rl_zoo3.record_video", run_name="__main__")


SCRIPTS: dict[str, Callable[[], None]] = {
    "train": _zoo_function("rl_zoo3.train", "train"),
    "enjoy": _zoo_function("rl_zoo3.enjoy", "enjoy"),
    "record_video": _run_record_video,
    "plots": _zoo_function("rl_zoo3.plots.plot_train", "plot_train"),
    "plot_train": _zoo_function("rl_zoo3.plots.plot_train", "plot_train"),
    "all_plots": _zoo_function("rl_zoo3.plots.all_plots", "all_plots"),
    "plot_from_file": _zoo_function("rl_zoo3.plots.plot_from_file", "plot_from_file"),
}


def main(argv: list[str] | None = None) -> None:
    """Run one of the zoo's scripts with the Q-functional algorithms available."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in SCRIPTS:
        raise SystemExit(f"usage: python -m sb3_qfunctional.zoo {{{','.join(SCRIPTS)}}} [RL Zoo flags]")
    register()
    script, arguments = argv[0], argv[1:]
    if script == "train":
        arguments = with_default_conf_file(arguments)
    # The zoo's scripts parse sys.argv themselves.
    saved_argv = sys.argv
    sys.argv = [f"sb3_qfunctional.zoo {script}", *arguments]
    try:
        SCRIPTS[script]()
    finally:
        sys.argv = saved_argv


if __name__ == "__main__":
    main()
