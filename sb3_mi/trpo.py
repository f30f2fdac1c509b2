"""The TRPO that trains in the dream: sb3-contrib's TRPO plus the paper's entropy bonus and policy-std box."""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import TRPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import MaybeCallback
from torch import nn

from sb3_mi.recovery import Rollback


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
    :param max_rollbacks: A TRPO update that leaves non-finite parameters is rolled back to the last finite ones (counted in
        ``dream/policy_rollbacks``); only this many in a row stop training
    :param kwargs: The keyword arguments of ``sb3_contrib.TRPO``
    """

    action_space: spaces.Box
    observation_space: spaces.Box

    def __init__(
        self,
        *args,
        ent_coef: float = 0.0,
        sigma_min: float = 0.1,
        sigma_max: float = 0.3,
        max_rollbacks: int = 10,
        **kwargs,
    ) -> None:
        self.sigma_min, self.sigma_max, self.max_rollbacks = sigma_min, sigma_max, max_rollbacks
        super().__init__(*args, **kwargs)
        self.ent_coef = ent_coef

    def _setup_model(self) -> None:
        super()._setup_model()
        self.clip_std()
        self.rollback = Rollback(self.policy, self.policy.optimizer, max_rollbacks=self.max_rollbacks)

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
            entropy = self.policy.action_dist.entropy()
            assert entropy is not None, "the policy's distribution has an entropy (a diagonal Gaussian)"
            policy_objective = policy_objective + self.ent_coef * entropy.mean()
        return super()._compute_actor_grad(kl_div, policy_objective)

    def train(self) -> None:
        bad = []
        try:
            super().train()
        except ValueError:  # torch's distributions refuse the NaN parameters of a bad step (in the line search)
            if self.rollback.finite():
                raise
        if not self.rollback.check(fault=f"TRPO update {self._n_updates}"):
            bad = [name for name, param in self.policy.named_parameters() if not th.isfinite(param).all()]
        self.logger.record("dream/policy_rollbacks", self.rollback.total)
        if self.rollback.exhausted:
            raise FloatingPointError(
                f"The policy's parameters became non-finite in {self.max_rollbacks} TRPO updates in a row in the dream "
                f"(update {self._n_updates}; each rolled back, the last one's {bad}). Training stopped rather than "
                "continue on NaN: check the dream's rewards (reward_fn) or lower target_kl."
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
        self.rollback.save()  # the policy as it starts (after a load too) is the last finite one
        return super()._setup_learn(total_timesteps, callback, False, tb_log_name, progress_bar)
