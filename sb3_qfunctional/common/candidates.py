"""
The candidates a policy evaluates, to act and to bootstrap: their distribution, the precomputed action bank, and the
fixed set of ``predict(deterministic=True)``.

**Distributions**:

- ``"uniform"`` (the paper's): i.i.d. uniform on ``[-1, 1]^d``.
- ``"multiscale"``: a uniform action scaled by its own factor, drawn uniformly from ``[0, 1]``: ``a = s u``, with
  ``u ~ U([-1, 1]^d)`` and ``s ~ U(0, 1)``. Candidates then come at every magnitude.
- ``"mixed"``: an even mixture of the two: each candidate is uniform with probability 1/2 and multiscale otherwise
  (``s = min(1, 2 v)``, ``v ~ U(0, 1)``). It keeps half of the uniform coverage of the box and half of the calm
  actions.
- ``"bang_off_bang"``: uniform, except that a share ``BANG_OFF_BANG_SHARE`` (1/4) of the candidates have every
  coordinate drawn from ``{-1, 0, 1}`` (the box's vertices, the centre, and the points between: ``3^d`` of them,
  sampled where that is large).

Why the second: in ``d`` dimensions, a uniform candidate lies within ``r`` of zero in every coordinate with
probability ``r^d``, so none of 1000 uniform candidates is calm in every joint once ``d`` is large (``0.3^8``, about
7e-5, at ``d = 8``: Ant); the smallest one's largest coordinate is about ``1000^(-1/d)``, 0.42 at ``d = 8`` and 0.67
at ``d = 17``. An actor can output a small action; the best of the uniform candidates cannot. Under ``"multiscale"``,
a share ``r + (r - r^d) / (d - 1)`` (at least ``r``, whatever ``d``) of the candidates is within ``r`` of zero in every
coordinate, and half of them still have a scale above 0.5. The cost is at the edges: at ``d = 8``, about 3 % of
multiscale candidates have a coordinate beyond 0.9, against 57 % of uniform ones. ``"mixed"`` sits halfway on both
counts: a share ``(r^d + r + (r - r^d) / (d - 1)) / 2`` is calm, and about 30 % reach beyond 0.9 at ``d = 8``.

Why the fourth: the chance that a uniform candidate has every ``|a_i| > 0.9`` is ``0.1^d`` (1e-6 at ``d = 6``), so
bang-bang actions are almost never candidates, to act or in the targets. Yet they suffice for locomotion (DecQN,
Seyde et al., ICLR 2023, controls each joint with 2-3 values; Seyde et al., NeurIPS 2021, find trained Gaussian
policies largely bang-bang). Under ``"bang_off_bang"``, a quarter of every draw has every coordinate in {-1, 0, 1}
(of those, a share ``(2/3)^d`` are bang-bang vertices; the rest mix in zeros), and the rest keeps the uniform
coverage of the box.

The same names serve the algorithms' ``warmup_distribution``: the random actions of the first ``learning_starts``
steps (uniform by default, as in SB3).

Selection is unchanged (the best candidate, the mean of the top ``n``), so the hard algorithms need no correction.
The soft value of Eq. 7 (``log mean exp``) and the entropy of the Boltzmann policy are estimates over *uniform*
samples, so the soft variant (``ent_coef``) takes ``"uniform"`` only.

**The action bank** (paper, "Sampling Q-functions Versus Q-functionals": one million precomputed representations):
i.i.d. actions from the policy's ``sample_distribution`` and their basis features. Drawing ``k`` candidates is then
a row gather from the bank instead of evaluating the basis. The bank is sized by a memory budget: Humanoid at rank 3
has 1140 features, so a million-action bank would take 4.6 GB. It is derivable (random actions and a deterministic
basis), so it is rebuilt when a model is loaded and never written to the saved zip.

**The fixed deterministic set** is saved with the policy (its actions, not their features). Where it was drawn from
(a bank restricted by a state-independent constraint or not, and which distribution) is kept out of the state dict,
as ``CandidateSource``: the algorithm saves it with its data, and a model loaded under another constraint or
distribution redraws the set (``FixedCandidates``).
"""

from collections.abc import Callable
from typing import Any

import torch as th
from torch import nn

from sb3_qfunctional.common.bases import ActionBasis
from sb3_qfunctional.common.validation import check_choice, check_finite_number, check_positive_int

#: the valid names, the default first
SAMPLE_DISTRIBUTIONS = ("uniform", "multiscale", "mixed", "bang_off_bang")  # (0.1.0 saved an index: append only)
#: the share of ``"bang_off_bang"`` candidates drawn from ``{-1, 0, 1}^d``
BANG_OFF_BANG_SHARE = 0.25


