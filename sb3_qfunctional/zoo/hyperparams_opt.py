"""
Optuna samplers of the Q-functional algorithms for RL Zoo's ``--optimize`` (same signature as the zoo's own
``rl_zoo3.hyperparams_opt`` samplers: ``(trial, n_actions, n_envs, additional_args) -> hyperparameters``), and the
converters from a stored trial's raw parameters back to hyperparameters (the zoo's ``--trial-id`` / best-trial loading).
"""

from typing import Any

import optuna
from torch import nn

from sb3_qfunctional.common.action_optimizers import ACTION_OPTIMIZERS as OPTIMIZER_CLASSES
from sb3_qfunctional.common.torch_layers import NORMALIZATIONS as NORMALIZATION_LAYERS

# Coefficient-network sizes and activations a trial can pick, by name (as the zoo's samplers do).
NET_ARCHS = {"small": [64, 64], "medium": [256, 256], "big": [400, 300], "deep": [256, 256, 256]}
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}
SAMPLE_COUNTS = [100, 300, 1000, 3000]
# Every normalisation the coefficient networks have, by its own name (and "none"), as for the action optimizers
NORMALIZATIONS: dict[str, str | None] = {"none": None, **{name: name for name in NORMALIZATION_LAYERS}}
# Every action optimizer the package has, by its own name (and "none": the best sample), so a new one is sampled too
ACTION_OPTIMIZERS: dict[str, str | None] = {"none": None, **{name: name for name in sorted(OPTIMIZER_CLASSES)}}


def convert_qfunctional_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Hyperparameters of ``QFunctional`` from a trial's raw parameters (see ``sample_qfunctional_params``)."""
    hyperparams: dict[str, Any] = {
        "learning_rate": sampled_params["learning_rate"],
        "batch_size": 2 ** sampled_params["batch_size_pow"],
        "gamma": 1 - sampled_params["one_minus_gamma"],
        "tau": sampled_params["tau"],
        "exploration_noise": sampled_params["exploration_noise"],
        "n_action_samples": sampled_params["n_action_samples"],
        "n_bootstrap_samples": sampled_params["n_bootstrap_samples"],
        "learning_starts": sampled_params["learning_starts"],
        "target_network": sampled_params["target_network"],
        "policy_kwargs": {
            "basis": sampled_params["basis"],
            "rank": sampled_params["rank"],
            "net_arch": NET_ARCHS[sampled_params["net_arch"]],
            "activation_fn": ACTIVATIONS[sampled_params["activation_fn"]],
            "normalization": NORMALIZATIONS[sampled_params["normalization"]],
        },
    }
    if sampled_params.get("soft"):
        hyperparams["ent_coef"] = sampled_params["ent_coef"]
    else:  # an action optimizer refines a maximum: the hard variant only
        hyperparams["action_optimizer"] = ACTION_OPTIMIZERS[sampled_params["action_optimizer"]]
    return hyperparams


def convert_qfunctional_td3_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Hyperparameters of ``QFunctionalTD3`` from a trial's raw parameters: those of ``QFunctional`` plus ``top_n``."""
    hyperparams = convert_qfunctional_params(sampled_params)
    hyperparams["top_n"] = max(1, int(sampled_params["top_n_fraction"] * hyperparams["n_bootstrap_samples"]))
    return hyperparams


def _suggest_common(trial: optuna.Trial) -> None:
    trial.suggest_float("learning_rate", 1e-5, 3e-3, log=True)
    trial.suggest_int("batch_size_pow", 6, 10)
    trial.suggest_float("one_minus_gamma", 1e-4, 0.05, log=True)
    trial.suggest_float("tau", 1e-3, 0.05, log=True)
    trial.suggest_float("exploration_noise", 0.0, 0.3)
    trial.suggest_categorical("n_action_samples", SAMPLE_COUNTS)
    trial.suggest_categorical("n_bootstrap_samples", SAMPLE_COUNTS)
    trial.suggest_categorical("basis", ["legendre", "polynomial", "fourier"])
    trial.suggest_int("rank", 1, 4)
    trial.suggest_categorical("net_arch", list(NET_ARCHS))
    trial.suggest_categorical("activation_fn", list(ACTIVATIONS))
    trial.suggest_categorical("learning_starts", [1000, 5000, 10_000])
    trial.suggest_categorical("normalization", list(NORMALIZATIONS))
    trial.suggest_categorical("target_network", [True, False])
    if trial.suggest_categorical("soft", [False, True]):
        trial.suggest_float("ent_coef", 1e-3, 1.0, log=True)
    else:
        trial.suggest_categorical("action_optimizer", list(ACTION_OPTIMIZERS))


def sample_qfunctional_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for ``QFunctional``: learning rate, batch size, gamma, tau, exploration noise, number of acting and
    bootstrap samples, warm-up steps, basis, rank, coefficient network, activation and normalisation, whether to keep
    a target network, and either the soft variant with its ``ent_coef`` or an action optimizer.
    ``n_actions``, ``n_envs`` and ``additional_args`` are the zoo's and unused (the basis adapts to the action space).
    """
    del n_actions, n_envs, additional_args
    _suggest_common(trial)
    return convert_qfunctional_params(trial.params)


def sample_qfunctional_td3_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for ``QFunctionalTD3``: everything ``sample_qfunctional_params`` samples, plus ``top_n`` as a fraction of
    the bootstrap samples (the paper picked 1 % from {10, 100, 200} of 1000).
    """
    del n_actions, n_envs, additional_args
    _suggest_common(trial)
    trial.suggest_categorical("top_n_fraction", [0.001, 0.01, 0.05, 0.1])
    return convert_qfunctional_td3_params(trial.params)
