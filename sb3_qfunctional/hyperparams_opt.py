"""
Optuna samplers of the Q-functional algorithms for RL Zoo's ``--optimize`` (same signature as the zoo's own
``rl_zoo3.hyperparams_opt`` samplers: ``(trial, n_actions, n_envs, additional_args) -> hyperparameters``).
"""

from typing import Any

import optuna
from torch import nn

# Coefficient-network sizes a trial can pick, by name (as the zoo's samplers do).
NET_ARCHS = {"small": [64, 64], "medium": [256, 256], "big": [400, 300], "deep": [256, 256, 256]}


def sample_qfunctional_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for ``QFunctional``: learning rate, batch size, gamma, tau, exploration noise, number of acting and
    bootstrap samples, basis, rank, coefficient network, and whether to use the soft (entropy-regularised) variant.

    :param trial: the Optuna trial
    :param n_actions: action dimension (unused: the basis adapts to it)
    :param n_envs: number of environments (unused)
    :param additional_args: the zoo's extra information (unused)
    :return: keyword arguments for the algorithm
    """
    del n_actions, n_envs, additional_args
    net_arch = trial.suggest_categorical("net_arch", list(NET_ARCHS))
    hyperparams: dict[str, Any] = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 3e-3, log=True),
        "batch_size": 2 ** trial.suggest_int("batch_size_pow", 6, 10),
        "gamma": 1 - trial.suggest_float("one_minus_gamma", 1e-4, 0.05, log=True),
        "tau": trial.suggest_float("tau", 1e-3, 0.05, log=True),
        "exploration_noise": trial.suggest_float("exploration_noise", 0.0, 0.3),
        "n_action_samples": trial.suggest_categorical("n_action_samples", [100, 300, 1000, 3000]),
        "n_bootstrap_samples": trial.suggest_categorical("n_bootstrap_samples", [100, 300, 1000, 3000]),
        "policy_kwargs": {
            "basis": trial.suggest_categorical("basis", ["legendre", "polynomial", "fourier"]),
            "rank": trial.suggest_int("rank", 1, 4),
            "net_arch": NET_ARCHS[net_arch],
            "activation_fn": {"tanh": nn.Tanh, "relu": nn.ReLU}[trial.suggest_categorical("activation_fn", ["tanh", "relu"])],
        },
    }
    if trial.suggest_categorical("soft", [False, True]):
        hyperparams["ent_coef"] = trial.suggest_float("ent_coef", 1e-3, 1.0, log=True)
    return hyperparams


def sample_qfunctional_td3_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for ``QFunctionalTD3``: everything ``sample_qfunctional_params`` samples, plus ``top_n`` as a fraction of
    the bootstrap samples (the paper picked 1 % from {10, 100, 200} of 1000).
    """
    hyperparams = sample_qfunctional_params(trial, n_actions, n_envs, additional_args)
    top_fraction = trial.suggest_categorical("top_n_fraction", [0.001, 0.01, 0.05, 0.1])
    hyperparams["top_n"] = max(1, int(top_fraction * hyperparams["n_bootstrap_samples"]))
    return hyperparams