def check_sample_distribution(sample_distribution: object, keyword: str = "sample_distribution") -> str:
    """The name, checked: a clear ``ValueError`` (naming ``keyword``) listing the valid ones otherwise."""
    return check_choice(keyword, sample_distribution, SAMPLE_DISTRIBUTIONS)


def draw_actions(
    sample_distribution: str, n_samples: int, action_dim: int, device: th.device, generator: th.Generator | None = None
) -> th.Tensor:
    """
    ``n_samples`` i.i.d. candidates in ``[-1, 1]^action_dim`` from the named distribution.

    :param sample_distribution: one of ``SAMPLE_DISTRIBUTIONS``
    :param n_samples: how many
    :param action_dim: the action dimension
    :param device: where
    :param generator: torch's generator to draw from (default: the global one)
    :return: ``[n_samples, action_dim]``
    """
    actions = th.rand(n_samples, action_dim, device=device, generator=generator) * 2 - 1
    name = check_sample_distribution(sample_distribution)
    if name == "multiscale":
        actions *= th.rand(n_samples, 1, device=device, generator=generator)
    elif name == "mixed":  # scale 1 (uniform) with probability 1/2, else U(0, 1) (multiscale)
        actions *= (th.rand(n_samples, 1, device=device, generator=generator) * 2).clamp(max=1)
    elif name == "bang_off_bang":
        levels = th.randint(0, 3, (n_samples, action_dim), device=device, generator=generator).to(actions.dtype) - 1
        chosen = th.rand(n_samples, 1, device=device, generator=generator) < BANG_OFF_BANG_SHARE
        actions = th.where(chosen, levels, actions)
    return actions


#: The authors' bank size, used when the memory budget allows it.
MAX_BANK_SIZE = 1_000_000
#: Default memory budget of the bank (actions + features, float32), in MiB.
DEFAULT_BANK_MEMORY_MB = 256.0
# Features are computed at most this many actions, and this many feature values, at a time while the bank is built.
_BUILD_CHUNK = 65_536
_BUILD_CHUNK_VALUES = 2**24


def bytes_per_bank_entry(action_dim: int, n_features: int) -> int:
    """Memory of one bank entry: the action and its features, in float32."""
    return 4 * (action_dim + n_features)


