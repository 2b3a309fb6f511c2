"""
The distribution of the sampled candidates (the actions a policy evaluates to act and to bootstrap).

- ``"uniform"`` (the paper's): i.i.d. uniform on ``[-1, 1]^d``.
- ``"multiscale"``: a uniform action scaled by its own factor, drawn uniformly from ``[0, 1]``: ``a = s u``, with
  ``u ~ U([-1, 1]^d)`` and ``s ~ U(0, 1)``. Candidates then come at every magnitude.
- ``"mixed"``: an even mixture of the two: each candidate is uniform with probability 1/2 and multiscale otherwise
  (``s = min(1, 2 v)``, ``v ~ U(0, 1)``). It keeps half of the uniform coverage of the box and half of the calm
  actions.

Why the second: in ``d`` dimensions, a uniform candidate lies within ``r`` of zero in every coordinate with
probability ``r^d``, so none of 1000 uniform candidates is calm in every joint once ``d`` is large (``0.3^8``, about
7e-5, at ``d = 8``: Ant); the smallest one's largest coordinate is about ``1000^(-1/d)``, 0.42 at ``d = 8`` and 0.67
at ``d = 17``. An actor can output a small action; the best of the uniform candidates cannot. Under ``"multiscale"``,
a share ``r + (r - r^d) / (d - 1)`` (at least ``r``, whatever ``d``) of the candidates is within ``r`` of zero in every
coordinate, and half of them still have a scale above 0.5. The cost is at the edges: at ``d = 8``, about 3 % of
multiscale candidates have a coordinate beyond 0.9, against 57 % of uniform ones. ``"mixed"`` sits halfway on both
counts: a share ``(r^d + r + (r - r^d) / (d - 1)) / 2`` is calm, and about 30 % reach beyond 0.9 at ``d = 8``.

The same names serve the algorithms' ``warmup_distribution``: the random actions of the first ``learning_starts``
steps (uniform by default, as in SB3).

Selection is unchanged (the best candidate, the mean of the top ``n``), so the hard algorithms need no correction.
The soft value of Eq. 7 (``log mean exp``) and the entropy of the Boltzmann policy are estimates over *uniform*
samples, so the soft variant (``ent_coef``) takes ``"uniform"`` only.
"""

import torch as th

from sb3_qfunctional.common.validation import check_choice

#: the valid names, the default first
SAMPLE_DISTRIBUTIONS = ("uniform", "multiscale", "mixed")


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
    return actions
