"""
The argument rules of the algorithms and their policy, in one place: ``__init__`` checks them before SB3 builds
anything (its own action-space check is an assert, and the replay buffer would be allocated before the policy could
complain about the basis), and ``load`` checks them again where ``load(path, key=value)`` sets them directly.
"""

import io
import math
import pathlib
import warnings
import zipfile
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.save_util import json_to_data, open_path
from torch import nn

from sb3_qfunctional.common.action_optimizers import make_action_optimizer
from sb3_qfunctional.common.bases import ActionBasis, basis_class, count_features, make_basis, resolve_interaction_order
from sb3_qfunctional.common.candidates import (
    DEFAULT_BANK_MEMORY_MB,
    BankTooLargeError,
    bank_entries_that_fit,
    check_sample_distribution,
    resolve_bank_size,
)
from sb3_qfunctional.common.selection import check_acting_reduction
from sb3_qfunctional.common.torch_layers import ARCHITECTURES, NORMALIZATIONS, EnsembleMLP
from sb3_qfunctional.common.validation import (
    check_bool,
    check_choice,
    check_finite_number,
    check_positive_int,
    user_stacklevel,
)

# --- The algorithm's settings --------------------------------------------------------------------------------

#: Policy keyword arguments that the algorithm sets from its own keywords (policy key -> algorithm keyword).
ALGORITHM_POLICY_KWARGS = {
    "n_action_samples": "n_action_samples",
    "temperature": "ent_coef",
    "target_network": "target_network",
    "action_optimizer": "action_optimizer",
    "action_optimizer_kwargs": "action_optimizer_kwargs",
    "action_constraint": "action_constraint",
}


def check_action_space(action_space: spaces.Space) -> spaces.Box:
    """Return the space if it is a ``Box`` with finite bounds, else raise a ``ValueError`` naming it."""
    if not isinstance(action_space, spaces.Box):
        raise ValueError(
            f"Q-functionals act by sampling a continuous action space: they need a gymnasium.spaces.Box, got {action_space}"
        )
    if action_space.shape == ():
        raise ValueError(
            f"Q-functionals need an action space with at least one dimension, got the 0-d {action_space} (shape (), as "
            "from Box(np.array(-1.0), np.array(1.0)) or shape=(): its actions are scalars); give it one dimension: "
            "Box(-1.0, 1.0, shape=(1,))"
        )
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(
            f"Q-functionals sample actions uniformly within the bounds, which must be finite; got {action_space} "
            f"(low={action_space.low}, high={action_space.high})"
        )
    return action_space


def parse_ent_coef(ent_coef: float | str | None) -> tuple[bool, float] | None:
    """
    Read an ``ent_coef`` argument: ``None`` (hard max / top-n), a fixed temperature ``> 0``, ``"auto"`` (learned,
    starting at 1) or ``"auto_<init>"`` (learned, starting at ``init > 0``).

    :return: ``None``, or whether the temperature is learned and its initial value
    """
    if ent_coef is None:
        return None
    if isinstance(ent_coef, str):
        if ent_coef == "auto":
            return True, 1.0
        prefix, _, init = ent_coef.partition("_")
        try:
            value = float(init) if prefix == "auto" else math.nan
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise ValueError(
                f"ent_coef={ent_coef!r}: use a number > 0, 'auto' or 'auto_<initial value > 0>' (e.g. 'auto_0.1')"
            )
        return True, value
    if isinstance(ent_coef, bool) or not isinstance(ent_coef, int | float) or not (math.isfinite(ent_coef) and ent_coef > 0):
        raise ValueError(f"ent_coef must be None, a number > 0, 'auto' or 'auto_<init>', got {ent_coef!r}")
    return False, float(ent_coef)


def check_target_entropy(target_entropy: float | str) -> None:
    """Raise a ``ValueError`` unless ``target_entropy`` is ``"auto"`` or a finite number."""
    if target_entropy == "auto":
        return
    if isinstance(target_entropy, bool) or not isinstance(target_entropy, int | float) or not math.isfinite(target_entropy):
        raise ValueError(f"target_entropy must be 'auto' or a finite number, got {target_entropy!r}")


