"""
A precomputed bank of random actions and their basis features (paper, "Sampling Q-functions
Versus Q-functionals": one million precomputed representations). The actions are i.i.d. from the policy's
``sample_distribution`` (``common.action_sampling``: uniform on the box, the paper's, by default).

Drawing ``k`` candidates is then a row gather from the bank instead of evaluating the basis. The bank is
sized by a memory budget: Humanoid at rank 3 has 1140 features, so a million-action bank would take 4.6 GB.
It is derivable (random actions and a deterministic basis), so it is rebuilt when a model is loaded
and never written to the saved zip.
"""

from collections.abc import Callable

import torch as th
from torch import nn

from sb3_qfunctional.common.action_sampling import draw_actions
from sb3_qfunctional.common.bases import ActionBasis
from sb3_qfunctional.common.validation import check_finite_number, check_positive_int

#: The authors' bank size, used when the memory budget allows it.
MAX_BANK_SIZE = 1_000_000
#: Default memory budget of the bank (actions + features, float32), in MiB.
DEFAULT_BANK_MEMORY_MB = 256.0
# Features are computed at most this many actions, and this many feature values, at a time while the bank is built.
_BUILD_CHUNK = 65_536
_BUILD_CHUNK_VALUES = 2**24


def bytes_per_bank_entry(basis: ActionBasis) -> int:
    """Memory of one bank entry: the action and its features, in float32."""
    return 4 * (basis.action_dim + basis.n_features)


def resolve_bank_size(basis: ActionBasis, bank_size: int | None, bank_memory_mb: float, min_size: int) -> int:
    """
    Decide how many actions the bank holds, failing early (before anything is allocated) when the
    request cannot be met.

    :param basis: the action basis whose features the bank stores
    :param bank_size: requested number of actions, or ``None`` for as many as the budget allows,
        up to ``MAX_BANK_SIZE``
    :param bank_memory_mb: memory budget in MiB
    :param min_size: the bank must hold at least this many actions (the largest number of candidates drawn at once)
    :return: the bank size
    """
    bank_memory_mb = check_finite_number("bank_memory_mb", bank_memory_mb, minimum=0.0, strictly=True)
    entry = bytes_per_bank_entry(basis)
    fits = int(bank_memory_mb * 2**20 // entry)
    if bank_size is None:
        size = min(MAX_BANK_SIZE, fits)
    else:
        bank_size = check_positive_int("bank_size (or None)", bank_size)
        if bank_size > fits:
            raise ValueError(
                f"A bank of {bank_size} actions with {basis.n_features} features each needs "
                f"{bank_size * entry / 2**20:.1f} MiB, more than bank_memory_mb={bank_memory_mb}: "
                "lower bank_size or raise bank_memory_mb"
            )
        size = bank_size
    if size < min_size and bank_size is not None:
        raise ValueError(f"bank_size={bank_size} is smaller than the {min_size} samples drawn at once")
    if size < min_size:
        raise ValueError(
            f"The action bank must hold at least {min_size} actions (the number of samples drawn at once), but "
            f"{type(basis).__name__}(rank={basis.rank}) has {basis.n_features} features per action and only "
            f"{fits} fit in bank_memory_mb={bank_memory_mb} MiB: raise bank_memory_mb, lower the rank, or draw fewer samples"
        )
    return size


class ActionBank(nn.Module):
    """
    Random actions in ``[-1, 1]^d`` with their features, held as non-persistent buffers:
    they move with ``.to(device)`` and are left out of ``state_dict()``.

    :param basis: the action basis
    :param size: number of actions (see ``resolve_bank_size``)
    :param sample_distribution: the actions' distribution (``common.action_sampling.SAMPLE_DISTRIBUTIONS``)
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
        Keep only the feasible actions of a state-independent constraint (``common.action_constraints``), so that every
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
