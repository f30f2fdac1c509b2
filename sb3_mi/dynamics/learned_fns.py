"""A learned reward head and termination classifier, for envs with no known reward or termination function."""

import warnings
from collections.abc import Sequence
from typing import Any

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_mi.data import RealTransitions
from sb3_mi.dynamics.critic import Critic
from sb3_mi.dynamics.transition import GaussianTransition, mlp
from sb3_mi.env_fns import EnvFns, get_env_fns


class LearnedEnvFns(nn.Module):
    """
    r_psi(s, a, s') regressed on the real rewards, and a classifier of the real terminations. The classifier says
    "not terminated" until the real data has held a termination (so an env without terminations never gets one).

    :param transition: The transition model (its normaliser and action scaling give the input features)
    :param net_arch: Hidden sizes of both heads
    :param learning_rate: Adam learning rate
    :param batch_size: Real transitions per update
    """

    transition: GaussianTransition

    def __init__(
        self,
        transition: GaussianTransition,
        net_arch: Sequence[int] = (64, 64),
        learning_rate: float = 1e-3,
        batch_size: int = 256,
    ) -> None:
        super().__init__()
        # not a sub-module: the transition is saved and loaded as itself, and must not come back a second time (with
        # other values) inside this module's state dict
        self.__dict__["transition"] = transition
        in_dim = 2 * transition.obs_dim + transition.act_dim
        self.reward_net = mlp(in_dim, 1, net_arch, nn.ReLU, spectral_norm=False)
        self.termination_net = mlp(in_dim, 1, net_arch, nn.ReLU, spectral_norm=False)
        # a property of the real data, not a parameter: kept out of the state dict (whose tensors SB3 treats as floats)
        self.has_terminations = False
        self.batch_size = batch_size
        self.optimizer = th.optim.Adam([*self.reward_net.parameters(), *self.termination_net.parameters()], lr=learning_rate)

    def _load_from_state_dict(self, state_dict: dict, prefix: str, *args, **kwargs) -> None:
        # zips of sb3-mi 0.1.0 kept the flag as a bool buffer, and a copy of the transition
        if (flag := state_dict.pop(prefix + "has_terminations", None)) is not None:
            self.has_terminations = bool(flag)
        for key in [key for key in state_dict if key.startswith(prefix + "transition.")]:
            del state_dict[key]
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @th.no_grad()
    def reward_fn(self, obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        """:return: The learned reward of each triple, shape (batch,)"""
        return self.reward_net(Critic.features(self.transition, obs, action, next_obs)).squeeze(-1)

    @th.no_grad()
    def termination_fn(self, obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        """:return: Whether each triple ends its episode (classifier probability > 0.5), shape (batch,) bool"""
        if not self.has_terminations:
            return th.zeros(obs.shape[0], dtype=th.bool, device=obs.device)
        return self.termination_net(Critic.features(self.transition, obs, action, next_obs)).squeeze(-1) > 0.0

    def update(self, data: RealTransitions) -> dict[str, float]:
        """
        One Adam step on a random batch of real transitions: MSE on rewards, binary cross-entropy on terminations.

        :param data: The real transitions
        :return: Statistics to log
        """
        chunk = data.generations[int(th.randint(len(data.generations), ()))]
        idx = th.randint(len(chunk), (self.batch_size,))
        features = Critic.features(self.transition, chunk.obs[idx], chunk.actions[idx], chunk.next_obs[idx])
        reward_loss = F.mse_loss(self.reward_net(features).squeeze(-1), chunk.rewards[idx].float())
        terminated = chunk.terminated[idx].float()
        self.has_terminations = data.any_terminated()
        termination_loss = F.binary_cross_entropy_with_logits(self.termination_net(features).squeeze(-1), terminated)
        self.optimizer.zero_grad()
        (reward_loss + termination_loss).backward()
        self.optimizer.step()
        return {"learned_reward_loss": reward_loss.item(), "learned_termination_loss": termination_loss.item()}


def resolve_env_fns(
    env_id: str | None, reward_fn: Any, termination_fn: Any, transition: GaussianTransition
) -> tuple[EnvFns, LearnedEnvFns | None]:
    """
    The dream's reward and termination: the user's, else the registered ones of the env, else learned heads (with a
    warning that says so and what to pass instead); and the env's registered projection of observations, if any.

    :param env_id: The real env's id (None: unknown)
    :param reward_fn: The user's batched reward function, or None
    :param termination_fn: The user's batched termination function, or None
    :param transition: The transition model (its normaliser gives the learned heads' features)
    :return: The reward, termination and projection functions, and the learned heads if any were needed
    """
    known = get_env_fns(env_id) if env_id is not None else None
    reward_fn = reward_fn or (known.reward_fn if known else None)
    termination_fn = termination_fn or (known.termination_fn if known else None)
    project_fn = known.project_fn if known else None
    if reward_fn is not None and termination_fn is not None:
        return EnvFns(reward_fn, termination_fn, project_fn), None
    learned = LearnedEnvFns(transition).to(transition.action_center.device)
    missing = [name for name, fn in (("reward_fn", reward_fn), ("termination_fn", termination_fn)) if fn is None]
    warnings.warn(
        f"No {' or '.join(missing)} is known for env {env_id!r}: the dream uses a learned "
        f"{' and a learned '.join(n.replace('_fn', '') for n in missing)} model trained on the real transitions. "
        "Pass reward_fn= / termination_fn= (batched torch functions of (obs, action, next_obs)) for exact ones."
    )
    return EnvFns(reward_fn or learned.reward_fn, termination_fn or learned.termination_fn, project_fn), learned
