"""
The "dream": the learned transition exposed as environments. :class:`DreamVecEnv` steps all its envs in one batched
torch call (the inner TRPO trains in it); :class:`DreamEnv` is a single gymnasium env over the same model, for the env
checkers and for any other SB3 algorithm. Both step on the model's MEAN, as the paper trains the policy.
"""

from collections import deque
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from sb3_mi.dynamics.transition import GaussianTransition

RewardFn = Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]
TerminationFn = Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]


class DreamDynamics:
    """
    What both dream envs share: start states from real data, and one batched step s' = s + sigma_n * mu_phi(s, a)
    with reward and termination from batched functions of (s, a, s').

    :param transition: The learned transition model
    :param start_states: A callable giving the current real states to start episodes from, shape (n, obs_dim)
    :param reward_fn: Batched reward r(s, a, s') -> (batch,)
    :param termination_fn: Batched termination (s, a, s') -> (batch,) bool
    :param action_space: The real env's action space (actions are clipped to it)
    :param observation_space: The real env's observation space (dream states are clipped to its bounds)
    :param state_clip: Dream states are also clipped to [min - c * range, max + c * range] of the real start states, so a
        model that runs away cannot feed the policy unbounded values; None disables this second clip
    :param initial_states: A callable giving the real states that began an episode
    :param initial_fraction: Fraction of dream episodes started from those initial states rather than from any real
        state (tasks whose hard part is the start, like Pendulum's swing-up, see too few of them among all states)
    :param clip_truncates: A dream episode whose state had to be clipped ends there, truncated (the policy's value
        bootstraps from the clipped state): a model that has run away from the data stops feeding the policy returns
        it never saw in the real env. False: the episode goes on from the clipped state
    :param halt_reward: If given (and ``box_halts``), a dream step that leaves the box of the real data (beyond the
        ``state_clip`` margin; the observation space's own bounds do not count) ends the episode as a termination, and
        its reward is ``halt_reward()`` instead of the reward function's: a pessimistic value of a state the model knows
        nothing about (see :func:`pessimistic_halt_reward`), so the policy gains nothing by driving the model off its data
    :param dream_member: How a step uses the members of an ensemble transition (K > 1): ``"random"``, a member drawn
        per env per step (ME-TRPO, MBPO); ``"mean"``, the members' mean; ``"elite"``, a member drawn from the
        ``n_elites`` with the lowest held-out l2 error (MBPO)
    :param n_elites: Members drawn from with ``dream_member="elite"``
    :param disagreement_penalty: lambda of MOPO (Yu et al., 2020): the reward of a step is lowered by lambda times the
        members' disagreement about its next state (see ``disagreement``); 0: off
    :param disagreement_truncate: A dream episode whose step the members disagree about by more than this many times
        ``data_disagreement`` ends there, truncated; None: off
    :param disagreement_halt: With ``halt_reward``, a step the members disagree about by more than this many times
        ``data_disagreement`` ends the episode as a termination with the halt reward (MOReL's unknown state-action
        detector, Kidambi et al. 2020, whose threshold is also set from the disagreement on the data); None: off
    :param box_halts: With ``halt_reward``, leaving the data's box halts (False: only the disagreement does)
    :param project_fn: Maps each (clipped) next state onto the observations the env can produce (the registered
        ``project_fn`` of :func:`sb3_mi.env_fns.register_env_fns`: Pendulum's (cos, sin) onto the unit circle); None: off
    """

    def __init__(
        self,
        transition: GaussianTransition,
        start_states: Callable[[], th.Tensor],
        reward_fn: RewardFn,
        termination_fn: TerminationFn,
        action_space: spaces.Box,
        observation_space: spaces.Box,
        state_clip: float | None = 1.0,
        initial_states: Callable[[], th.Tensor] | None = None,
        initial_fraction: float = 0.0,
        clip_truncates: bool = False,
        halt_reward: Callable[[], float] | None = None,
        dream_member: str = "random",
        n_elites: int | None = None,
        disagreement_penalty: float = 0.0,
        disagreement_truncate: float | None = None,
        disagreement_halt: float | None = None,
        box_halts: bool = True,
        project_fn: Callable[[th.Tensor], th.Tensor] | None = None,
    ) -> None:
        self.transition, self.start_states, self.project_fn = transition, start_states, project_fn
        self.dream_member, self.n_elites = dream_member, n_elites or transition.n_models
        self.disagreement_penalty, self.disagreement_truncate = disagreement_penalty, disagreement_truncate
        self.disagreement_halt, self.box_halts = disagreement_halt, box_halts
        self.data_disagreement = 1.0  # the members' mean disagreement on real transitions (see ``measure_disagreement``)
        self.disagreement_sum, self.n_steps = 0.0, 0  # for the mean disagreement since the last ``pop_disagreement``
        self.clip_truncates, self.halt_reward = clip_truncates, halt_reward
        self.initial_states, self.initial_fraction = initial_states, initial_fraction
        self.obs_low = th.as_tensor(observation_space.low, dtype=th.float64)
        self.obs_high = th.as_tensor(observation_space.high, dtype=th.float64)
        self.reward_fn, self.termination_fn = reward_fn, termination_fn
        self.action_low = th.as_tensor(action_space.low)
        self.action_high = th.as_tensor(action_space.high)
        self.state_clip = state_clip
        self._bounds_for: th.Tensor | None = None
        self._bounds: tuple[th.Tensor, th.Tensor] | None = None
        self._data_bounded: tuple[th.Tensor, th.Tensor] | None = None  # which bounds are the data's, not the space's
        self.n_clipped = 0  # dream steps whose next state had to be clipped
        self.n_left_data = 0  # of them, those clipped at a bound of the data's box (not only at the space's own bounds)
        self.n_clipped_dims = th.zeros(observation_space.shape[0], dtype=th.long)  # of them, per state dimension
        self.n_halted = 0  # dream steps that left the data's box and ended their episode (with ``halt_reward``)

    def draw_start_states(self, rng: np.random.Generator, n: int) -> th.Tensor:
        """:return: ``n`` real states drawn uniformly with ``rng``"""
        states = self.start_states()
        if len(states) == 0:
            raise RuntimeError(
                "The dream env has no start states: it starts its episodes from real states, and no real data has "
                "been collected yet. Collect real transitions first (MIAgent.learn does so before dreaming)."
            )
        drawn = states[th.as_tensor(rng.integers(len(states), size=n))]
        if self.initial_fraction > 0 and self.initial_states is not None and len(initial := self.initial_states()) > 0:
            use = th.as_tensor(rng.random(n) < self.initial_fraction)
            drawn[use] = initial[th.as_tensor(rng.integers(len(initial), size=int(use.sum())))].to(drawn.dtype)
        return drawn

    def state_bounds(self, dtype: th.dtype = th.float64) -> tuple[th.Tensor, th.Tensor]:
        """:return: The box dream states are clipped to (in ``dtype``): the observation space, narrowed by ``state_clip``"""
        states = self.start_states()
        if self._bounds is None or self._bounds_for is not states or self._bounds[0].dtype != dtype:
            low, high = self.obs_low, self.obs_high
            self._data_bounded = (th.zeros_like(low, dtype=th.bool), th.zeros_like(high, dtype=th.bool))
            if self.state_clip is not None:
                data_low, data_high = states.min(dim=0).values.double(), states.max(dim=0).values.double()
                margin = self.state_clip * (data_high - data_low)
                self._data_bounded = (data_low - margin > low, data_high + margin < high)
                low, high = th.max(low, data_low - margin), th.min(high, data_high + margin)
            self._bounds, self._bounds_for = (low.to(dtype), high.to(dtype)), states
        return self._bounds

    def disagreement(self, members: th.Tensor) -> th.Tensor:
        """:return: The members' disagreement about each next state, (batch,) (see :func:`member_disagreement`)"""
        return member_disagreement(self.transition, members)

    def choose_member(self, members: th.Tensor, rng: np.random.Generator) -> th.Tensor:
        """:return: The next states that ``dream_member`` makes of every member's, (K, batch, obs_dim) -> (batch, obs_dim)"""
        if self.dream_member == "mean":
            return members.mean(dim=0)
        pool = self.transition.elites(self.n_elites) if self.dream_member == "elite" else th.arange(len(members))
        drawn = pool[th.as_tensor(rng.integers(len(pool), size=members.shape[1]))]
        return members[drawn, th.arange(members.shape[1])]

    @th.no_grad()
    def measure_disagreement(self, obs: th.Tensor, actions: th.Tensor) -> float:
        """
        Set ``data_disagreement``, the unit of ``disagreement_truncate`` and ``disagreement_halt``: the members' mean
        disagreement on real transitions (call it after each model update).

        :param obs: Real states
        :param actions: Their real actions
        :return: The new ``data_disagreement``
        """
        self.data_disagreement = float(self.disagreement(self.transition.member_means(obs, actions)).mean())
        return self.data_disagreement

    def pop_disagreement(self) -> float | None:
        """:return: The mean disagreement of the dream steps since the last call (None for a single model or no step)"""
        mean = self.disagreement_sum / self.n_steps if self.n_steps else None
        self.disagreement_sum, self.n_steps = 0.0, 0
        return mean

    @th.no_grad()
    def step(
        self, obs: th.Tensor, actions: th.Tensor, rng: np.random.Generator | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """
        One batched dream step.

        :param obs: Current states (batch, obs_dim)
        :param actions: Actions (batch, act_dim), clipped here to the action space
        :param rng: Generator of the members drawn (``dream_member`` "random" or "elite"; a fresh one if None)
        :return: Next states, rewards (float32), terminations (bool, halts included) and truncations by the clip or the
            disagreement (bool; all False unless ``clip_truncates`` or ``disagreement_truncate``)
        """
        actions = th.clamp(actions.to(self.action_low.dtype), self.action_low, self.action_high).to(obs.dtype)
        disagreement = None
        if self.transition.n_models == 1:
            next_obs = self.transition.predict_mean(obs, actions)
        else:  # one batched forward of every member
            members = self.transition.member_means(obs, actions)
            disagreement = self.disagreement(members)
            self.disagreement_sum += float(disagreement.sum())
            self.n_steps += len(disagreement)
            next_obs = self.choose_member(members, rng if rng is not None else np.random.default_rng())
        low, high = self.state_bounds(obs.dtype)
        clipped = th.clamp(next_obs, low, high)
        dims_clipped = clipped != next_obs
        was_clipped = dims_clipped.any(dim=-1)
        n_clipped = int(was_clipped.sum())
        left_data = th.zeros_like(was_clipped)
        if n_clipped:  # which clips were at the data's box, not only at the space's own bounds
            assert self._data_bounded is not None
            below, above = dims_clipped & (clipped == low), dims_clipped & (clipped == high)
            left_data = ((below & self._data_bounded[0]) | (above & self._data_bounded[1])).any(dim=-1)
        self.n_clipped += n_clipped
        self.n_left_data += int(left_data.sum())
        self.n_clipped_dims += dims_clipped.sum(dim=0)
        next_obs = clipped if self.project_fn is None else self.project_fn(clipped)
        rewards = self.reward_fn(obs, actions, next_obs).reshape(-1).float()
        terminated = self.termination_fn(obs, actions, next_obs).reshape(-1).bool()
        halted = th.zeros_like(terminated)
        if self.halt_reward is not None and self.box_halts and self.state_clip is not None:
            halted = left_data
        if self.halt_reward is not None and disagreement is not None and self.disagreement_halt is not None:
            halted = halted | (disagreement > self.disagreement_halt * self.data_disagreement)  # MOReL's detector
        if self.halt_reward is not None:
            self.n_halted += int(halted.sum())
            rewards = th.where(halted, th.as_tensor(self.halt_reward(), dtype=rewards.dtype), rewards)
            terminated = terminated | halted
        cut = was_clipped & ~terminated if self.clip_truncates else th.zeros_like(terminated)
        if disagreement is not None:
            rewards = rewards - self.disagreement_penalty * disagreement.float()
            if self.disagreement_truncate is not None:
                cut = cut | ((disagreement > self.disagreement_truncate * self.data_disagreement) & ~terminated)
        return next_obs, rewards, terminated, cut


def member_disagreement(transition: GaussianTransition, members: th.Tensor) -> th.Tensor:
    """
    :param transition: An ensemble transition
    :param members: Every member's next states, (K, batch, obs_dim)
    :return: The members' disagreement about each next state: the std across members, in units of the real states' std,
        averaged over the state dims, (batch,)
    """
    std = transition.obs_normalizer.std.to(members.dtype)
    return (members.std(dim=0) / std).mean(dim=-1)


def pessimistic_halt_reward(worst_reward: Callable[[], float], gamma: float, horizon: int) -> Callable[[], float]:
    """
    The reward of a dream step that leaves the real data's box (:class:`DreamDynamics`, ``halt_reward``): the return of
    receiving the worst real reward seen, ``min(0, r_min)``, at every one of the at most ``horizon`` remaining steps,
    ``min(0, r_min) * (1 - gamma^horizon) / (1 - gamma)``. It bounds from below what the real env could give from a
    state the model has no data for (the HALT state of MOReL, Kidambi et al. 2020, with its penalty set from the
    data). For rewards that are never negative it is 0: the halt is an ordinary termination, the loss of all future
    reward.

    :param worst_reward: A callable giving the lowest reward of the real data so far
    :param gamma: The policy's discount factor
    :param horizon: The dream's episode length
    :return: A callable giving the halt reward for the current data
    """
    steps = horizon if gamma == 1.0 else (1.0 - gamma**horizon) / (1.0 - gamma)
    return lambda: min(0.0, worst_reward()) * steps


class DreamVecEnv(VecEnv):
    """
    A VecEnv of ``num_envs`` dream episodes stepped together: one batched forward of the transition per ``step``.
    Episodes start from real states and are cut after ``max_episode_steps`` dream steps (reported the SB3 way:
    ``terminal_observation`` and ``TimeLimit.truncated`` in the infos). Infos carry no Monitor "episode" key, so dream
    returns never mix with the real ``rollout/ep_rew_mean``; they are kept in ``episode_returns``.

    :param dynamics: The shared dream dynamics
    :param num_envs: Number of dream episodes run side by side
    :param observation_space: The real env's observation space (the dream's equals it exactly)
    :param action_space: The real env's action space
    :param max_episode_steps: Dream horizon of the policy's episodes
    :param seed: Seed of the start-state draws
    """

    render_mode = None  # nothing to render: the dream has no simulator

    def __init__(
        self,
        dynamics: DreamDynamics,
        num_envs: int,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        max_episode_steps: int = 200,
        seed: int | None = None,
    ) -> None:
        super().__init__(num_envs, observation_space, action_space)
        self.dynamics, self.max_episode_steps = dynamics, max_episode_steps
        self.rng = np.random.default_rng(seed)
        self.dtype = th.float64 if observation_space.dtype == np.float64 else th.float32
        self.states = th.zeros((num_envs, *observation_space.shape), dtype=self.dtype)
        self.elapsed = th.zeros(num_envs, dtype=th.long)
        self.returns = th.zeros(num_envs, dtype=th.float64)
        self.episode_returns: deque[float] = deque(maxlen=100)
        self.episode_lengths: deque[int] = deque(maxlen=100)
        self._actions: th.Tensor | None = None

    def reset(self) -> np.ndarray:
        if self._seeds[0] is not None:
            self.rng = np.random.default_rng(self._seeds[0])
        self._reset_seeds()
        self._reset_options()
        self.states = self.dynamics.draw_start_states(self.rng, self.num_envs).to(self.dtype)
        self.elapsed.zero_()
        self.returns.zero_()
        return self.states.numpy().astype(self.observation_space.dtype, copy=True)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = th.as_tensor(actions)

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None, "step_async must be called before step_wait"
        next_states, rewards, terminated, cut = self.dynamics.step(self.states, self._actions, self.rng)
        self.elapsed += 1
        self.returns += rewards.double()
        truncated = ((self.elapsed >= self.max_episode_steps) & ~terminated) | cut
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        next_np = next_states.numpy().astype(self.observation_space.dtype, copy=True)
        done_idx = th.nonzero(dones).flatten()
        if len(done_idx) > 0:
            for i in done_idx.tolist():
                infos[i]["terminal_observation"] = next_np[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i])
            self.episode_returns.extend(self.returns[done_idx].tolist())
            self.episode_lengths.extend(self.elapsed[done_idx].tolist())
            next_states = next_states.clone()
            next_states[done_idx] = self.dynamics.draw_start_states(self.rng, len(done_idx)).to(self.dtype)
            next_np[done_idx.numpy()] = next_states[done_idx].numpy()
            self.elapsed[done_idx] = 0
            self.returns[done_idx] = 0.0
        self.states = next_states
        return next_np, rewards.numpy().copy(), dones.numpy().copy(), infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


