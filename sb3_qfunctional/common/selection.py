"""
Strategies that turn a table of sampled Q-values into actions or state values
(paper, "Extracting Policies and State-Values from Q-Functionals").

Each takes Q-values ``[batch, n_samples]`` for one shared set of sampled candidates and reduces them.
They are small on purpose: a new way to act or to bootstrap is a new function here plus one keyword,
not a new ``train()``.
"""

import torch as th


def combine_critics_min(q_values: th.Tensor) -> th.Tensor:
    """
    Clipped double-Q: the element-wise minimum over the critics (TD3's remedy for overestimation).

    :param q_values: ``[n_critics, batch, n_samples]``
    :return: ``[batch, n_samples]``
    """
    if q_values.shape[0] == 1:
        return q_values[0]
    # amin, not min: min(dim) also computes indices and is ~20x slower on [2, 512, 1000] on CPU.
    return q_values.amin(dim=0)


def greedy_index(q_values: th.Tensor) -> th.Tensor:
    """
    Eq. 6, policy: the index of the best sampled action.

    :param q_values: ``[batch, n_samples]``
    :return: ``[batch]`` (long)
    """
    return q_values.argmax(dim=1)


def max_value(q_values: th.Tensor) -> th.Tensor:
    """
    Eq. 6, state value: the maximum over the sampled actions.

    :param q_values: ``[batch, n_samples]``
    :return: ``[batch]``
    """
    return q_values.amax(dim=1)


def top_n_mean(q_values: th.Tensor, top_n: int) -> th.Tensor:
    """
    Eq. 8: the mean of the ``top_n`` largest sampled values (``top_n = 1`` is the max of Eq. 6).

    :param q_values: ``[batch, n_samples]``
    :param top_n: how many of the best values to average
    :return: ``[batch]``
    """
    if top_n == 1:
        return max_value(q_values)
    return q_values.topk(top_n, dim=1, sorted=False).values.mean(dim=1)
