"""
The model side of MIAgent: its construction, the policy queue Q_pi, the L2 fit after each real collection, the
model-imitation updates (Algorithm 1, lines 5 and 7-9) and the recovery rule of a non-finite update.
"""

import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_mi.data import Generation, RealTransitions
from sb3_mi.dynamics import Critic, GaussianTransition
from sb3_mi.dynamics.imitation import ModelImitation, mean_stats
from sb3_mi.dynamics.learned_fns import resolve_env_fns
from sb3_mi.env_fns import EnvFns
from sb3_mi.policies import policy_like, policy_state
from sb3_mi.recovery import Rollback
from sb3_mi.validation import check_env_fns, check_finite_stats


class MIModelLearning(BaseAlgorithm):
    """
    The policy queue and the updates of the transition model (and of the critic) of :class:`sb3_mi.MIAgent`. A base
    class of MIAgent only.
    """

    policy: ActorCriticPolicy
    observation_space: spaces.Box
    action_space: spaces.Box
    policy_queue: deque[dict[str, th.Tensor]]
    real_revert_pin: bool
    real_reference: dict[str, th.Tensor] | None
    real_reference_generation: int | None
    _queue_modules: list[ActorCriticPolicy]
    generation: int
    transition: GaussianTransition
    imitation: ModelImitation
    real_data: RealTransitions
    learned_fns: Any
    model_rollback: Rollback
    timings: dict[str, float]
    n_models: int
    n_l2_steps: int
    n_queue: int
    max_rollbacks: int
    env_id: str | None
    critic: Critic
    transition_kwargs: dict[str, Any]
    critic_kwargs: dict[str, Any]
    shared_critic: bool
    reward_fn: Any
    termination_fn: Any
    horizon: int
    model_batch_size: int
    eta: float
    delta: float
    lambda_gp: float
    model_loss: str
    model_learning_rate: float
    critic_learning_rate: float
    model_clip_range: float
    model_ppo_epochs: int
    model_normalize_advantage: bool
    model_max_grad_norm: float | None
    l2_data: str
    buffer_size: int

    def _setup_model_learning(self) -> EnvFns:
        """
        Build the model side: the Gaussian transition (an ensemble if ``n_models`` > 1), the WGAN critic, the learned
        reward/termination heads of an env without known ones, the model-imitation updates, the real data D and the
        recovery rule's last finite state.

        :return: The reward, termination and projection functions the dream is to use
        """
        self.transition = GaussianTransition(
            self.observation_space, self.action_space, **self.transition_kwargs, n_models=self.n_models
        ).to(self.device)
        self.transition.eval()
        n_critics = 0 if self.shared_critic or self.n_models == 1 else self.n_models
        self.critic = Critic(self.transition, **self.critic_kwargs, n_members=n_critics).to(self.device)
        env_fns, self.learned_fns = resolve_env_fns(self.env_id, self.reward_fn, self.termination_fn, self.transition)
        check_env_fns(env_fns.reward_fn, env_fns.termination_fn, self.observation_space, self.action_space)
        self.imitation = ModelImitation(
            self.transition,
            self.critic,
            env_fns.termination_fn,
            horizon=self.horizon,
            batch_size=self.model_batch_size,
            eta=self.eta,
            delta=self.delta,
            lambda_gp=self.lambda_gp,
            model_loss=self.model_loss,
            learning_rate=self.model_learning_rate,
            critic_learning_rate=self.critic_learning_rate,
            clip_range=self.model_clip_range,
            n_ppo_epochs=self.model_ppo_epochs,
            normalize_advantage=self.model_normalize_advantage,
            max_grad_norm=self.model_max_grad_norm,
            l2_data=self.l2_data,
        ).to(self.device)
        self.real_data = RealTransitions(self.buffer_size, self.device)
        learned = [self.learned_fns, self.learned_fns.optimizer] if self.learned_fns is not None else []
        imitation = self.imitation
        self.model_rollback = Rollback(
            self.transition, self.critic, imitation.value_net, imitation.transition_optimizer, imitation.critic_optimizer,
            imitation.value_optimizer, *learned, max_rollbacks=self.max_rollbacks,
        )  # fmt: skip
        self._queue_modules = []
        return env_fns

    def push_policy(self) -> None:
        """Algorithm 1, line 5: push a frozen copy of pi_theta into the queue Q_pi (the oldest drops out past q)."""
        self.policy_queue.append(policy_state(self.policy))
        self.generation += 1

    def queued_policies(self, states: Sequence[dict[str, th.Tensor]] | None = None) -> list[ActorCriticPolicy]:
        """
        :param states: Frozen policies (None: the queue Q_pi)
        :return: Them as policies, oldest first
        """
        states = self.policy_queue if states is None else states
        while len(self._queue_modules) < len(states):
            self._queue_modules.append(policy_like(self.policy))
        for module, state in zip(self._queue_modules, states, strict=False):
            module.load_state_dict(state)
            module.set_training_mode(False)
        return self._queue_modules[: len(states)]

    def matched_generations(self) -> tuple[list[Generation], list[ActorCriticPolicy]]:
        """
        :return: The generations of real data the model imitation matches, oldest first, and the policies that collected
            them: the last q and the queue Q_pi (Algorithm 1, line 8); with ``real_revert_pin`` the reference's
            generation in the oldest's place once later generations have pushed it out of the last q
        """
        states, chunks = list(self.policy_queue), self.real_data.last(len(self.policy_queue))
        pinned = self.real_reference_generation if self.real_revert_pin else None
        kept = [chunk for chunk in self.real_data.generations if chunk.index == pinned]
        if kept and len(chunks) == len(states) > 1 and all(chunk.index != pinned for chunk in chunks):
            assert self.real_reference is not None, "a reference generation has a reference policy"
            states[0], chunks[0] = self.real_reference, kept[0]
            self.logger.record("mi/pinned_generation", pinned)
        return chunks, self.queued_policies(states)

    def train_transition(self, n_updates: int) -> None:
        """
        Algorithm 1, lines 7-9: ``n_updates`` model-imitation updates of the transition and the critic on the real data
        of the last q generations and the queued policies (:meth:`matched_generations`: with ``real_revert_pin`` the
        reference's generation may take the oldest's place), and of the learned reward/termination heads, if any.

        :param n_updates: Number of updates (n_transition)
        """
        start = time.perf_counter()
        (chunks, policies), history = self.matched_generations(), []
        self.imitation.train()
        self.model_rollback.save()
        for _ in range(n_updates):
            stats = self.imitation.update(self.real_data, policies, chunks)
            if self.learned_fns is not None:
                stats.update(self.learned_fns.update(self.real_data))
            if self._kept(stats):
                history.append(stats)
        self.imitation.eval()
        for key, value in mean_stats(history).items():
            self.logger.record(f"mi/{key}", value)
        self.logger.record("mi/rollbacks", self.model_rollback.total)
        self.timings["model_imitation"] += time.perf_counter() - start

    def fit_transition(self) -> None:
        """
        Fit the transition's mean to the real data by the L2 term alone, ``n_l2_steps`` steps after each real collection
        (before the model-imitation updates refine it; not in the paper, see CHANGELOG.md). An ensemble first ranks its
        members by their error on the new collection, which none of them has been fitted on (the elites).
        """
        start = time.perf_counter()
        if self.n_models > 1:  # the new collection is held out from every member until now: it ranks the elites
            self.transition.member_error.copy_(self.imitation.heldout_error(self.real_data))
            self.logger.record("mi/heldout_l2_best", float(self.transition.member_error.min()))
            self.logger.record("mi/heldout_l2_worst", float(self.transition.member_error.max()))
        if self.n_l2_steps == 0:
            return
        self.imitation.train()
        self.model_rollback.save()
        fit = self.imitation.fit_l2(self.real_data, self.n_l2_steps, self.matched_generations()[0])  # l2_data decides
        if self._kept(fit):
            for key, value in fit.items():
                self.logger.record(f"mi/{key}", value)
        self.imitation.eval()
        self.timings["model_imitation"] += time.perf_counter() - start

    def _kept(self, stats: dict[str, float]) -> bool:
        """
        The recovery rule for one model update: kept if its statistics and the models' parameters are finite, else
        rolled back to the last finite state (the batch dropped).

        :param stats: The update's statistics
        :return: Whether the update was kept
        :raises FloatingPointError: After ``max_rollbacks`` rollbacks in a row, naming the part at fault
        """
        bad = sorted(key for key, value in stats.items() if not np.isfinite(value))
        if self.model_rollback.check(not bad, f"generation {self.generation}: {', '.join(bad)}" if bad else ""):
            return True
        if self.model_rollback.exhausted:
            check_finite_stats(stats, self.generation, self.max_rollbacks)
            raise FloatingPointError(
                f"The transition model's parameters became non-finite in {self.max_rollbacks} updates in a row at "
                f"generation {self.generation}: lower model_learning_rate / critic_learning_rate or eta."
            )
        return False
