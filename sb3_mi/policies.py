"""Copies of MIAgent's policy, and policy inputs normalised by the real states' statistics (``normalize_policy_obs``)."""

from typing import Any, TypeVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from sb3_mi.dynamics.normalizer import RunningNormalizer


def policy_state(policy: BasePolicy) -> dict[str, th.Tensor]:
    """:return: A frozen copy of the policy's parameters and buffers (its ``state_dict``, detached and cloned)"""
    return {k: v.detach().clone() for k, v in policy.state_dict().items()}


PolicyT = TypeVar("PolicyT", bound=BasePolicy)


def policy_like(policy: PolicyT) -> PolicyT:
    """
    :return: A new policy of the same class and constructor arguments, on the same device (to load a state into). Not a
        deepcopy: gSDE's sampled matrices hold the graph of log_std, which deepcopy refuses, and resampling them would
        change the live policy's noise. Its initialisation draws from a forked generator, so the run's random stream is
        the same with or without the copy.
    """
    with th.random.fork_rng(devices=[]):
        module = type(policy)(**policy._get_constructor_parameters())
    return module.to(policy.device)


class NormalizedFlattenExtractor(BaseFeaturesExtractor):
    """
    Flatten the observation, then standardise it, (x - mean) / std clipped to [-clip, clip], as ``VecNormalize`` does
    for the tuned zoo settings of TRPO and PPO on MuJoCo. The statistics are buffers, set from the real states'
    normaliser after each real collection (:func:`sync_policy_normalization`), so they are saved with the policy and each
    queued copy keeps the statistics it acted with. Until they are first set the extractor is the identity.

    :param observation_space: The (flat Box) observation space
    :param clip: Normalised inputs are clipped to [-clip, clip]
    """

    def __init__(self, observation_space: spaces.Space, clip: float = 10.0) -> None:
        dim = get_flattened_obs_dim(observation_space)
        super().__init__(observation_space, features_dim=dim)
        self.clip = clip
        self.mean: th.Tensor
        self.std: th.Tensor
        self.register_buffer("mean", th.zeros(dim))
        self.register_buffer("std", th.ones(dim))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return th.clamp((observations.flatten(1) - self.mean) / self.std, -self.clip, self.clip)


def sync_policy_normalization(policy: BasePolicy, normalizer: RunningNormalizer) -> None:
    """Copy the real states' running mean and std into every :class:`NormalizedFlattenExtractor` of ``policy``."""
    with th.no_grad():
        for extractor in (module for module in policy.modules() if isinstance(module, NormalizedFlattenExtractor)):
            extractor.mean.copy_(normalizer.mean.to(extractor.mean))
            extractor.std.copy_(normalizer.std.to(extractor.std))


def with_normalized_obs(policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """:return: ``policy_kwargs`` with the normalising features extractor (``MIAgent(normalize_policy_obs=True)``)"""
    if "features_extractor_class" in policy_kwargs:
        raise ValueError(
            "normalize_policy_obs=True brings its own features extractor (NormalizedFlattenExtractor): drop "
            "features_extractor_class from policy_kwargs, or set normalize_policy_obs=False"
        )
    return {**policy_kwargs, "features_extractor_class": NormalizedFlattenExtractor}
