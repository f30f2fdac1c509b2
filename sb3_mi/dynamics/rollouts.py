"""
Rollouts for the model-imitation update: real segments of the data and synthetic rollouts of a queued policy in the
learned model from the same start states (Sec. "Sampling Technique for Transition Learning").
"""

from collections.abc import Callable
from dataclasses import dataclass

import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from torch.nn.utils import parametrize

from sb3_mi.data import Generation
from sb3_mi.dynamics.transition import GaussianTransition

TerminationFn = Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]


@dataclass
class Segments:
    """
    Batches of short trajectories, shape (K, batch, horizon, ...): K members of the ensemble (1 for a single model),
    each with its own batch. ``valid`` marks the steps that exist (a step exists if it is within the real segment's
    length and no earlier step terminated).
    """

    obs: th.Tensor
    actions: th.Tensor
    next_obs: th.Tensor
    valid: th.Tensor
    deltas: th.Tensor | None = None  # sampled normalised deltas (synthetic rollouts only)

    def rows(self, *fields: str) -> tuple[th.Tensor, ...]:
        """:return: The named fields at the valid steps only, each flattened to shape (n_valid, ...), member by member"""
        return tuple(getattr(self, name)[self.valid] for name in fields)

    def member_rows(self, *fields: str) -> tuple[tuple[th.Tensor, ...], th.Tensor | None]:
        """
        :return: The named fields at the valid steps of each member, each (K, n, ...), and the mask of the rows that
            exist, (K, n); None when every member has n valid steps (no padding: then ``rows`` viewed per member)
        """
        return pack_rows([getattr(self, name) for name in fields], self.valid)

    @staticmethod
    def cat(parts: list["Segments"]) -> "Segments":
        """:return: The segments of ``parts`` side by side in each member's batch"""
        fields = ("obs", "actions", "next_obs", "valid", "deltas")
        present = [name for name in fields if getattr(parts[0], name) is not None]
        return Segments(**{name: th.cat([getattr(p, name) for p in parts], dim=1) for name in present})


def pack_rows(tensors: list[th.Tensor], valid: th.Tensor) -> tuple[tuple[th.Tensor, ...], th.Tensor | None]:
    """
    :param tensors: Tensors (K, batch, horizon, ...)
    :param valid: Step masks (K, batch, horizon)
    :return: Each tensor's valid rows per member, (K, n, ...), with n the most valid rows of a member, and the mask of
        the rows that exist (None if no member needed padding; padded rows repeat a member's first row)
    """
    n_models = valid.shape[0]
    counts = valid.flatten(1).sum(dim=1)
    n = int(counts.max())
    if bool((counts == n).all()):
        return tuple(t[valid].view(n_models, n, *t.shape[3:]) for t in tensors), None
    flat_valid = valid.flatten(1)
    order = th.argsort((~flat_valid).to(th.uint8), dim=1, stable=True)[:, :n]  # each member's valid rows first
    mask = th.arange(n, device=valid.device)[None, :] < counts[:, None]
    order = th.where(mask, order, order[:, :1])
    members = th.arange(n_models, device=valid.device)[:, None]
    return tuple(t.flatten(1, 2)[members, order] for t in tensors), mask


def real_segments(chunk: Generation, starts: th.Tensor, lengths: th.Tensor, horizon: int) -> Segments:
    """
    :param chunk: A generation of real data
    :param starts: Start indices, (K, batch)
    :param lengths: Lengths of the segments beginning there, (K, batch)
    :param horizon: Length of the segments (shorter ones are padded to it)
    :return: The real segments of ``chunk`` that begin at ``starts``, (K, batch, horizon, ...)
    """
    steps = th.arange(horizon, device=starts.device)
    index = (starts[..., None] + steps).clamp(max=len(chunk) - 1)
    return Segments(chunk.obs[index], chunk.actions[index], chunk.next_obs[index], steps < lengths[..., None])


def sample_actions(policy: BasePolicy, obs: th.Tensor) -> th.Tensor:
    """
    :return: a ~ pi(. | s) for a batch of float32 states. For SB3's diagonal-Gaussian actor-critic policies the
        Gaussian is sampled directly (mean + std * noise, the same law as ``get_distribution(obs).sample()``), which skips
        building and validating a ``torch.distributions.Normal`` at every rollout step
    """
    if isinstance(policy, ActorCriticPolicy) and isinstance(policy.action_dist, DiagGaussianDistribution):
        features = BasePolicy.extract_features(policy, obs, policy.pi_features_extractor)
        mean = policy.action_net(policy.mlp_extractor.forward_actor(features))
        std = policy.log_std.exp()  # type: ignore[operator]
        return mean + std * th.randn_like(mean)
    return policy.get_distribution(obs).sample()  # type: ignore[operator]  # any policy with a distribution


@th.no_grad()
def synthetic_rollouts(
    transition: GaussianTransition,
    policy: BasePolicy,
    start_obs: th.Tensor,
    lengths: th.Tensor,
    horizon: int,
    termination_fn: TerminationFn,
    action_low: th.Tensor,
    action_high: th.Tensor,
) -> Segments:
    """
    Roll the learned model out from real start states under a fixed policy, sampling s' ~ T_phi (Sec. "Sampling
    Technique for Transition Learning": N short trajectories from real initial states); member k of an ensemble rolls
    out from its own start states.

    :param transition: The Gaussian transition model
    :param policy: A queued policy pi_j (its std already clipped), acting stochastically
    :param start_obs: Real start states (K, batch, obs_dim)
    :param lengths: Lengths of the real segments beginning at the start states, (K, batch): step k exists if k < length
    :param horizon: Rollout length
    :param termination_fn: Batched termination function; steps after a terminal one are marked invalid
    :param action_low: Lower action bounds (actions are clipped as the env clips them)
    :param action_high: Upper action bounds
    :return: The synthetic segments (K, batch, horizon, ...), with the sampled normalised deltas
    """
    obs_seq, act_seq, next_seq, delta_seq, valid_seq = [], [], [], [], []
    obs = start_obs
    members_batch = start_obs.shape[:2]
    alive = th.ones(members_batch, dtype=th.bool, device=start_obs.device)
    if isinstance(policy, ActorCriticPolicy) and policy.use_sde:
        policy.reset_noise(members_batch.numel())  # gSDE: each rollout its own exploration matrix, held for its steps
    with parametrize.cached():  # the model does not change during a rollout: one spectral normalisation, not one a step
        for step in range(horizon):
            actions = sample_actions(policy, obs.flatten(0, 1).float())
            actions = th.clamp(actions, action_low, action_high).to(start_obs.dtype).view(*members_batch, -1)
            next_obs, delta = transition.sample(obs, actions)
            valid = alive & (step < lengths)
            obs_seq.append(obs)
            act_seq.append(actions)
            next_seq.append(next_obs)
            delta_seq.append(delta)
            valid_seq.append(valid)
            done = termination_fn(obs.flatten(0, 1), actions.flatten(0, 1), next_obs.flatten(0, 1))
            alive = alive & ~done.bool().view(members_batch)
            obs = next_obs
    stack = lambda seq: th.stack(seq, dim=2)  # noqa: E731
    return Segments(stack(obs_seq), stack(act_seq), stack(next_seq), stack(valid_seq), deltas=stack(delta_seq))
