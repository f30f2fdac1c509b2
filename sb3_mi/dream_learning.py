"""
The policy side of MIAgent's generations: the dream it trains in (Algorithm 1, lines 10-12), built over the
transition model, reset after each model update, checked by ME-TRPO's policy validation, and the generation's logs.
"""

import sys
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_mi.data import RealTransitions
from sb3_mi.dream import DreamDynamics, DreamEnv, DreamVecEnv, pessimistic_halt_reward
from sb3_mi.dynamics import GaussianTransition
from sb3_mi.policies import sync_policy_normalization, with_normalized_obs
from sb3_mi.policy_validation import PolicyValidation
from sb3_mi.trpo import MITRPO


def standard_error(returns: np.ndarray) -> float:
    """:return: The standard error of the mean of ``returns`` (sample std / sqrt(n)); 0 for fewer than two returns"""
    return float(np.std(returns, ddof=1) / np.sqrt(len(returns))) if len(returns) > 1 else 0.0


def revert_bar(reference: float, reference_se: float, se: float, tolerance: float, noise: float) -> float:
    """
    The score under which ``real_revert_tolerance`` puts the policy back (not in the paper):
    ``reference - tolerance * abs(reference) - noise * sqrt(reference_se ** 2 + se ** 2)``.

    :param reference: The reference policy's score (the mean return of its collection's whole episodes)
    :param reference_se: The standard error of that score
    :param se: The standard error of the new policy's score
    :param tolerance: ``real_revert_tolerance``: the drop allowed, a fraction of abs(reference)
    :param noise: ``real_revert_noise``: the drop allowed beyond it, in standard errors of the two scores' difference
    :return: The bar
    """
    return reference - tolerance * abs(reference) - noise * float(np.hypot(reference_se, se))


