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

from sb3_mi.dynamics.ensemble import StackedLinear, masked_mean, stacked_mlp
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


def gaussian_log_prob(mean: th.Tensor, log_std: th.Tensor, value: th.Tensor, dims: th.Tensor | None = None) -> th.Tensor:
    """
    :param dims: Weights of the dimensions (1.0: counted, 0.0: left out); None: all
    :return: The log-density of ``value`` under N(mean, diag(exp(log_std))^2), summed over the last dimension
    """
    z = (value - mean) / log_std.exp()
    terms = -0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
    return (terms if dims is None else terms * dims).sum(dim=-1)


def l2_distance(mean: th.Tensor, target: th.Tensor, mask: th.Tensor | None = None) -> th.Tensor:
    """
    :return: The mean over the batch (the second-last dim; its rows in ``mask`` only) of ||mean - target||_2 (the L_l2
        of Eq. (tloss), see ``GaussianTransition.l2_loss``): a scalar for (batch, dim) inputs, one a member for (K, ...)
    """
    return masked_mean((mean - target).norm(dim=-1), mask)


class GaussianTransition(nn.Module):
    """
    Gaussian transition model. The network reads the normalised state (s - mu_n) / sigma_n and the action
    scaled to [-1, 1], and outputs the mean and log-std of the normalised state delta (s' - s) / sigma_n
    (paper, appendix "Implementation Details"). The state normaliser is a sub-module, so it is saved with the model.
    A state dimension that has been constant in all real data so far (Humanoid's and Ant's contact forces of bodies
    that never touch anything, ...) is predicted constant: its delta is 0, with no noise, and it is left out of the
    log-density, so the dream does not drift along it and the PPO ratio does not depend on it.

    :param observation_space: The (flat Box) observation space of the real env
    :param action_space: The (Box) action space of the real env
    :param net_arch: Hidden layer sizes
    :param activation_fn: Activation function
    :param spectral_norm: Spectral normalisation of the hidden layers (on in the paper)
    :param log_std_bounds: The log-std of the normalised delta is squashed into this interval
    :param log_std_init: Initial log-std of the normalised delta. It sets the scale of the PPO term's gradient
        (d log T / d mu = noise / sigma): a tiny initial sigma lets the untrained critic's noise swamp the L2 term
    :param n_models: K, the members of an ensemble (not in the paper, which uses one model): K networks with their own
        initialisation and stacked weights (:func:`sb3_mi.dynamics.ensemble.stacked_mlp`), sharing the state normaliser.
        Every output has the members first, (K, batch, ...); inputs are (batch, ...) for all members or (K, batch, ...)
        for each its own. K = 1 computes exactly the single model
    """

    action_center: th.Tensor
    action_half_range: th.Tensor
    member_error: th.Tensor
    moved: th.Tensor

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        net_arch: Sequence[int] = (200, 200),
        activation_fn: type[nn.Module] = nn.ReLU,
        spectral_norm: bool = True,
        log_std_bounds: tuple[float, float] = (-6.0, 0.5),
        log_std_init: float = -1.5,
        n_models: int = 1,
    ) -> None:
        super().__init__()
        self.obs_dim = int(np.prod(observation_space.shape))
        self.act_dim = int(np.prod(action_space.shape))
        self.obs_normalizer = RunningNormalizer(self.obs_dim)
        # 1.0 for the state dimensions that changed in some real transition (s' != s); with no data yet, all of them
        self.register_buffer("moved", th.ones(self.obs_dim, dtype=th.float64))
        low, high = (th.as_tensor(bound, dtype=th.float32) for bound in (action_space.low, action_space.high))
        self.register_buffer("action_center", (high + low) / 2)
        self.register_buffer("action_half_range", (high - low) / 2)
        self.log_std_bounds, self.n_models = log_std_bounds, n_models
        if n_models < 1:
            raise ValueError(f"n_models={n_models}: an ensemble has at least one member")
        self.net = stacked_mlp(n_models, self.obs_dim + self.act_dim, 2 * self.obs_dim, net_arch, activation_fn, spectral_norm)
        # each member's l2 error on the newest real data before it was fitted on it (held out): ranks the elites
        self.register_buffer("member_error", th.zeros(n_models))
        self._inference: dict[str, Any] = {}  # see _inference_state (a plain dict: not a sub-module, not in the state dict)
        low_std, high_std = log_std_bounds
        if not low_std < log_std_init < high_std:
            raise ValueError(f"log_std_init={log_std_init} must lie inside log_std_bounds={log_std_bounds}")
        output = self.net[-1]
        assert isinstance(output, StackedLinear)
        with th.no_grad():  # start the squashed log-std at log_std_init
            output.bias[:, self.obs_dim :] = float(np.arctanh(2 * (log_std_init - low_std) / (high_std - low_std) - 1))

    def _load_from_state_dict(self, state_dict: dict, prefix: str, *args, **kwargs) -> None:
        # zips of sb3-mi 0.2.0 and older hold one model: its (out, in) weights are member 0 of a stacked (1, out, in)
        own = {**dict(self.named_parameters()), **dict(self.named_buffers())}
        for name, tensor in own.items():
            old = state_dict.get(prefix + name)
            if old is not None and name.startswith("net.") and old.dim() == tensor.dim() - 1:
                state_dict[prefix + name] = old.unsqueeze(0)
        state_dict.setdefault(prefix + "member_error", th.zeros_like(self.member_error))
        state_dict.setdefault(prefix + "moved", th.ones_like(self.moved))  # 0.3.0 and older: every dimension moves
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def inputs(self, obs: th.Tensor, action: th.Tensor) -> th.Tensor:
        """:return: The network input: normalised state and action scaled to [-1, 1], as float32 (any leading dims)"""
        scaled_action = (action.float() - self.action_center) / self.action_half_range
        return th.cat([self.obs_normalizer.normalize(obs).float(), scaled_action], dim=-1)

    def forward(self, obs: th.Tensor, action: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param obs: States, (batch, obs_dim) for every member or (K, batch, obs_dim) for each its own; float32 or float64
        :param action: Actions, shaped as ``obs``
        :return: Mean and log-std of the normalised delta (s' - s) / sigma_n, each (K, batch, obs_dim), float32
        """
        mean, raw_log_std = self.net(self.inputs(obs, action)).chunk(2, dim=-1)
        low, high = self.log_std_bounds
        log_std = low + 0.5 * (high - low) * (th.tanh(raw_log_std) + 1.0)
        return mean * self.varying_dims(), log_std

    @th.no_grad()
    def observe(self, obs: th.Tensor, next_obs: th.Tensor) -> None:
        """
        Take in new real transitions: the normaliser's moments (of s and s') and which dimensions changed in them.

        :param obs: Real states, (n, obs_dim)
        :param next_obs: Their real next states
        """
        first = bool(self.obs_normalizer.count == 0)
        self.obs_normalizer.update(th.cat([obs, next_obs]))
        changed = (next_obs != obs).reshape(-1, self.obs_dim).any(dim=0).to(self.moved)
        self.moved.copy_(changed if first else th.maximum(self.moved, changed))

    def varying_dims(self) -> th.Tensor:
        """
        :return: 1.0 for the state dimensions that moved in the real data, 0.0 for the others, float32: those constant
            in all of it (a contact force that is always 0) and those that never changed within a transition, though
            they differ between episodes (Reacher's target position); the model predicts them unchanged, with no noise
        """
        return (self.obs_normalizer.varying * self.moved).float()

    def normalized_delta(self, obs: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        """:return: (s' - s) / sigma_n, the quantity the network models, as float32"""
        return ((next_obs - obs) / self.obs_normalizer.std.to(obs.dtype)).float()

    def to_next_obs(self, obs: th.Tensor, normalized_delta: th.Tensor) -> th.Tensor:
        """:return: s' = s + sigma_n * delta, in the dtype of ``obs``"""
        return obs + normalized_delta.to(obs.dtype) * self.obs_normalizer.std.to(obs.dtype)

    def sample(self, obs: th.Tensor, action: th.Tensor, generator: th.Generator | None = None) -> tuple[th.Tensor, th.Tensor]:
        """
        Draw s' ~ T_phi(. | s, a), each member from its own Gaussian.

        :param obs: States (see ``forward``)
        :param action: Actions
        :param generator: Torch generator for the Gaussian noise (for reproducible rollouts)
        :return: The next states and the sampled normalised deltas (whose log-probability the PPO ratio needs), each
            (K, batch, obs_dim)
        """
        mean, log_std = self(obs, action)
        noise = th.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        delta = mean + log_std.exp() * noise * self.varying_dims()
        return self.to_next_obs(obs, delta), delta

    def _inference_state(self) -> dict[str, Any]:
        """
        :return: What the dream's forward passes need, rebuilt whenever a parameter or buffer of the model (weights,
            spectral norm's u and v, normaliser moments) has changed since the last call (torch's in-place version
            counters tell): each layer's weights with the spectral norms folded in, transposed, and only the mean's
            output rows, and the normaliser as float32 constants, so a dream step skips the parametrisation, the log-std
            head and the recomputation of sigma_n
        """
        if "tensors" not in self._inference:  # updated in place by the optimizers and the normaliser: stable identities
            self._inference["tensors"] = [
                *self.net.parameters(), *self.net.buffers(), *self.obs_normalizer.buffers(), self.moved,
            ]  # fmt: skip
        key = tuple(t._version for t in self._inference["tensors"])
        if self._inference.get("key") != key:
            layers: list[Any] = []
            linears = [m for m in self.net if isinstance(m, StackedLinear)]
            with th.no_grad():
                for module in self.net:
                    if isinstance(module, StackedLinear):  # a parametrised weight is computed (in eval mode: no power step)
                        rows = self.obs_dim if module is linears[-1] else module.out_features
                        weight, bias = module.weight[:, :rows], module.bias[:, :rows]
                        if self.n_models == 1:  # one member: the plain GEMM, as the single model computed it
                            layers.append((weight[0].clone().t(), bias[0].clone()))
                        else:
                            layers.append((weight.transpose(1, 2).contiguous(), bias.unsqueeze(1).clone()))
                    else:
                        layers.append(copy.deepcopy(module).forward)
                std = self.obs_normalizer.std
            self._inference.update(
                key=key,
                layers=layers,
                obs_mean=self.obs_normalizer.mean.float(),
                inv_std=(1.0 / std).float(),
                std={th.float64: std, th.float32: std.float()},
                inv_half_range=1.0 / self.action_half_range,
                varying=self.varying_dims(),
            )
        return self._inference

    @th.no_grad()
    def member_means(self, obs: th.Tensor, action: th.Tensor) -> th.Tensor:
        """
        :param obs: States, (batch, obs_dim) for every member or (K, batch, obs_dim) for each its own
        :param action: Actions, shaped as ``obs``
        :return: s + sigma_n * mu_phi_k(s, a) of every member k, (K, batch, obs_dim): one batched forward for all members
        """
        if self.training:
            return self.to_next_obs(obs, self(obs, action)[0])
        state = self._inference_state()
        scaled_obs = (obs.float() - state["obs_mean"]) * state["inv_std"]
        scaled_action = (action.float() - self.action_center) * state["inv_half_range"]
        delta = th.cat([scaled_obs, scaled_action], dim=-1)
        if self.n_models == 1 and delta.dim() == 3:
            delta = delta[0]
        elif self.n_models > 1 and delta.dim() == 2:
            delta = delta.expand(self.n_models, *delta.shape)
        for layer in state["layers"]:  # the folded net, without nn.Module's per-call dispatch
            if isinstance(layer, tuple):
                delta = th.addmm(layer[1], delta, layer[0]) if self.n_models == 1 else th.baddbmm(layer[1], delta, layer[0])
            else:
                delta = layer(delta)
        if self.n_models == 1:
            delta = delta.unsqueeze(0)
        delta = delta * state["varying"]
        std = state["std"].get(obs.dtype)
        return obs + delta * std if std is not None else self.to_next_obs(obs, delta)

    def predict_mean(self, obs: th.Tensor, action: th.Tensor) -> th.Tensor:
        """
        :return: The members' mean next state, (batch, obs_dim): s + sigma_n * mu_phi(s, a) for a single model (the
            paper trains the policy on the mean); the dream env chooses among the members by its ``dream_member``
        """
        means = self.member_means(obs, action)
        return means[0] if self.n_models == 1 else means.mean(dim=0)

    def elites(self, n_elites: int) -> th.Tensor:
        """:return: The indices of the ``n_elites`` members with the lowest held-out l2 error (``member_error``)"""
        return th.argsort(self.member_error, stable=True)[:n_elites]

    def log_prob(self, obs: th.Tensor, action: th.Tensor, normalized_delta: th.Tensor) -> th.Tensor:
        """
        :return: log T_phi of the given normalised deltas, summed over state dimensions, shape (K, batch).
            The log-density of s' itself differs by the constant -sum(log sigma_n), which cancels in the PPO ratio.
        """
        mean, log_std = self(obs, action)
        return gaussian_log_prob(mean, log_std, normalized_delta, self.varying_dims())

    def l2_loss(self, obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor, mask: th.Tensor | None = None) -> th.Tensor:
        """
        The L2 term L_l2 of Eq. (tloss): the l2 distance ||mu_phi(s, a) - (s' - s) / sigma_n||_2 between the mean and
        the real next state, in normalised delta units, averaged over the batch. As in SLBO, whose code MI builds on,
        it is the norm, not its square: each sample pulls with unit strength however small its error, so the L2 term
        keeps its weight against the PPO term as the model gets good.

        :param obs: Real states, (batch, obs_dim) for every member or (K, batch, obs_dim) for each its own
        :param action: Real actions
        :param next_obs: Real next states
        :param mask: With per-member rows, the rows that exist, (K, batch) (None: all)
        :return: Each member's loss, (K,) (their sum trains every member on its own loss)
        """
        mean, _ = self(obs, action)
        return l2_distance(mean, self.normalized_delta(obs, next_obs), mask)
