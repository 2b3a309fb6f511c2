"""
The layers of the coefficient networks: ``n_members`` independent MLPs (one per critic) evaluated as one batched
product, with optional normalisation of their hidden layers (the critic tricks of CrossQ and DroQ), or SimBa's
residual networks (``EnsembleResidualMLP``, ``architecture="residual"``); ``make_coefficient_mlp`` builds either.

Shapes: every layer maps ``[n_members, B, in]`` to ``[n_members, B, out]``; the members never share parameters
or normalisation statistics.
"""

import itertools
import math
from typing import Any, cast

import torch as th
from sb3_contrib.common.torch_layers import BatchRenorm1d
from torch import nn
from torch.nn import functional as F

#: ``policy_kwargs["normalization"]`` choices (``None`` means no normalisation, as in the paper).
NORMALIZATIONS = ("layer_norm", "batch_renorm")


class EnsembleLinear(nn.Module):
    """
    ``n_members`` independent linear layers evaluated as one batched matrix product.

    Weights are ``[n_members, in_features, out_features]`` and each member is initialised like ``nn.Linear``.
    Measured on a 2-core CPU (2 threads), forward + backward of two tanh MLPs 11 -> 256 -> 256 -> 20 at batch 512
    took 2.4 ms this way against 3.5 ms as two separate ``nn.Sequential``.

    :param n_members: number of independent layers (critics)
    :param in_features: input size
    :param out_features: output size
    """

    def __init__(self, n_members: int, in_features: int, out_features: int):
        super().__init__()
        self.n_members = n_members
        self.in_features = in_features
        self.out_features = out_features
        bound = 1.0 / math.sqrt(in_features) if in_features > 0 else 0.0
        # nn.Linear's default init (kaiming_uniform with a=sqrt(5)) is U(-1/sqrt(in), 1/sqrt(in)) for weight and bias
        self.weight = nn.Parameter(th.empty(n_members, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(th.empty(n_members, 1, out_features).uniform_(-bound, bound))

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """
        :param inputs: ``[n_members, B, in_features]``
        :return: ``[n_members, B, out_features]``
        """
        return th.baddbmm(self.bias, inputs, self.weight)

    def member_forward(self, inputs: th.Tensor, member: int) -> th.Tensor:
        """
        One member only.

        :param inputs: ``[B, in_features]``
        :return: ``[B, out_features]``
        """
        return th.addmm(self.bias[member, 0], inputs, self.weight[member])

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, in_features={self.in_features}, out_features={self.out_features}"


class _SigmoidTanh(th.autograd.Function):
    """``tanh(x) = 2 sigmoid(2x) - 1``, with tanh's own backward, ``grad * (1 - y^2)``."""

    @staticmethod
    def forward(ctx: Any, inputs: th.Tensor) -> th.Tensor:
        outputs = th.sigmoid(inputs * 2).mul_(2).sub_(1)
        ctx.save_for_backward(outputs)
        return outputs

    @staticmethod
    def backward(ctx: Any, grad_output: th.Tensor) -> th.Tensor:
        (outputs,) = ctx.saved_tensors
        return th.ops.aten.tanh_backward(grad_output, outputs)


class CPUTanh(nn.Module):
    """
    ``nn.Tanh`` (the paper's activation), computed on the CPU as ``2 sigmoid(2x) - 1``: the same function, within 2e-7
    of ``torch.tanh`` in float32, because torch's CPU tanh kernel is several times slower than its sigmoid on some
    processors (measured on a 2-core AMD EPYC, AVX2 build, one thread: 1.04 ms against 0.27 ms for ``[2, 512, 256]``;
    tanh was 19 % of a QFunctionalTD3 update there). On other devices, and for inputs of fewer than ``MIN_ELEMENTS``
    (acting on a few observations, where the extra autograd function's overhead would cost more), ``torch.tanh``.
    """

    MIN_ELEMENTS = 16_384

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        if inputs.device.type != "cpu" or inputs.numel() < self.MIN_ELEMENTS:
            return th.tanh(inputs)
        return _SigmoidTanh.apply(inputs)


def make_activation(activation_fn: type[nn.Module]) -> nn.Module:
    """An instance of the activation, ``CPUTanh`` for ``nn.Tanh`` (the same function, faster on the CPU)."""
    return CPUTanh() if activation_fn is nn.Tanh else activation_fn()


class EnsembleLayerNorm(nn.Module):
    """
    Layer normalisation over the features of each member, with a learned scale and shift per member.

    :param n_members: number of members
    :param n_features: size of the normalised (last) dimension
    :param eps: added to the variance for numerical stability
    """

    def __init__(self, n_members: int, n_features: int, eps: float = 1e-5):
        super().__init__()
        self.n_features = n_features
        self.eps = eps
        self.weight = nn.Parameter(th.ones(n_members, 1, n_features))
        self.bias = nn.Parameter(th.zeros(n_members, 1, n_features))

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """``[n_members, B, n_features]`` -> the same shape"""
        return th.addcmul(self.bias, F.layer_norm(inputs, (self.n_features,), eps=self.eps), self.weight)


class EnsembleBatchRenorm(nn.Module):
    """
    sb3-contrib's ``BatchRenorm1d`` (the layer of CrossQ) for ``n_members`` members: their features are laid side by
    side, ``[B, n_members * n_features]``, so that each (member, feature) has its own batch statistics, running
    statistics and affine parameters, exactly as one ``BatchRenorm1d`` per member would.

    In training mode it normalises with the statistics of the batch (and, after ``warmup_steps``, renormalises towards
    the running ones); in evaluation mode (``predict``, and a target network) with the running statistics.

    :param n_members: number of members
    :param n_features: features per member
    :param kwargs: ``BatchRenorm1d``'s settings: ``momentum`` (0.01), ``eps`` (0.001), ``warmup_steps`` (100,000)
    """

    def __init__(self, n_members: int, n_features: int, **kwargs: Any):
        super().__init__()
        self.n_members = n_members
        self.n_features = n_features
        self.batch_renorm = BatchRenorm1d(n_members * n_features, **kwargs)

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """``[n_members, B, n_features]`` -> the same shape"""
        batch_size = inputs.shape[1]
        side_by_side = inputs.transpose(0, 1).reshape(batch_size, self.n_members * self.n_features)
        normalised = self.batch_renorm(side_by_side)
        return normalised.view(batch_size, self.n_members, self.n_features).transpose(0, 1)


def make_normalization(normalization: str, n_members: int, n_features: int, kwargs: dict[str, Any]) -> nn.Module:
    """One normalisation layer of the kind named (see ``NORMALIZATIONS``), with ``kwargs`` passed to it."""
    layers: dict[str, type[nn.Module]] = {"layer_norm": EnsembleLayerNorm, "batch_renorm": EnsembleBatchRenorm}
    layer_class = layers[normalization]
    return layer_class(n_members, n_features, **kwargs)


class EnsembleMLP(nn.Module):
    """
    ``n_members`` independent MLPs of the same shape (like SB3's ``create_mlp``), evaluated together.

    Where the normalisation goes follows the method each comes from:

    - ``"layer_norm"`` (as in DroQ and most LayerNorm critics): after each hidden linear layer, before its activation;
    - ``"batch_renorm"`` (as in CrossQ's critic): before every linear layer, i.e. on the network's input and on the
      output of each hidden layer.

    :param n_members: number of MLPs
    :param input_dim: input size
    :param output_dim: output size
    :param net_arch: hidden layer sizes
    :param activation_fn: activation after each hidden layer
    :param normalization: ``None``, ``"layer_norm"`` or ``"batch_renorm"``
    :param normalization_kwargs: settings of the normalisation layers (``EnsembleLayerNorm``: ``eps``;
        ``EnsembleBatchRenorm``: ``momentum``, ``eps``, ``warmup_steps``)
    """

    def __init__(
        self,
        n_members: int,
        input_dim: int,
        output_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
        normalization: str | None = None,
        normalization_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__()
        sizes = [input_dim, *net_arch, output_dim]
        self.layers = nn.ModuleList([EnsembleLinear(n_members, a, b) for a, b in itertools.pairwise(sizes)])
        self.activations = nn.ModuleList([make_activation(activation_fn) for _ in net_arch])
        kwargs = normalization_kwargs or {}
        # Applied to the input of layer i (batch renorm) or to the output of hidden layer i (layer norm); identity else.
        normalized_sizes = sizes[:-1] if normalization == "batch_renorm" else net_arch
        self.normalizations = nn.ModuleList(
            [nn.Identity() if normalization is None else make_normalization(normalization, n_members, size, kwargs)
             for size in normalized_sizes]
        )  # fmt: skip
        self.normalize_inputs = normalization == "batch_renorm"
        self.normalized = normalization is not None
        self.n_members = n_members

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """``[n_members, B, input_dim]`` -> ``[n_members, B, output_dim]``"""
        layers = list(self.layers)
        hidden = inputs
        for index, (layer, activation) in enumerate(zip(layers, self.activations, strict=False)):
            if self.normalize_inputs:
                hidden = activation(layer(self.normalizations[index](hidden)))
            else:
                hidden = activation(self.normalizations[index](layer(hidden)))
        if self.normalize_inputs:
            hidden = self.normalizations[-1](hidden)
        return layers[-1](hidden)

    def member_forward(self, inputs: th.Tensor, member: int) -> th.Tensor:
        """
        ``[B, input_dim]`` -> ``[B, output_dim]`` for one member. With normalisation layers, which hold the statistics
        of all members side by side, this evaluates all members and keeps one.
        """
        if self.normalized:
            return self.forward(inputs.unsqueeze(0).expand(self.n_members, *inputs.shape))[member]
        layers = cast(list[EnsembleLinear], list(self.layers))
        hidden = inputs
        for layer, activation in zip(layers, self.activations, strict=False):
            hidden = activation(layer.member_forward(hidden, member))
        return layers[-1].member_forward(hidden, member)


#: ``policy_kwargs["architecture"]`` choices, the default first.
ARCHITECTURES = ("mlp", "residual")
#: The hidden width of a residual block's inner layer, as a multiple of the block's width (SimBa's 4).
RESIDUAL_EXPANSION = 4


class EnsembleResidualMLP(nn.Module):
    """
    ``n_members`` independent residual networks of the same shape, evaluated together: SimBa's network (Lee et al.,
    ICLR 2025, "SimBa: Simplicity Bias for Scaling Up Parameters in Deep Reinforcement Learning"), as BRO's and
    SimbaV2's critics build on it.

    ``inputs -> Linear(width) -> n_blocks x [h + Linear(width)(act(Linear(4 width)(LayerNorm(h))))] -> LayerNorm ->
    Linear(output_dim)``. The skip connections keep a gradient path through every block, and the pre-activation
    LayerNorm keeps the hidden units out of an activation's flat regions.

    :param n_members: number of networks
    :param input_dim: input size
    :param output_dim: output size
    :param width: the blocks' width
    :param n_blocks: number of residual blocks (0: a linear embedding, LayerNorm and the output layer)
    :param activation_fn: activation inside each block (SimBa's is ``nn.ReLU``)
    """

    def __init__(
        self, n_members: int, input_dim: int, output_dim: int, width: int, n_blocks: int, activation_fn: type[nn.Module]
    ):
        super().__init__()
        self.n_members = n_members
        self.embedding = EnsembleLinear(n_members, input_dim, width)
        self.block_norms = nn.ModuleList([EnsembleLayerNorm(n_members, width) for _ in range(n_blocks)])
        inner = RESIDUAL_EXPANSION * width
        self.block_inputs = nn.ModuleList([EnsembleLinear(n_members, width, inner) for _ in range(n_blocks)])
        self.block_activations = nn.ModuleList([make_activation(activation_fn) for _ in range(n_blocks)])
        self.block_outputs = nn.ModuleList([EnsembleLinear(n_members, inner, width) for _ in range(n_blocks)])
        self.output_norm = EnsembleLayerNorm(n_members, width)
        self.output = EnsembleLinear(n_members, width, output_dim)

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """``[n_members, B, input_dim]`` -> ``[n_members, B, output_dim]``"""
        hidden = self.embedding(inputs)
        blocks = zip(self.block_norms, self.block_inputs, self.block_activations, self.block_outputs, strict=True)
        for norm, expand, activation, contract in blocks:
            hidden = hidden + contract(activation(expand(norm(hidden))))
        return self.output(self.output_norm(hidden))

    def member_forward(self, inputs: th.Tensor, member: int) -> th.Tensor:
        """``[B, input_dim]`` -> ``[B, output_dim]`` for one member (all members evaluated, one kept)."""
        return self.forward(inputs.unsqueeze(0).expand(self.n_members, *inputs.shape))[member]


def make_coefficient_mlp(
    architecture: str,
    n_members: int,
    input_dim: int,
    output_dim: int,
    net_arch: list[int],
    activation_fn: type[nn.Module],
    normalization: str | None = None,
    normalization_kwargs: dict[str, Any] | None = None,
) -> EnsembleMLP | EnsembleResidualMLP:
    """
    The coefficient networks of one ``CoefficientNetwork``: ``"mlp"`` (the paper's) is an ``EnsembleMLP`` with hidden
    layers ``net_arch``; ``"residual"`` is an ``EnsembleResidualMLP`` with one block per entry of ``net_arch`` (all
    equal: the blocks' width), whose LayerNorms are its own (``normalization`` must be ``None``).
    """
    if architecture == "residual":
        return EnsembleResidualMLP(n_members, input_dim, output_dim, net_arch[0], len(net_arch), activation_fn)
    return EnsembleMLP(n_members, input_dim, output_dim, net_arch, activation_fn, normalization, normalization_kwargs)