class DreamEnv(gym.Env):
    """
    One dream episode as a gymnasium env, over the same model as :class:`DreamVecEnv`: for
    ``gymnasium.utils.env_checker.check_env`` and SB3's ``check_env``, and for training any SB3 algorithm
    (PPO, SAC, TRPO...) inside the learned model. Start states are drawn with ``self.np_random``, so
    ``reset(seed=...)`` is reproducible.

    :param dynamics: The shared dream dynamics
    :param observation_space: The real env's observation space
    :param action_space: The real env's action space
    :param max_episode_steps: Dream horizon (truncation)
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self, dynamics: DreamDynamics, observation_space: spaces.Box, action_space: spaces.Box, max_episode_steps: int = 200
    ) -> None:
        super().__init__()
        self.dynamics, self.max_episode_steps = dynamics, max_episode_steps
        self.observation_space, self.action_space = observation_space, action_space
        self.dtype = th.float64 if observation_space.dtype == np.float64 else th.float32
        self.state = th.zeros((1, *observation_space.shape), dtype=self.dtype)
        self.elapsed = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.state = self.dynamics.draw_start_states(self.np_random, 1).to(self.dtype)
        self.elapsed = 0
        return self.state[0].numpy().astype(self.observation_space.dtype, copy=True), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        action_t = th.as_tensor(np.asarray(action, dtype=self.action_space.dtype)).reshape(1, -1)
        self.state, reward, terminated, cut = self.dynamics.step(self.state, action_t, self.np_random)
        self.elapsed += 1
        truncated = (self.elapsed >= self.max_episode_steps and not bool(terminated[0])) or bool(cut[0])
        obs = self.state[0].numpy().astype(self.observation_space.dtype, copy=True)
        return obs, float(reward[0]), bool(terminated[0]), bool(truncated), {}
