"""The Gaussian transition model T_phi(s' | s, a) = N(mu_phi(s, a), Sigma_phi(s, a)) of the paper."""

import copy
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn
from torch.nn.utils.parametrizations import spectral_norm as add_spectral_norm

from sb3_mi.dynamics.normalizer import RunningNormalizer


def mlp(in_dim: int, out_dim: int, net_arch: Sequence[int], activation: type[nn.Module], spectral_norm: bool) -> nn.Sequential:
    """
    A multi-layer perceptron.

    :param in_dim: Input size
    :param out_dim: Output size
    :param net_arch: Sizes of the hidden layers
    :param activation: Activation class put after each hidden layer
    :param spectral_norm: Spectrally normalise the hidden layers (Miyato et al., 2018); the output layer is left free
        so that the network can still reach outputs of any scale
    :return: The network
    """
    layers: list[nn.Module] = []
    last = in_dim
    for size in net_arch:
        linear = nn.Linear(last, size)
        layers += [add_spectral_norm(linear) if spectral_norm else linear, activation()]
        last = size
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


def gaussian_log_prob(mean: th.Tensor, log_std: th.Tensor, value: th.Tensor) -> th.Tensor:
    """:return: The log-density of ``value`` under N(mean, diag(exp(log_std))^2), summed over the last dimension"""
    z = (value - mean) / log_std.exp()
    return (-0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(dim=-1)


def l2_distance(mean: th.Tensor, target: th.Tensor) -> th.Tensor:
    """:return: The mean over the batch of ||mean - target||_2 (the L_l2 of Eq. (tloss), see ``GaussianTransition.l2_loss``)"""
    return (mean - target).norm(dim=-1).mean()


class GaussianTransition(nn.Module):
    """
    Gaussian transition model. The network reads the normalised state (s - mu_n) / sigma_n and the action
    scaled to [-1, 1], and outputs the mean and log-std of the normalised state delta (s' - s) / sigma_n
    (paper, appendix "Implementation Details"). The state normaliser is a sub-module, so it is saved with the model.

    :param observation_space: The (flat Box) observation space of the real env
    :param action_space: The (Box) action space of the real env
    :param net_arch: Hidden layer sizes
    :param activation_fn: Activation function
    :param spectral_norm: Spectral normalisation of the hidden layers (on in the paper)
    :param log_std_bounds: The log-std of the normalised delta is squashed into this interval
    :param log_std_init: Initial log-std of the normalised delta. It sets the scale of the PPO term's gradient
        (d log T / d mu = noise / sigma): a tiny initial sigma lets the untrained critic's noise swamp the L2 term
    """

    action_center: th.Tensor
    action_half_range: th.Tensor

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        net_arch: Sequence[int] = (200, 200),
        activation_fn: type[nn.Module] = nn.ReLU,
        spectral_norm: bool = True,
        log_std_bounds: tuple[float, float] = (-6.0, 0.5),
        log_std_init: float = -1.5,
    ) -> None:
        super().__init__()
        self.obs_dim = int(np.prod(observation_space.shape))
        self.act_dim = int(np.prod(action_space.shape))
        self.obs_normalizer = RunningNormalizer(self.obs_dim)
        low, high = (th.as_tensor(bound, dtype=th.float32) for bound in (action_space.low, action_space.high))
        self.register_buffer("action_center", (high + low) / 2)
        self.register_buffer("action_half_range", (high - low) / 2)
        self.log_std_bounds = log_std_bounds
        self.net = mlp(self.obs_dim + self.act_dim, 2 * self.obs_dim, net_arch, activation_fn, spectral_norm)
        self._inference: dict[str, Any] = {}  # see _inference_state (a plain dict: not a sub-module, not in the state dict)
        low_std, high_std = log_std_bounds
        if not low_std < log_std_init < high_std:
            raise ValueError(f"log_std_init={log_std_init} must lie inside log_std_bounds={log_std_bounds}")
        output = self.net[-1]
        assert isinstance(output, nn.Linear)
        with th.no_grad():  # start the squashed log-std at log_std_init
            output.bias[self.obs_dim :] = float(np.arctanh(2 * (log_std_init - low_std) / (high_std - low_std) - 1))

    def inputs(self, obs: th.Tensor, action: th.Tensor) -> th.Tensor:
        """:return: The network input: normalised state and action scaled to [-1, 1], as float32"""
        scaled_action = (action.float() - self.action_center) / self.action_half_range
        return th.cat([self.obs_normalizer.normalize(obs).float(), scaled_action], dim=-1)

    def forward(self, obs: th.Tensor, action: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param obs: States, shape (batch, obs_dim), float32 or float64
        :param action: Actions, shape (batch, act_dim)
        :return: Mean and log-std of the normalised delta (s' - s) / sigma_n, each (batch, obs_dim), float32
        """
        mean, raw_log_std = self.net(self.inputs(obs, action)).chunk(2, dim=-1)
        low, high = self.log_std_bounds
        log_std = low + 0.5 * (high - low) * (th.tanh(raw_log_std) + 1.0)
        return mean, log_std

    def normalized_delta(self, obs: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        """:return: (s' - s) / sigma_n, the quantity the network models, as float32"""
        return ((next_obs - obs) / self.obs_normalizer.std.to(obs.dtype)).float()

    def to_next_obs(self, obs: th.Tensor, normalized_delta: th.Tensor) -> th.Tensor:
        """:return: s' = s + sigma_n * delta, in the dtype of ``obs``"""
        return obs + normalized_delta.to(obs.dtype) * self.obs_normalizer.std.to(obs.dtype)

    def sample(self, obs: th.Tensor, action: th.Tensor, generator: th.Generator | None = None) -> tuple[th.Tensor, th.Tensor]:
        """
        Draw s' ~ T_phi(. | s, a).

        :param obs: States
        :param action: Actions
        :param generator: Torch generator for the Gaussian noise (for reproducible rollouts)
        :return: The next states and the sampled normalised deltas (whose log-probability the PPO ratio needs)
        """
        mean, log_std = self(obs, action)
        noise = th.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        delta = mean + log_std.exp() * noise
        return self.to_next_obs(obs, delta), delta

    def _inference_state(self) -> dict[str, Any]:
        """
        :return: What the dream's forward passes need, rebuilt whenever a parameter or buffer of the model (weights,
            spectral norm's u and v, normaliser moments) has changed since the last call (torch's in-place version
            counters tell): the network with the spectral norms folded into plain weights and only the mean's output
            rows, and the normaliser as float32 constants, so a dream step skips the parametrisation, the log-std head
            and the recomputation of sigma_n
        """
        if "tensors" not in self._inference:  # updated in place by the optimizers and the normaliser: stable identities
            self._inference["tensors"] = [*self.net.parameters(), *self.net.buffers(), *self.obs_normalizer.buffers()]
        key = tuple(t._version for t in self._inference["tensors"])
        if self._inference.get("key") != key:
            layers: list[nn.Module] = []
            linears = [m for m in self.net if isinstance(m, nn.Linear)]
            with th.no_grad():
                for module in self.net:
                    if isinstance(module, nn.Linear):  # a parametrised weight is computed (in eval mode: no power step)
                        rows = self.obs_dim if module is linears[-1] else module.out_features
                        plain = nn.Linear(module.in_features, rows, dtype=module.bias.dtype)
                        plain.weight.copy_(module.weight[:rows])
                        plain.bias.copy_(module.bias[:rows])
                        module = plain
                    else:
                        module = copy.deepcopy(module)
                    layers.append(module)
                std = self.obs_normalizer.std
            net = nn.Sequential(*layers).eval().requires_grad_(False)
            self._inference.update(
                key=key,
                layers=[(m.weight.t(), m.bias) if isinstance(m, nn.Linear) else m.forward for m in net],
                obs_mean=self.obs_normalizer.mean.float(),
                inv_std=(1.0 / std).float(),
                std={th.float64: std, th.float32: std.float()},
                inv_half_range=1.0 / self.action_half_range,
            )
        return self._inference

    @th.no_grad()
    def predict_mean(self, obs: th.Tensor, action: th.Tensor) -> th.Tensor:
        """:return: s + sigma_n * mu_phi(s, a): the next state the dream env uses (the paper trains the policy on the mean)"""
        if self.training:
            return self.to_next_obs(obs, self.net(self.inputs(obs, action))[..., : self.obs_dim])
        state = self._inference_state()
        scaled_obs = (obs.float() - state["obs_mean"]) * state["inv_std"]
        scaled_action = (action.float() - self.action_center) * state["inv_half_range"]
        inputs = th.cat([scaled_obs, scaled_action], dim=-1)
        delta = inputs
        for layer in state["layers"]:  # the folded net, without nn.Module's per-call dispatch
            delta = th.addmm(layer[1], delta, layer[0]) if isinstance(layer, tuple) else layer(delta)
        std = state["std"].get(obs.dtype)
        return obs + delta * std if std is not None else self.to_next_obs(obs, delta)

    def log_prob(self, obs: th.Tensor, action: th.Tensor, normalized_delta: th.Tensor) -> th.Tensor:
        """
        :return: log T_phi of the given normalised deltas, summed over state dimensions, shape (batch,).
            The log-density of s' itself differs by the constant -sum(log sigma_n), which cancels in the PPO ratio.
        """
        mean, log_std = self(obs, action)
        return gaussian_log_prob(mean, log_std, normalized_delta)

    def l2_loss(self, obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        """
        The L2 term L_l2 of Eq. (tloss): the l2 distance ||mu_phi(s, a) - (s' - s) / sigma_n||_2 between the mean and
        the real next state, in normalised delta units, averaged over the batch. As in SLBO, whose code MI builds on,
        it is the norm, not its square: each sample pulls with unit strength however small its error, so the L2 term
        keeps its weight against the PPO term as the model gets good.

        :param obs: Real states
        :param action: Real actions
        :param next_obs: Real next states
        :return: Scalar loss
        """
        mean, _ = self(obs, action)
        return l2_distance(mean, self.normalized_delta(obs, next_obs))