class MIDreamLearning(BaseAlgorithm):
    """
    The dream of :class:`sb3_mi.MIAgent` (its :class:`DreamDynamics`, :class:`DreamVecEnv` and the inner TRPO that
    trains the policy in it) and the generation's logs. A base class of MIAgent only.
    """

    policy: ActorCriticPolicy
    observation_space: spaces.Box  # MIAgent's validate_spaces refuses any other
    action_space: spaces.Box
    transition: GaussianTransition
    real_data: RealTransitions
    generation: int
    timings: dict[str, float]
    trpo_kwargs: dict[str, Any]
    gamma_schedule: dict[int, float] | None
    n_models: int
    n_dream_envs: int
    dream_horizon: int
    dream_initial_fraction: float
    normalize_policy_obs: bool
    dream_reward_rms: RunningMeanStd | None
    state_clip: float | None
    clip_truncates: bool
    clip_terminates: bool
    dream_member: str
    n_elites: int | None
    disagreement_penalty: float
    disagreement_truncate: float | None
    disagreement_halt: float | None
    policy_validation: bool
    validation_freq: int
    validation_ratio: float
    validation_revert: bool
    keep_best_policy: bool
    keep_generation_start: bool
    validation_starts: int | None
    ent_coef: float
    sigma_min: float
    sigma_max: float
    max_rollbacks: int
    policy_reset_every: int
    real_revert_tolerance: float | None
    real_returns: np.ndarray
    real_reference: dict[str, th.Tensor] | None
    real_reference_return: float | None
    real_reference_se: float
    real_revert_noise: float
    n_real_reverts: int
    policy_queue: deque[dict[str, th.Tensor]]
    real_revert_shrink: float
    real_revert_last: bool
    real_revert_after_gain: bool
    real_revert_pin: bool
    real_reference_generation: int | None
    real_first_return: float | None
    real_gained: bool
    real_score_episodes: int
    real_check_pending: bool
    n_policy: int
    real_n_policy: int | None

    def _setup_dream(
        self,
        reward_fn: Callable[..., th.Tensor],
        termination_fn: Callable[..., th.Tensor],
        project_fn: Callable[[th.Tensor], th.Tensor] | None = None,
    ) -> None:
        """
        Build the dream over ``self.transition`` and the inner TRPO whose policy is the agent's.

        :param reward_fn: Batched reward r(s, a, s') of the dream
        :param termination_fn: Batched termination (s, a, s') of the dream
        :param project_fn: Projection of the dream's states onto the env's possible observations (None: off)
        """
        self.dynamics = DreamDynamics(
            self.transition,
            self.real_data.all_obs,
            reward_fn,
            termination_fn,
            self.action_space,
            self.observation_space,
            self.state_clip,
            self.real_data.initial_obs,
            self.dream_initial_fraction,
            self.clip_truncates,
            self._halt_reward(),
            self.dream_member,
            self.n_elites,
            self.disagreement_penalty,
            self.disagreement_truncate,
            self.disagreement_halt,
            box_halts=self.clip_terminates,
            project_fn=project_fn,
        )
        self.dream_env = DreamVecEnv(
            self.dynamics, self.n_dream_envs, self.observation_space, self.action_space, self.dream_horizon, self.seed
        )
        trpo_env: VecEnv = self.dream_env
        if self.dream_reward_rms is not None:  # normalize_dream_reward
            trpo_env = VecNormalize(self.dream_env, norm_obs=False, norm_reward=True, gamma=self.trpo_kwargs["gamma"])
            trpo_env.ret_rms = self.dream_reward_rms
        self.trpo = MITRPO(
            self.policy_class,
            trpo_env,
            learning_rate=self.learning_rate,
            ent_coef=self.ent_coef,
            sigma_min=self.sigma_min,
            sigma_max=self.sigma_max,
            max_rollbacks=self.max_rollbacks,
            policy_kwargs=with_normalized_obs(self.policy_kwargs) if self.normalize_policy_obs else self.policy_kwargs,
            seed=self.seed,
            device=self.device,
            **self.trpo_kwargs,
        )
        self.policy = self.trpo.policy
        self.validation = None
        if self.policy_validation or self.keep_best_policy:
            self.validation = PolicyValidation(
                self.dynamics, self.validation_freq, self.validation_ratio, self.validation_starts or self.n_dream_envs,
                self.dream_horizon, self.trpo_kwargs["gamma"], self.seed, self.validation_revert,
                stop=self.policy_validation, keep_best=self.keep_best_policy,
                keep_generation_start=self.keep_generation_start,
            )  # fmt: skip

    def _halt_reward(self) -> Callable[[], float] | None:
        """:return: With ``clip_terminates`` or ``disagreement_halt``, the reward of a halted dream step; else None"""
        if not self.clip_terminates and self.disagreement_halt is None:
            return None
        return pessimistic_halt_reward(self.real_data.worst_reward, self.trpo_kwargs["gamma"], self.dream_horizon)

    def apply_gamma_schedule(self) -> None:
        """
        ``gamma_schedule`` (not in the paper): from here on the dream's TRPO, its value targets (GAE), its reward
        normaliser, policy validation and the reward of a halted dream step discount by the schedule's latest discount
        at ``num_timesteps`` real steps (before its first step: ``gamma``). Called once a generation's data are in.
        """
        schedule = {int(step): gamma for step, gamma in (self.gamma_schedule or {}).items()}  # a saved zip's keys: strings
        reached = [step for step in schedule if step <= self.num_timesteps]
        if reached:
            gamma = self.trpo_kwargs["gamma"] = schedule[max(reached)]
            self.trpo.gamma = self.trpo.rollout_buffer.gamma = gamma
            if isinstance(self.trpo.env, VecNormalize):  # normalize_dream_reward's discounted returns
                self.trpo.env.gamma = gamma
            if self.validation is not None:
                self.validation.gamma = gamma
            self.dynamics.halt_reward = self._halt_reward()
        self.logger.record("dream/gamma", self.trpo_kwargs["gamma"])

    def sync_policy_normalization(self) -> None:
        """With ``normalize_policy_obs``: the policy reads states standardised by the statistics of all real data so far."""
        if self.normalize_policy_obs:
            sync_policy_normalization(self.policy, self.transition.obs_normalizer)

    def reset_policy(self) -> bool:
        """
        ``policy_reset_every``: in a generation that is due, a new initialisation of the policy and its value net, in
        place (every reference to the policy stays valid), its optimiser's state cleared and its std projected into the
        box (at ``sigma_max``). Called once the generation's real data are collected and its policy queued.

        :return: Whether the policy was reset
        """
        every = self.policy_reset_every
        if every == 0:
            return False
        due = self.generation > 1 and (self.generation - 1) % every == 0
        self.logger.record("dream/policy_reset", int(due))
        if due:
            self._new_policy()
        return due

    def _new_policy(self) -> None:
        """A new initialisation of the policy and its value net, in place; optimiser state cleared, its std in the box."""
        fresh = type(self.policy)(**self.policy._get_constructor_parameters()).to(self.device)
        self._load_policy(fresh.state_dict())
        self.trpo.clip_std()

    def _init_real_revert(
        self, tolerance: float | None, shrink: float, noise: float, last: bool, after_gain: bool, pin: bool
    ) -> None:
        """The settings of ``real_revert_tolerance`` and its options (MIAgent's parameters), and their state."""
        self.real_revert_tolerance, self.real_revert_shrink, self.real_revert_noise = tolerance, shrink, noise
        self.real_revert_pin = pin  # real_reference_generation: the index of the reference's real data
        self.real_revert_last, self.real_check_pending = last, False  # True: learn ended on an untrained collection
        self.real_revert_after_gain = after_gain
        self.real_returns = np.empty(0)  # the whole episodes' returns of the last real collection
        self.n_real_reverts = 0
        self._forget_real_reference()

    def _forget_real_reference(self) -> None:
        """No reference policy (``real_revert_tolerance``'s next score sets one), no first score, the full ``n_policy``."""
        self.real_reference = None  # the reference policy (its parameters), its score and standard error
        self.real_reference_return, self.real_reference_se, self.real_reference_generation = None, 0.0, None
        self.real_first_return, self.real_gained = None, False  # real_revert_after_gain: the first score, beaten yet
        self.real_n_policy = None  # None: n_policy

    def revert_on_real_drop(self) -> bool:
        """
        ``real_revert_tolerance``: score the policy that collected the generation's real data by the mean return of the
        collection's whole episodes (``real_returns``). Below the reference's score (the last policy that was not
        reverted) by more than ``real_revert_tolerance`` x abs(that score) and ``real_revert_noise`` standard errors of
        the two scores' difference (:func:`revert_bar`), the policy goes back to the reference's parameters (value net
        included, the optimiser's state cleared) before it trains in the generation's dreams; otherwise it becomes the
        reference (and its generation the one ``real_revert_pin`` keeps matched). With ``real_revert_shrink`` < 1 the
        generation's TRPO iterations an epoch (``policy_iterations``) are multiplied by it after a revert and divided
        by it after a pass (at least 1, at most ``n_policy``). With ``real_revert_after_gain`` no policy is reverted
        (each becomes the reference) until one has scored above the first scored policy. A collection without a whole
        episode is not scored. Called once the generation's real data are collected and its policy queued (the queue
        keeps the policy that collected them).

        :return: Whether the policy was reverted
        """
        if self.real_revert_tolerance is None or len(self.real_returns) == 0:
            return False
        score, se = float(np.mean(self.real_returns)), standard_error(self.real_returns)
        reference = self.real_reference_return
        first = self.real_first_return = score if self.real_first_return is None else self.real_first_return
        self.real_gained = self.real_gained or score > first
        armed = self.real_gained or not self.real_revert_after_gain  # real_revert_after_gain: reverts guard a gain
        bar = None
        if reference is not None and armed:
            bar = revert_bar(reference, self.real_reference_se, se, self.real_revert_tolerance, self.real_revert_noise)
            self.logger.record("real/revert_bar", bar)
        reverted = bar is not None and score < bar
        if reverted:
            assert self.real_reference is not None
            self._load_policy(self.real_reference)
            self.n_real_reverts += 1
        else:  # the queue's newest entry is this policy's frozen copy (push_policy ran just before): no second copy
            self.real_reference, self.real_reference_return = self.policy_queue[-1], score
            self.real_reference_se, self.real_reference_generation = se, self.generation - 1  # the data it collected
            reference = score
        if self.real_revert_shrink < 1.0:  # the dream's step: shorter after a revert, longer (up to n_policy) after a pass
            factor = self.real_revert_shrink if reverted else 1.0 / self.real_revert_shrink
            self.real_n_policy = int(min(self.n_policy, max(1, round(self.policy_iterations * factor))))
            self.logger.record("real/policy_iterations", self.policy_iterations)
        self.logger.record("real/generation_return", score)
        self.logger.record("real/reference_return", reference)
        self.logger.record("real/reverts", self.n_real_reverts)
        if self.real_revert_after_gain:
            self.logger.record("real/revert_armed", int(armed))
        return reverted

    @property
    def policy_iterations(self) -> int:
        """:return: TRPO iterations an epoch in this generation: ``n_policy`` (fewer after reverts: ``real_revert_shrink``)"""
        return self.n_policy if self.real_n_policy is None else self.real_n_policy

    def _load_policy(self, state: dict[str, th.Tensor]) -> None:
        """Put ``state`` into the policy in place (every reference to it stays valid) and clear its optimiser's state."""
        self.policy.load_state_dict(state)
        self.policy.optimizer.state.clear()

    def reset_dream(self, new_generation: bool = False) -> None:
        """
        Start fresh dream episodes from real states, so the policy's next rollouts come from the current model.

        :param new_generation: This is the first epoch of a generation (the policy is the one that collected its data)
        """
        trpo_env = self.trpo.get_env()  # the dream, or normalize_dream_reward's VecNormalize over it (its returns restart)
        assert trpo_env is not None
        start_obs = trpo_env.reset()
        assert isinstance(start_obs, np.ndarray)
        self.trpo._last_obs = start_obs
        self.trpo._last_episode_starts = np.ones(self.dream_env.num_envs, dtype=bool)
        if self.n_models > 1:  # the unit of the disagreement thresholds, for the model just updated
            obs, actions, _ = self.real_data.sample_transitions(min(2000, len(self.real_data)))
            self.dynamics.measure_disagreement(obs, actions)  # logged by dump_logs (a loaded agent has no logger yet)
        if self.validation is not None:
            self.validation.begin(self.policy, new_generation)

    def validation_stops(self, iteration: int, end: bool = False) -> bool:
        """
        :param iteration: TRPO iterations done in the dream of the current epoch
        :param end: The epoch's TRPO iterations are all done (``validation_revert`` checks the epoch's last policy)
        :return: Whether ``policy_validation`` skips the epoch's remaining TRPO iterations now
        """
        if self.validation is None or not self.validation.stops(self.policy, iteration, end):
            return False
        self.logger.record("dream/validation_stops", self.validation.n_stops)
        return True

    def make_dream_env(self, max_episode_steps: int | None = None) -> DreamEnv:
        """
        :param max_episode_steps: Dream horizon (default: ``dream_horizon``)
        :return: A single gymnasium env over the learned model, for any SB3 algorithm or the env checkers
        """
        return DreamEnv(self.dynamics, self.observation_space, self.action_space, max_episode_steps or self.dream_horizon)

    def dump_logs(self) -> None:
        """Write the generation's logs: real and dream returns, timings, and everything recorded since the last dump."""
        elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        if self.ep_info_buffer:
            self.logger.record("rollout/ep_rew_mean", safe_mean([ep["r"] for ep in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([ep["l"] for ep in self.ep_info_buffer]))
        if self.dream_env.episode_returns:
            self.logger.record("dream/ep_rew_mean", safe_mean(list(self.dream_env.episode_returns)))
            self.logger.record("dream/ep_len_mean", safe_mean(list(self.dream_env.episode_lengths)))
        self.logger.record("dream/clipped_states", self.dynamics.n_clipped)
        self.logger.record("dream/left_data_box", self.dynamics.n_left_data)
        self.logger.record("dream/halted_steps", self.dynamics.n_halted)
        if self.n_models > 1:
            self.logger.record("dream/disagreement_on_data", self.dynamics.data_disagreement)
        if (disagreement := self.dynamics.pop_disagreement()) is not None:
            self.logger.record("dream/disagreement", disagreement)
        if self.validation is not None:
            self.logger.record("dream/validation_stops", self.validation.n_stops)
            self.logger.record("dream/validation_improved", self.validation.last_improved)
            if self.validation_revert:
                self.logger.record("dream/validation_reverts", self.validation.n_reverts)
            if self.keep_best_policy:
                self.logger.record("dream/kept_best", self.validation.n_kept)
                self.logger.record("dream/best_return", self.validation.best_return)
            if self.keep_generation_start:
                self.logger.record("dream/generation_start_best", self.validation.n_generation_start_best)
        self.logger.record("mi/generation", self.generation)
        self.logger.record("time/fps", int((self.num_timesteps - self._num_timesteps_at_start) / elapsed))
        self.logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.record("time/dream_timesteps", self.trpo.num_timesteps, exclude="tensorboard")
        for key, seconds in self.timings.items():
            self.logger.record(f"time/{key}_s", round(seconds, 2))
        self.logger.record("time/dream_policy_s", round(elapsed - sum(self.timings.values()), 2))
        self.logger.dump(step=self.num_timesteps)
