"""The TRPO that trains in the dream: sb3-contrib's TRPO plus the paper's entropy bonus and policy-std box."""

from typing import Any

import numpy as np
import torch as th
from sb3_contrib import TRPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import MaybeCallback
from torch import nn


class MITRPO(TRPO):
    """
    sb3-contrib TRPO with two additions from the paper:

    - an entropy bonus ``ent_coef * H(pi)`` in the surrogate whose gradient sets the search direction ("entropy
      regularization" of the paper's hyperparameter table; TRPO in sb3-contrib has none). The line search still
      accepts a step on the plain surrogate, as in sb3-contrib.
    - the policy's std is kept in [sigma_min, sigma_max] (times the action half-range, so the paper's values hold for
      [-1, 1] actions) by projecting ``log_std`` after every update (appendix, "Implementation Details").

    The dream env has no start states before the first real collection, and ModelImitationCallback resets it after
    every model update, so ``learn`` never resets it itself.

    :param ent_coef: Entropy coefficient
    :param sigma_min: Lower bound of the policy std (in units of the action half-range)
    :param sigma_max: Upper bound of the policy std (in units of the action half-range)
    :param kwargs: The keyword arguments of ``sb3_contrib.TRPO``
    """

    def __init__(self, *args, ent_coef: float = 0.0, sigma_min: float = 0.1, sigma_max: float = 0.3, **kwargs) -> None:
        self.sigma_min, self.sigma_max = sigma_min, sigma_max
        super().__init__(*args, **kwargs)
        self.ent_coef = ent_coef

    def _setup_model(self) -> None:
        super()._setup_model()
        self.clip_std()

    def clip_std(self) -> None:
        """Project the policy's state-independent ``log_std`` onto [log sigma_min, log sigma_max] (scaled)."""
        log_std = getattr(self.policy, "log_std", None)
        if not isinstance(log_std, nn.Parameter):
            return
        half_range = th.as_tensor((self.action_space.high - self.action_space.low) / 2, dtype=log_std.dtype)
        low, high = th.log(self.sigma_min * half_range), th.log(self.sigma_max * half_range)
        with th.no_grad():
            log_std.copy_(th.clamp(log_std, low, high))

    def _compute_actor_grad(self, kl_div: th.Tensor, policy_objective: th.Tensor) -> Any:
        # sb3-contrib's train() built the current distribution through self.policy.get_distribution, which keeps it
        # in self.policy.action_dist: its entropy carries the graph of this batch.
        if self.ent_coef != 0.0:
            policy_objective = policy_objective + self.ent_coef * self.policy.action_dist.entropy().mean()
        return super()._compute_actor_grad(kl_div, policy_objective)

    def train(self) -> None:
        super().train()
        bad = [name for name, param in self.policy.named_parameters() if not th.isfinite(param).all()]
        if bad:
            raise FloatingPointError(
                f"The policy's parameters {bad} became non-finite in TRPO update {self._n_updates} in the dream. Training "
                "stopped rather than continue on NaN: check the dream's rewards (reward_fn) or lower target_kl."
            )
        self.clip_std()

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        if self._last_obs is None:
            # Placeholder until ModelImitationCallback resets the dream from real start states (before any rollout).
            self._last_obs = np.zeros((self.n_envs, *self.observation_space.shape), dtype=self.observation_space.dtype)
            self._last_episode_starts = np.ones(self.n_envs, dtype=bool)
        return super()._setup_learn(total_timesteps, callback, False, tb_log_name, progress_bar)