def bank_entries_that_fit(action_dim: int, n_features: int, bank_memory_mb: float) -> int:
    """How many bank entries (an action and its ``n_features`` features) fit in ``bank_memory_mb`` MiB."""
    return int(bank_memory_mb * 2**20 // bytes_per_bank_entry(action_dim, n_features))


class BankTooLargeError(ValueError):
    """
    The bank cannot hold ``needed`` actions (a valid request: at least the samples drawn at once) with the basis's
    features within its memory budget: a smaller basis could fix it.
    """

    def __init__(self, message: str, needed: int):
        super().__init__(message)
        self.needed = needed


def resolve_bank_size(
    action_dim: int, n_features: int, basis_name: str, bank_size: int | None, bank_memory_mb: float, min_size: int
) -> int:
    """
    Decide how many actions the bank holds, failing early (before the basis or anything else is built) when the
    request cannot be met.

    :param action_dim: the dimension of the actions
    :param n_features: the number of basis features per action (``bases.count_features``: in closed form)
    :param basis_name: the basis, as the error message names it (e.g. ``"LegendreBasis(rank=3)"``)
    :param bank_size: requested number of actions, or ``None`` for as many as the budget allows,
        up to ``MAX_BANK_SIZE``
    :param bank_memory_mb: memory budget in MiB
    :param min_size: the bank must hold at least this many actions (the largest number of candidates drawn at once)
    :return: the bank size
    :raises BankTooLargeError: where the basis's features keep a valid request from fitting the budget (a
        ``ValueError`` for every other bad request)
    """
    bank_memory_mb = check_finite_number("bank_memory_mb", bank_memory_mb, minimum=0.0, strictly=True)
    entry = bytes_per_bank_entry(action_dim, n_features)
    fits = bank_entries_that_fit(action_dim, n_features, bank_memory_mb)
    if bank_size is None:
        size = min(MAX_BANK_SIZE, fits)
    else:
        bank_size = check_positive_int("bank_size (or None)", bank_size)
        if bank_size > fits:
            message = (
                f"A bank of {bank_size} actions with {n_features} features each needs "
                f"{bank_size * entry / 2**20:.1f} MiB, more than bank_memory_mb={bank_memory_mb}: "
                "lower bank_size or raise bank_memory_mb"
            )
            # a bank_size below the samples drawn at once is wrong whatever the basis: no smaller basis fixes it
            raise BankTooLargeError(message, bank_size) if bank_size >= min_size else ValueError(message)
        size = bank_size
    if size < min_size and bank_size is not None:
        raise ValueError(f"bank_size={bank_size} is smaller than the {min_size} samples drawn at once")
    if size < min_size:
        raise BankTooLargeError(
            f"The action bank must hold at least {min_size} actions (the number of samples drawn at once), but "
            f"{basis_name} has {n_features} features per action and only "
            f"{fits} fit in bank_memory_mb={bank_memory_mb} MiB: raise bank_memory_mb, lower the rank, or draw fewer samples",
            min_size,
        )
    return size


class ActionBank(nn.Module):
    """
    Random actions in ``[-1, 1]^d`` with their features, held as non-persistent buffers:
    they move with ``.to(device)`` and are left out of ``state_dict()``.

    :param basis: the action basis
    :param size: number of actions (see ``resolve_bank_size``)
    :param sample_distribution: the actions' distribution (``SAMPLE_DISTRIBUTIONS``)
    """

    actions: th.Tensor
    features: th.Tensor

    def __init__(self, basis: ActionBasis, size: int, sample_distribution: str = "uniform"):
        super().__init__()
        self.size = size
        self.sample_distribution = sample_distribution
        device = basis.scale.device
        actions = draw_actions(sample_distribution, size, basis.action_dim, device)  # [size, d]
        features = th.empty(size, basis.n_features, device=device)  # [size, F]
        chunk = max(1, min(_BUILD_CHUNK, _BUILD_CHUNK_VALUES // basis.n_features))  # Humanoid: 14,716 actions
        with th.no_grad():
            for start in range(0, size, chunk):
                features[start : start + chunk] = basis(actions[start : start + chunk])
        self.register_buffer("actions", actions, persistent=False)
        self.register_buffer("features", features, persistent=False)

    def sample(self, n_samples: int) -> tuple[th.Tensor, th.Tensor]:
        """
        Draw ``n_samples`` candidates: a contiguous block of the bank at a random offset (torch's global
        generator, seeded by SB3's ``set_random_seed``).

        The bank's entries are i.i.d., so any block of ``n_samples`` entries is ``n_samples`` i.i.d.
        draws, and a block is a view: no copy. Gathering the same number of random rows from a
        ~100 MB bank is bound by memory latency instead (measured on a 2-core CPU: 0.13 ms for 1000 rows of a
        1M-action Hopper bank, against 0.007 ms for a block), a noticeable share of an acting step.
        When more samples are asked for than the bank holds, rows are drawn with replacement.

        :param n_samples: number of candidates
        :return: actions ``[n_samples, d]`` and their features ``[n_samples, F]``
        """
        if n_samples > self.size:
            indices = th.randint(self.size, (n_samples,), device=self.features.device)
            return self.actions[indices], self.features[indices]
        start = int(th.randint(self.size - n_samples + 1, (1,)).item())
        return self.actions[start : start + n_samples], self.features[start : start + n_samples]

    def restrict(self, feasible: Callable[[th.Tensor], th.Tensor]) -> float:
        """
        Keep only the feasible actions of a state-independent constraint (``common.constraints``), so that every
        later draw is feasible. The kept actions are still i.i.d., from the distribution restricted to the feasible set.

        :param feasible: actions ``[n, d]`` -> bool ``[n]`` (called on chunks of the bank)
        :return: the fraction of the bank that was feasible
        """
        size = self.size
        with th.no_grad():
            keep = th.cat([feasible(self.actions[start : start + _BUILD_CHUNK]) for start in range(0, size, _BUILD_CHUNK)])
        self.actions, self.features = self.actions[keep], self.features[keep]
        self.size = int(self.actions.shape[0])
        return self.size / size

    def extra_repr(self) -> str:
        return f"size={self.size}, sample_distribution={self.sample_distribution!r}"


# --- The fixed candidates of predict(deterministic=True) ---------------------------------------------------


def candidate_source(restricted_bank: bool, sample_distribution: str) -> dict[str, Any]:
    """
    Where a fixed candidate set is drawn from: a bank restricted by a state-independent constraint (or the whole box),
    and the distribution. A plain dict, which SB3 saves in the model's JSON data (not in the state dict).
    """
    return {"restricted_bank": bool(restricted_bank), "sample_distribution": sample_distribution}


#: the state-dict entries in which version 0.1.0 saved the source (read once on load, then dropped)
LEGACY_SOURCE_KEYS = ("deterministic_candidates_restricted", "deterministic_candidates_distribution")


def pop_legacy_source(state_dict: dict[str, Any], prefix: str) -> dict[str, Any] | None:
    """The source of a state dict saved by version 0.1.0, whose two entries are removed; ``None`` for a newer one."""
    restricted = state_dict.pop(prefix + LEGACY_SOURCE_KEYS[0], None)
    distribution = state_dict.pop(prefix + LEGACY_SOURCE_KEYS[1], None)
    if restricted is None or distribution is None:
        return None
    return candidate_source(bool(restricted), SAMPLE_DISTRIBUTIONS[int(distribution)])


class FixedCandidates:
    """
    The candidates of a ``QFunctionalPolicy`` (a mixin of it): fresh draws, and the fixed set of
    ``predict(deterministic=True)`` through saving and loading. The policy registers the two state-dict hooks.
    """

    bank: ActionBank | None
    basis: ActionBasis
    sample_distribution: str
    action_dim: int
    n_action_samples: int
    bank_feasible_fraction: float | None
    constraint: Any
    deterministic_candidates: th.Tensor
    deterministic_features: th.Tensor
    saved_candidates_source: dict[str, Any] | None
    _check_n_action_samples: Callable[[int], int]

    def _draw_candidates(self, n_samples: int, generator: th.Generator | None = None) -> th.Tensor:
        return draw_actions(self.sample_distribution, n_samples, self.action_dim, self.basis.scale.device, generator)

    def sample_candidates(self, n_samples: int) -> tuple[th.Tensor, th.Tensor]:
        """
        Draw a shared candidate set from ``sample_distribution``: from the precomputed bank, or, with
        ``use_action_bank=False``, freshly drawn and passed through the basis.

        :return: actions ``[n_samples, d]`` in ``[-1, 1]`` and their features ``[n_samples, F]``
        """
        if self.bank is None:
            actions = self._draw_candidates(n_samples)
            return actions, self.basis(actions)
        return self.bank.sample(n_samples)

    def set_n_action_samples(self, n_action_samples: int) -> None:
        """
        Change how many candidates are evaluated to act, redrawing the fixed deterministic candidate set
        (e.g. to sweep the number of samples at evaluation time, paper Figure 6).
        """
        self.n_action_samples = self._check_n_action_samples(n_action_samples)
        self._redraw_deterministic_candidates()

    @property
    def _restricted_bank(self) -> bool:
        """Whether the action bank holds only the feasible actions of a state-independent constraint."""
        return self.bank is not None and self.bank_feasible_fraction is not None

    @property
    def candidates_source(self) -> dict[str, Any]:
        """Where this policy draws its fixed candidates from (``candidates.candidate_source``)."""
        return candidate_source(self._restricted_bank, self.sample_distribution)

    def _draw_deterministic_candidates(self, n_samples: int) -> th.Tensor:
        """The fixed candidates of ``predict(deterministic=True)``: from the restricted bank under a constraint."""
        if self._restricted_bank:
            assert self.bank is not None
            return self.bank.sample(n_samples)[0].clone()
        return self._draw_candidates(n_samples)

    def _redraw_deterministic_candidates(self) -> None:
        """Draw a new fixed candidate set of ``n_action_samples`` (and its features), from the bank as it is now."""
        self.deterministic_candidates = self._draw_deterministic_candidates(self.n_action_samples)
        self._refresh_deterministic_features()

    @staticmethod
    def _before_load_state_dict(module: nn.Module, state_dict: dict[str, Any], prefix: str, *_args: Any) -> None:
        assert isinstance(module, FixedCandidates)
        # Version 0.1.0 saved the candidates' source as two tensors: read, then dropped
        legacy = pop_legacy_source(state_dict, prefix)
        if legacy is not None and module.saved_candidates_source is None:
            module.saved_candidates_source = legacy
        # The saved candidate set decides n_action_samples (it may have been changed with set_n_action_samples).
        saved = state_dict.get(prefix + "deterministic_candidates")
        if saved is not None and saved.shape != module.deterministic_candidates.shape:
            module.n_action_samples = check_positive_int("n_action_samples", saved.shape[0])
            module.deterministic_candidates = module.deterministic_candidates.new_empty(saved.shape)

    @staticmethod
    def _after_load_state_dict(module: nn.Module, _incompatible_keys: Any) -> None:
        assert isinstance(module, FixedCandidates)
        saved = module.saved_candidates_source or module.candidates_source
        module.saved_candidates_source = None
        if module._restricted_bank and module.constraint is not None:
            # Saved without this constraint (e.g. load(path, action_constraint=...)): the fixed candidates are not
            # masked, so they are redrawn from the restricted bank when any is infeasible.
            stale = not bool(module.constraint.filter(module.deterministic_candidates).all())
        else:
            # Drawn from a restricted bank, loaded without that constraint: they cover the old feasible set only
            stale = bool(saved["restricted_bank"])
        # Drawn from another distribution (a model loaded with another sample_distribution): redrawn from this one
        if stale or saved["sample_distribution"] != module.sample_distribution:
            module._redraw_deterministic_candidates()  # (with their features)
        else:
            module._refresh_deterministic_features()

    def _refresh_deterministic_features(self) -> None:
        with th.no_grad():
            self.deterministic_features = self.basis(self.deterministic_candidates)