def default_target_entropy(action_dim: int, n_action_samples: int) -> float:
    """
    ``target_entropy="auto"``: ``d log 2 - log(k) / 2``, the entropy of a softmax that spreads its mass evenly over
    ``sqrt(k)`` of the ``k`` candidates, halfway (in log scale) between the uniform policy on ``[-1, 1]^d``
    (``d log 2``) and a single candidate (``d log 2 - log k``), the range the candidate-based estimate can reach.
    (SAC's ``-d`` is below that range once ``d log 2 - log k > -d``, e.g. for ``d >= 5`` with ``k = 1000``.)
    """
    return action_dim * math.log(2.0) - 0.5 * math.log(n_action_samples)


def check_policy_kwargs_with_ent_coef(policy_kwargs: dict[str, Any], ent_coef: Any) -> None:
    """
    The soft variant's estimates assume uniform candidates (``common.candidates``), and its Boltzmann policy the
    critics' mean Q (whose entropy it measures).
    """
    sample_distribution = check_sample_distribution(policy_kwargs.get("sample_distribution", "uniform"))
    if sample_distribution != "uniform" and ent_coef is not None:
        raise ValueError(
            f"sample_distribution={sample_distribution!r} with ent_coef={ent_coef!r}: the soft value and the "
            "Boltzmann policy's entropy are estimated over uniform samples; use sample_distribution='uniform' "
            "with ent_coef, or ent_coef=None"
        )
    acting_reduction = check_acting_reduction(policy_kwargs.get("acting_reduction", "mean"))
    if acting_reduction != "mean" and ent_coef is not None:
        raise ValueError(
            f"acting_reduction={acting_reduction!r} with ent_coef={ent_coef!r}: the Boltzmann policy and its "
            "entropy are those of the critics' mean Q; use acting_reduction='mean' with ent_coef, or ent_coef=None"
        )


def check_settings(model: Any) -> None:
    """
    Check an algorithm's own settings, and how they combine, with clear errors, writing back the checked values: in
    ``__init__`` before SB3 builds anything, and again in ``_setup_model``, where ``load(path, key=value)`` has set
    them directly.

    :param model: a ``BaseQFunctional``, with its settings set as attributes
    """
    model.n_bootstrap_samples = check_positive_int("n_bootstrap_samples", model.n_bootstrap_samples)
    model.exploration_noise = check_finite_number("exploration_noise", model.exploration_noise, minimum=0.0)
    parse_ent_coef(model.ent_coef)
    check_target_entropy(model.target_entropy)
    model.target_network = check_bool("target_network", model.target_network)
    model.double_q = check_bool("double_q", model.double_q)
    model.warmup_distribution = check_sample_distribution(model.warmup_distribution, "warmup_distribution")
    if model.double_q and not model.target_network:
        raise ValueError(
            "double_q=True chooses with the online networks and values with the target ones: it needs target_network=True"
        )
    if model.double_q and model.ent_coef is not None:
        raise ValueError(f"double_q=True chooses actions, but with ent_coef={model.ent_coef!r} the target is a soft value")
    model.compile_update = check_bool("compile_update", model.compile_update)
    optimizer = make_action_optimizer(model.action_optimizer, model.action_optimizer_kwargs)
    if optimizer is not None and model.ent_coef is not None:
        raise ValueError(
            f"action_optimizer={model.action_optimizer!r} refines a maximum, but with ent_coef={model.ent_coef!r} the "
            "policy is a Boltzmann draw and the target a soft value: use one or the other"
        )
    check_policy_kwargs_with_ent_coef(getattr(model, "policy_kwargs", None) or {}, model.ent_coef)
    if optimizer is not None and optimizer.refine_targets and model.double_q:
        raise ValueError("double_q=True with refine_targets=True: the refined maximiser is the target networks' own")
    if optimizer is not None and optimizer.refine_targets and optimizer.n_candidates_needed > model.n_bootstrap_samples:
        raise ValueError(
            f"{optimizer} refines the best {optimizer.n_candidates_needed} bootstrap samples, more than "
            f"n_bootstrap_samples={model.n_bootstrap_samples}"
        )


