"""
Networks of K members with stacked weights: one batched matrix product per layer serves every member (the ensemble
dream of MIAgent's ``n_models``). With K = 1 they compute exactly what ``nn.Linear`` and torch's spectral norm compute.
"""

from collections.abc import Iterable, Sequence
from typing import Any

import torch as th
import torch.nn.functional as F
from torch import nn
from torch.nn.utils import parametrize
from torch.nn.utils.parametrizations import spectral_norm as add_spectral_norm


class StackedSpectralNorm(nn.Module):
    """
    Spectral normalisation (Miyato et al., 2018) of each member's weight W_k of a stacked (K, out, in) weight: W_k /
    sigma(W_k), sigma estimated by one power-iteration step per training forward, as torch's ``spectral_norm``
    (``torch.nn.utils.parametrizations``) does for one matrix, and with the same start (u, v drawn and iterated 15
    times per member). A parametrisation: ``parametrize.cached()`` holds one normalisation over many forwards.

    :param u: Left singular-vector estimates, (K, out)
    :param v: Right singular-vector estimates, (K, in)
    :param eps: Epsilon of the normalisation of u and v
    """

    _u: th.Tensor
    _v: th.Tensor

    def __init__(self, u: th.Tensor, v: th.Tensor, eps: float = 1e-12) -> None:
        super().__init__()
        self.eps = eps
        self.register_buffer("_u", u)
        self.register_buffer("_v", v)

    @th.no_grad()
    def _power_method(self, weight: th.Tensor) -> None:
        for k in range(weight.shape[0]):  # torch's mv per member: K = 1 is bit for bit torch's spectral_norm
            F.normalize(th.mv(weight[k], self._v[k]), dim=0, eps=self.eps, out=self._u[k])
            F.normalize(th.mv(weight[k].H, self._u[k]), dim=0, eps=self.eps, out=self._v[k])

    def forward(self, weight: th.Tensor) -> th.Tensor:
        if self.training:
            self._power_method(weight)
        u, v = self._u.clone(), self._v.clone()
        sigma = th.stack([th.vdot(u[k], th.mv(weight[k], v[k])) for k in range(weight.shape[0])])
        return weight / sigma[:, None, None]


class StackedLinear(nn.Module):
    """
    K linear layers in one: ``weight`` (K, out, in) and ``bias`` (K, out); member k maps its own inputs x[k].
    Each member is initialised as ``nn.Linear`` initialises one layer (members in turn, so member 0 of K draws what a
    single ``nn.Linear`` would).

    :param n_models: K
    :param in_features: Input size
    :param out_features: Output size
    :param spectral_norm: Spectrally normalise each member's weight (:class:`StackedSpectralNorm`)
    """

    def __init__(self, n_models: int, in_features: int, out_features: int, spectral_norm: bool = False) -> None:
        super().__init__()
        self.n_models, self.in_features, self.out_features = n_models, in_features, out_features
        weights, biases, us, vs = [], [], [], []
        for _ in range(n_models):  # the RNG is drawn exactly as K single layers (with their spectral norms) draw it
            linear = nn.Linear(in_features, out_features)
            weights.append(linear.weight.detach().clone())
            biases.append(linear.bias.detach())
            if spectral_norm:
                parametrized: Any = add_spectral_norm(linear)
                norm = parametrized.parametrizations.weight[0]
                us.append(norm._u)
                vs.append(norm._v)
        self.weight = nn.Parameter(th.stack(weights))
        self.bias = nn.Parameter(th.stack(biases))
        if spectral_norm:
            parametrize.register_parametrization(self, "weight", StackedSpectralNorm(th.stack(us), th.stack(vs)), unsafe=True)

    def forward(self, x: th.Tensor) -> th.Tensor:
        """
        :param x: Inputs (K, batch, in), or (batch, in) given to every member
        :return: Outputs (K, batch, out)
        """
        if self.n_models == 1:  # one member: the plain GEMM (bmm's backward sums in another order than nn.Linear's)
            return F.linear(x[0] if x.dim() == 3 else x, self.weight[0], self.bias[0]).unsqueeze(0)
        if x.dim() == 2:
            x = x.expand(self.n_models, *x.shape)
        return th.baddbmm(self.bias.unsqueeze(1), x, self.weight.transpose(1, 2))

    def extra_repr(self) -> str:
        return f"n_models={self.n_models}, in_features={self.in_features}, out_features={self.out_features}"


def stacked_mlp(
    n_models: int, in_dim: int, out_dim: int, net_arch: Sequence[int], activation: type[nn.Module], spectral_norm: bool
) -> nn.Sequential:
    """
    K multi-layer perceptrons with stacked weights (:func:`sb3_mi.dynamics.transition.mlp` per member).

    :param n_models: K
    :param in_dim: Input size
    :param out_dim: Output size
    :param net_arch: Sizes of the hidden layers
    :param activation: Activation class put after each hidden layer
    :param spectral_norm: Spectrally normalise the hidden layers of each member; the output layer is left free
    :return: The network: (K, batch, in_dim) or (batch, in_dim) -> (K, batch, out_dim)
    """
    layers: list[nn.Module] = []
    last = in_dim
    for size in net_arch:
        layers += [StackedLinear(n_models, last, size, spectral_norm), activation()]
        last = size
    layers.append(StackedLinear(n_models, last, out_dim))
    return nn.Sequential(*layers)


def clip_grad_norm_per_member(parameters: Iterable[nn.Parameter], max_norm: float, n_models: int) -> None:
    """
    ``nn.utils.clip_grad_norm_`` for each member on its own: member k's gradients (slice k of every stacked parameter)
    are scaled so that their joint norm is at most ``max_norm``, whatever the other members' gradients are.

    :param parameters: Stacked parameters, each with K members along its first dimension
    :param max_norm: Maximum gradient norm of one member
    :param n_models: K
    """
    grads = [p.grad for p in parameters if p.grad is not None]
    for k in range(n_models):
        member = [g[k] for g in grads]
        total_norm = nn.utils.get_total_norm(member)
        coefficient = th.clamp(max_norm / (total_norm + 1e-6), max=1.0)
        th._foreach_mul_(member, coefficient)


def masked_mean(values: th.Tensor, mask: th.Tensor | None) -> th.Tensor:
    """:return: The mean of ``values`` (K, n) over each member's existing rows (all rows if ``mask`` is None), (K,)"""
    if mask is None:
        return values.mean(dim=-1)
    return (values * mask).sum(dim=-1) / mask.sum(dim=-1).clamp(min=1)
