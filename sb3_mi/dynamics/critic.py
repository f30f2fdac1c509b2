"""The WGAN critic f_w(s, a, s') with the hinge loss of Eq. (hinge-wgan-kai) and the gradient penalty."""

from collections.abc import Sequence

import torch as th
from torch import nn

from sb3_mi.dynamics.ensemble import masked_mean, stacked_mlp
from sb3_mi.dynamics.transition import GaussianTransition, mlp


class Critic(nn.Module):
    """
    WGAN critic f(s, a, s'). It reads the features of a triple given by the transition model
    (normalised state, scaled action, normalised delta), so real and synthetic triples are compared
    in the same units the model works in.

    :param transition: The transition model whose normaliser and action scaling define the features
    :param net_arch: Hidden layer sizes
    :param activation_fn: Activation function
    :param spectral_norm: Also spectrally normalise the critic's hidden layers (off by default: the paper enforces
        the Lipschitz constraint with the gradient penalty)
    :param n_members: 0: one critic (for a single model, or shared by the members of an ensemble); K: one critic per
        member with stacked weights, which reads (K, batch, features) and judges member k's rollouts against member k's
        real segments
    """

    def __init__(
        self,
        transition: GaussianTransition,
        net_arch: Sequence[int] = (200, 200),
        activation_fn: type[nn.Module] = nn.ReLU,
        spectral_norm: bool = False,
        n_members: int = 0,
    ) -> None:
        super().__init__()
        self.in_dim, self.n_members = 2 * transition.obs_dim + transition.act_dim, n_members
        if n_members:
            self.net = stacked_mlp(n_members, self.in_dim, 1, net_arch, activation_fn, spectral_norm)
        else:
            self.net = mlp(self.in_dim, 1, net_arch, activation_fn, spectral_norm)

    @staticmethod
    def features(transition: GaussianTransition, obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        """:return: The critic's input for triples (s, a, s'), float32, shape (batch, 2 * obs_dim + act_dim)"""
        return th.cat([transition.inputs(obs, action), transition.normalized_delta(obs, next_obs)], dim=-1)

    def forward(self, features: th.Tensor) -> th.Tensor:
        """:return: f(s, a, s') for a batch of features, (batch,); per member, (K, batch) for (K, batch, features)"""
        return self.net(features).squeeze(-1)


def hinge_loss(
    f_real: th.Tensor,
    f_fake: th.Tensor,
    delta: float = 1.0,
    real_mask: th.Tensor | None = None,
    fake_mask: th.Tensor | None = None,
) -> th.Tensor:
    """
    The critic's hinge loss, Eq. (hinge-wgan-kai) (the truncated WGAN objective, Eq. (trun-wgan)):
    E_real[max(0, delta - f)] + E_synthetic[max(0, delta + f)].

    :param f_real: Critic values on real triples, (n,), or (K, n) for one critic per member
    :param f_fake: Critic values on synthetic triples
    :param delta: The margin (delta = 1 in the paper)
    :param real_mask: The real rows that exist, (K, n) (None: all)
    :param fake_mask: The synthetic rows that exist
    :return: The loss, to minimise over the critic: a scalar, or one a member
    """
    return masked_mean(th.relu(delta - f_real), real_mask) + masked_mean(th.relu(delta + f_fake), fake_mask)


def gradient_penalty(
    critic: Critic, real: th.Tensor, fake: th.Tensor, generator: th.Generator | None = None, mask: th.Tensor | None = None
) -> th.Tensor:
    """
    Gradient penalty of WGAN-GP (Gulrajani et al., 2017), the paper's Lipschitz constraint:
    E[(||grad f(x_hat)||_2 - 1)^2] on random interpolates x_hat of paired real and synthetic features.

    :param critic: The critic
    :param real: Real features (n, d)
    :param fake: Synthetic features (n, d), paired with ``real``
    :param generator: Torch generator for the interpolation weights
    :param mask: For one critic per member, (K, n, d) features and the pairs that exist, (K, n) (None: all)
    :return: The penalty (to be multiplied by lambda = 10): a scalar, or one a member
    """
    alpha = th.rand((*real.shape[:-1], 1), generator=generator, device=real.device, dtype=real.dtype)
    interpolates = (alpha * real + (1 - alpha) * fake).detach().requires_grad_(True)
    (grad,) = th.autograd.grad(critic(interpolates).sum(), interpolates, create_graph=True)
    return masked_mean((grad.norm(2, dim=-1) - 1.0).pow(2), mask)


def wasserstein_estimate(
    f_real: th.Tensor, f_fake: th.Tensor, real_mask: th.Tensor | None = None, fake_mask: th.Tensor | None = None
) -> th.Tensor:
    """
    :return: E_real[f] - E_synthetic[f], the critic's estimate of the Wasserstein-1 distance (Eq. (wgan)): a scalar, or
        one a member
    """
    return masked_mean(f_real, real_mask) - masked_mean(f_fake, fake_mask)