def check_same_target_network(
    path: str | pathlib.Path | io.BufferedIOBase, target_network: Any, custom_objects: dict[str, Any] | None
) -> None:
    """
    ``load(path, target_network=...)`` can only repeat the saved choice: a target network is a second set of saved
    parameters, which a model saved without one lacks (and one saved with one would leave unused).
    """
    target_network = check_bool("target_network", target_network)
    # Only the archive's small "data" entry is read (not the parameters, which SB3's load reads next).
    file = open_path(path, "r", verbose=0, suffix="zip")
    start = file.tell()
    try:
        with zipfile.ZipFile(file) as archive:
            names = archive.namelist()
            data = json_to_data(archive.read("data").decode(), custom_objects) if "data" in names else {}
    except zipfile.BadZipFile:
        return  # not a saved model: SB3's load raises its own error next
    finally:
        if file is path:
            file.seek(start)  # SB3's load reads the same file object next
        else:
            file.close()
    saved = bool(data.get("target_network", True))
    if target_network != saved:
        raise ValueError(
            f"load(..., target_network={target_network!r}): the model was saved with target_network={saved!r}, and "
            "this setting changes the saved parameters (a target network is a second copy of the coefficient "
            "networks). Load it as saved, or train a new model with the other setting."
        )


# --- The policy's settings -----------------------------------------------------------------------------------

DEFAULT_BASIS = "legendre"
DEFAULT_RANK = 3
DEFAULT_SCALE_POWER = 2.0
#: the policies' default ``interaction_order``: the whole basis while it is small (``common.bases.AUTO_MAX_TERMS``)
DEFAULT_INTERACTION_ORDER = "auto"


def basis_interaction_order(basis: Any, action_dim: int, rank: Any, interaction_order: Any) -> int | None:
    """
    The ``interaction_order`` a policy's basis is built with: ``"auto"`` resolved for a named basis
    (``common.bases.resolve_interaction_order``), and ``None`` for an ``ActionBasis`` instance given ``"auto"`` (an
    instance has its own terms; an explicit order with an instance is ``check_basis``'s error).
    """
    if isinstance(basis, ActionBasis):
        return None if isinstance(interaction_order, str) and interaction_order == "auto" else interaction_order
    basis_class(basis)  # (an unknown name is the first error)
    return resolve_interaction_order(action_dim, rank, interaction_order)


def check_basis(
    basis: Any, action_dim: int, rank: Any, scale_power: Any, interaction_order: Any = DEFAULT_INTERACTION_ORDER
) -> tuple[int, str]:
    """
    Check the basis settings without building the basis (at rank 8 in 17 dimensions, a million features, that alone
    takes seconds).

    :return: its number of features, in closed form, and its name as error messages give it
    """
    interaction_order = basis_interaction_order(basis, action_dim, rank, interaction_order)
    if isinstance(basis, ActionBasis):
        for keyword, value in (("scale_power", scale_power), ("interaction_order", interaction_order)):
            if value is not None:
                raise ValueError(f"{keyword} only applies to a basis given by name; pass it to the basis instance instead")
        if basis.action_dim != action_dim:
            raise ValueError(f"The basis was built for action_dim={basis.action_dim} but the action space has {action_dim}")
        return basis.n_features, f"{type(basis).__name__}(rank={basis.rank})"
    n_features = count_features(basis, action_dim, rank, interaction_order)  # (checks the name, rank and order)
    check_finite_number("scale_power", DEFAULT_SCALE_POWER if scale_power is None else scale_power, minimum=0.0)
    order = "" if interaction_order is None else f", interaction_order={interaction_order}"
    return n_features, f"{basis_class(basis).__name__}(rank={rank}{order})"


def build_basis(
    basis: str | ActionBasis,
    action_dim: int,
    rank: int,
    scale_power: float | None,
    interaction_order: int | str | None = DEFAULT_INTERACTION_ORDER,
) -> ActionBasis:
    """
    The basis of a policy, from the policy keyword arguments.

    :param basis: a basis name or an ``ActionBasis`` instance
    :param action_dim: dimension of the action space
    :param rank: maximal total degree (named bases only)
    :param scale_power: coefficient scaling exponent (named bases only; ``None`` means 2)
    :param interaction_order: at most this many action dimensions per term (named bases only; ``None``: all;
        ``"auto"``: ``basis_interaction_order``)
    """
    check_basis(basis, action_dim, rank, scale_power, interaction_order)
    scale_power = DEFAULT_SCALE_POWER if scale_power is None else scale_power
    order = basis_interaction_order(basis, action_dim, rank, interaction_order)
    return make_basis(basis, action_dim, rank, scale_power, order)


def check_policy_kwargs(action_space: spaces.Box, policy_kwargs: dict[str, Any], min_bank_size: int) -> None:
    """
    Validate the basis and bank settings of ``policy_kwargs`` before anything large is allocated or built
    (an algorithm calls this before SB3 builds the replay buffer).

    :param action_space: the (Box) action space
    :param policy_kwargs: keyword arguments for ``QFunctionalPolicy``
    :param min_bank_size: the largest number of candidates the algorithm draws at once
    """
    action_dim = int(np.prod(action_space.shape))
    bank_size_for(
        policy_kwargs.get("basis", DEFAULT_BASIS),
        action_dim,
        policy_kwargs.get("rank", DEFAULT_RANK),
        policy_kwargs.get("scale_power"),
        policy_kwargs.get("use_action_bank", True),
        policy_kwargs.get("bank_size"),
        policy_kwargs.get("bank_memory_mb", DEFAULT_BANK_MEMORY_MB),
        min_bank_size,
        policy_kwargs.get("interaction_order", DEFAULT_INTERACTION_ORDER),
    )
    check_positive_int("n_critics", policy_kwargs.get("n_critics", 1))
    net_arch = check_network(policy_kwargs.get("net_arch"), policy_kwargs.get("activation_fn", nn.Tanh))
    check_normalization(policy_kwargs.get("normalization"), policy_kwargs.get("normalization_kwargs"))
    check_architecture(policy_kwargs.get("architecture", "mlp"), net_arch, policy_kwargs.get("normalization"))
    check_sample_distribution(policy_kwargs.get("sample_distribution", "uniform"))


def bank_size_for(
    basis: Any,
    action_dim: int,
    rank: Any,
    scale_power: Any,
    use_action_bank: Any,
    bank_size: int | None,
    bank_memory_mb: float,
    min_size: int,
    interaction_order: Any = DEFAULT_INTERACTION_ORDER,
) -> int | None:
    """
    The number of actions in the bank (``resolve_bank_size``), or ``None`` with ``use_action_bank=False``; from the
    basis settings (``check_basis``), before the basis is built.
    """
    interaction_order = basis_interaction_order(basis, action_dim, rank, interaction_order)
    n_features, basis_name = check_basis(basis, action_dim, rank, scale_power, interaction_order)
    if not check_bool("use_action_bank", use_action_bank):
        if bank_size is not None:
            raise ValueError(f"bank_size={bank_size} was given with use_action_bank=False: there is no bank to size")
        return None
    try:
        return resolve_bank_size(action_dim, n_features, basis_name, bank_size, bank_memory_mb, min_size)
    except BankTooLargeError as error:
        hint = _bounded_basis_that_fits(basis, action_dim, rank, interaction_order, bank_memory_mb, error.needed)
        if hint is None:
            raise
        raise ValueError(f"{error}; or keep fewer terms: {hint}") from None


def _bounded_basis_that_fits(
    basis: Any, action_dim: int, rank: int, interaction_order: int | None, bank_memory_mb: float, needed: int
) -> str | None:
    """
    For a bank of ``needed`` actions that does not fit its (valid) budget with the basis's features
    (``BankTooLargeError``), the largest ``interaction_order`` below the given one whose bank fits, as a keyword;
    ``None`` for a basis instance, or where no order fits.
    """
    if isinstance(basis, ActionBasis) or bank_entries_that_fit(action_dim, 0, bank_memory_mb) < needed:
        return None
    for order in range(min(rank, action_dim, interaction_order or rank) - 1, 0, -1):
        n_features = count_features(basis, action_dim, rank, order)
        if bank_entries_that_fit(action_dim, n_features, bank_memory_mb) >= needed:
            return f"interaction_order={order} ({n_features} features per action, common.bases) fits"
    return None


def check_network(net_arch: Any, activation_fn: Any) -> list[int]:
    """
    Validate the coefficient network's architecture; returns ``net_arch`` as a list (``[256, 256]`` for ``None``).

    :param net_arch: a list of positive hidden-layer sizes, or SB3's actor-critic form ``dict(pi=[...], qf=[...])``
        as TD3, SAC and CrossQ configurations write it: ``qf`` sizes the coefficient networks, and a ``pi`` is
        ignored with a warning (there is no actor)
    :param activation_fn: an ``nn.Module`` class such as ``nn.Tanh``
    """
    if net_arch is None:
        net_arch = [256, 256]
    if isinstance(net_arch, dict):
        unknown = sorted(set(net_arch) - {"pi", "qf"})
        if unknown or "qf" not in net_arch:
            raise ValueError(
                f"net_arch as a dict must have a 'qf' entry (the coefficient networks) and at most a 'pi' entry, "
                f"got {net_arch!r}"
            )
        if net_arch.get("pi"):
            warnings.warn(
                f"net_arch['pi']={net_arch['pi']} is ignored: a Q-functional has no actor network; "
                f"net_arch['qf']={net_arch['qf']} sizes the coefficient networks",
                UserWarning,
                stacklevel=user_stacklevel(),
            )
        net_arch = net_arch["qf"]
    if not isinstance(net_arch, list | tuple):
        raise ValueError(f"net_arch must be a list of hidden layer sizes (or dict(qf=[...])), got {net_arch!r}")
    layers = [check_positive_int("each net_arch layer size", size) for size in net_arch]
    if not (isinstance(activation_fn, type) and issubclass(activation_fn, nn.Module)):
        raise ValueError(f"activation_fn must be an nn.Module class such as nn.Tanh, got {activation_fn!r}")
    return layers


def check_normalization(normalization: Any, normalization_kwargs: Any) -> None:
    """Raise a ``ValueError`` unless ``normalization`` is ``None`` or one of ``NORMALIZATIONS`` with dict settings."""
    if normalization is not None and normalization not in NORMALIZATIONS:
        raise ValueError(f"Unknown normalization {normalization!r}: use None or one of {list(NORMALIZATIONS)}")
    if normalization_kwargs is not None and not isinstance(normalization_kwargs, dict):
        raise ValueError(f"normalization_kwargs must be a dict or None, got {normalization_kwargs!r}")
    if normalization is None and normalization_kwargs:
        raise ValueError(f"normalization_kwargs={normalization_kwargs} were given without a normalization")
    if normalization is not None:
        try:  # the layer's own constructor is the one list of its settings
            EnsembleMLP(1, 1, 1, [1], nn.Tanh, normalization, normalization_kwargs)
        except TypeError as error:
            raise ValueError(f"normalization_kwargs={normalization_kwargs} for {normalization!r}: {error}") from None
        settings = normalization_kwargs or {}
        # the layers take these as given (a zero eps divides by zero; a momentum above 1 diverges)
        if "eps" in settings:
            check_finite_number("normalization_kwargs['eps']", settings["eps"], minimum=0.0, strictly=True)
        if "momentum" in settings:
            momentum = check_finite_number("normalization_kwargs['momentum']", settings["momentum"], 0.0, strictly=True)
            if momentum > 1:
                raise ValueError(f"normalization_kwargs['momentum'] must be in (0, 1], got {momentum!r}")
        if "warmup_steps" in settings:
            warmup = check_finite_number("normalization_kwargs['warmup_steps']", settings["warmup_steps"], minimum=0.0)
            if not float(warmup).is_integer():
                raise ValueError(f"normalization_kwargs['warmup_steps'] must be a whole number, got {warmup!r}")
        if "affine" in settings:
            check_bool("normalization_kwargs['affine']", settings["affine"])


def check_architecture(architecture: Any, net_arch: list[int], normalization: Any) -> str:
    """
    The coefficient network's architecture, checked with the ``net_arch`` and ``normalization`` it combines with:
    ``"mlp"`` (the paper's) takes any of them; ``"residual"`` (SimBa's blocks) one block per ``net_arch`` entry,
    all of one width, with its own LayerNorms (so no ``normalization``).
    """
    name = check_choice("architecture", architecture, ARCHITECTURES)
    if name == "residual":
        if not net_arch or len(set(net_arch)) != 1:
            raise ValueError(
                f"architecture='residual' takes net_arch as one width per residual block, all equal (for example "
                f"[256, 256]: two blocks of width 256), got net_arch={net_arch}"
            )
        if normalization is not None:
            raise ValueError(
                f"architecture='residual' has its own LayerNorms; normalization={normalization!r} applies to "
                "architecture='mlp' only: leave it None"
            )
    return name
