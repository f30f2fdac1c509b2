"""Real transitions D_i, stored by generation (Algorithm 1, line 4)."""

from dataclasses import dataclass

import numpy as np
import torch as th


@dataclass
class Generation:
    """
    The real transitions collected in one generation, as flat tensors in which each env's steps are contiguous.

    ``steps_to_end[t]`` counts the steps from t to the end of its stretch of consecutive transitions
    (an episode end or the end of the chunk), t included: a real segment of length L starts at t iff L <= steps_to_end[t].
    """

    index: int
    obs: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    next_obs: th.Tensor
    terminated: th.Tensor
    steps_to_end: th.Tensor
    episode_starts: th.Tensor | None = None  # True where obs is the first state of an episode
    segment_starts: th.Tensor | None = None  # real_candidates: where real segments may start (None: anywhere)

    def __len__(self) -> int:
        return self.obs.shape[0]

    def trim_front(self, n: int) -> None:
        """Forget the oldest ``n`` transitions of this chunk."""
        for name in ("obs", "actions", "rewards", "next_obs", "terminated", "steps_to_end", "episode_starts"):
            if getattr(self, name, None) is not None:
                setattr(self, name, getattr(self, name)[n:])
        if getattr(self, "segment_starts", None) is not None:
            self.segment_starts = self.segment_starts[self.segment_starts >= n] - n  # type: ignore[index,operator]


def steps_to_end(ends: np.ndarray) -> np.ndarray:
    """
    :param ends: Boolean flags, True where a stretch of consecutive transitions ends (its last transition)
    :return: For each t, the number of steps from t to the next end, t and that end included
    """
    out = np.empty(len(ends), dtype=np.int64)
    count = 0
    for t in range(len(ends) - 1, -1, -1):
        count = 1 if ends[t] else count + 1
        out[t] = count
    return out


def whole_episode_returns(rewards: np.ndarray, ends: np.ndarray, episode_starts: np.ndarray) -> np.ndarray:
    """
    :param rewards: Rewards of a collection, time-major, shape (n_steps, n_envs)
    :param ends: True where the step ended its episode (terminated or truncated), same shape
    :param episode_starts: True where the step's observation began an episode, same shape
    :return: The returns of the episodes that began and ended inside the collection (an episode cut by its start or
        end is left out), env by env
    """
    returns = []
    for env in range(rewards.shape[1]):
        total: float | None = None  # None: the current episode began before the collection
        for reward, end, start in zip(rewards[:, env], ends[:, env], episode_starts[:, env], strict=True):
            total = 0.0 if start else total
            if total is not None:
                total += float(reward)
                if end:
                    returns.append(total)
            if end:
                total = None
    return np.array(returns, dtype=np.float64)


class RealTransitions:
    """
    The store of real transitions D_0, D_1, ..., one :class:`Generation` each, first in first out past ``buffer_size``.

    :param buffer_size: Maximum number of transitions kept (the oldest are dropped first)
    :param device: Torch device of the stored tensors
    """

    def __init__(self, buffer_size: int = 1_000_000, device: th.device | str = "cpu") -> None:
        if buffer_size < 1:
            raise ValueError(f"buffer_size must be at least 1, got {buffer_size}")
        self.buffer_size = buffer_size
        self.device = th.device(device)
        self.generations: list[Generation] = []
        self._all_obs: th.Tensor | None = None
        self._initial_obs: th.Tensor | None = None
        self._all_triples: tuple[th.Tensor, th.Tensor, th.Tensor] | None = None
        self._worst_reward: float | None = None

    def __len__(self) -> int:
        return sum(len(chunk) for chunk in self.generations)

    def add(
        self,
        index: int,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        episode_starts: np.ndarray | None = None,
        imitable: np.ndarray | None = None,
    ) -> Generation:
        """
        Store the chunk of generation ``index``. Arrays are time-major, shape (n_steps, n_envs, ...), as a VecEnv yields them;
        ``next_obs`` holds the true last observation where an episode ended (not the reset one); ``episode_starts`` flags
        the observations that began an episode; ``imitable`` (``real_candidates``; None: all) flags the steps of the
        policy queued for the generation, the only ones real segments are drawn from (a stretch ends where it changes).

        :return: The stored generation
        """
        n_steps, n_envs = rewards.shape

        def env_major(x: np.ndarray) -> np.ndarray:
            return np.swapaxes(x, 0, 1).reshape(n_steps * n_envs, *x.shape[2:])

        ends = np.logical_or(terminated, truncated)
        ends[-1, :] = True  # a chunk's last step ends its stretch: the next one was never recorded here
        segment_starts = None
        if imitable is not None and not imitable.all():
            ends[:-1] |= imitable[:-1] != imitable[1:]  # another policy acts from the next step on
            segment_starts = th.as_tensor(np.flatnonzero(env_major(imitable)), device=self.device)
        chunk = Generation(
            index=index,
            obs=th.as_tensor(env_major(obs), device=self.device),
            actions=th.as_tensor(env_major(actions), device=self.device),
            rewards=th.as_tensor(env_major(rewards), device=self.device),
            next_obs=th.as_tensor(env_major(next_obs), device=self.device),
            terminated=th.as_tensor(env_major(terminated), device=self.device),
            steps_to_end=th.as_tensor(steps_to_end(env_major(ends)), device=self.device),
            episode_starts=None if episode_starts is None else th.as_tensor(env_major(episode_starts), device=self.device),
            segment_starts=segment_starts,
        )
        return self.append(chunk)

    def append(self, chunk: Generation) -> Generation:
        """Store an already built chunk (FIFO cap applied, the caches of all and initial states dropped); :return: it"""
        self.generations.append(chunk)
        self._enforce_cap()
        self._all_obs = self._initial_obs = self._all_triples = self._worst_reward = None
        return chunk

    def _enforce_cap(self) -> None:
        excess = len(self) - self.buffer_size
        while excess > 0:
            oldest = self.generations[0]
            if len(oldest) <= excess:
                self.generations.pop(0)
                excess -= len(oldest)
            else:
                oldest.trim_front(excess)
                excess = 0

    def last(self, q: int) -> list[Generation]:
        """:return: The chunks of the last ``q`` generations (fewer if fewer are stored), oldest first"""
        return self.generations[-q:] if q > 0 else []

    def all_obs(self) -> th.Tensor:
        """:return: Every stored real state, shape (n, obs_dim): the start states of the dream env"""
        if self._all_obs is None:
            self._all_obs = th.cat([chunk.obs for chunk in self.generations]) if self.generations else th.empty(0)
        return self._all_obs

    def initial_obs(self) -> th.Tensor:
        """:return: Every stored real state that began an episode, shape (n, obs_dim)"""
        if getattr(self, "_initial_obs", None) is None:
            starts = [c.obs[c.episode_starts] for c in self.generations if getattr(c, "episode_starts", None) is not None]
            self._initial_obs = th.cat(starts) if starts else th.empty(0)
        assert self._initial_obs is not None
        return self._initial_obs

    def any_terminated(self) -> bool:
        """:return: Whether any real transition kept ended its episode by termination (not by a time limit)"""
        return any(bool(chunk.terminated.any()) for chunk in self.generations)

    def worst_reward(self) -> float:
        """:return: The lowest reward of the real transitions kept (0.0 if there are none)"""
        if getattr(self, "_worst_reward", None) is None:
            rewards = [float(chunk.rewards.min()) for chunk in self.generations if len(chunk) > 0]
            self._worst_reward = min(rewards, default=0.0)
        assert self._worst_reward is not None
        return self._worst_reward

    def sample_transitions(
        self, n: int, chunks: list[Generation] | None = None, generator: th.Generator | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        :param n: Number of transitions
        :param chunks: Draw from these generations only (None: from all stored generations)
        :param generator: Torch generator of the draw
        :return: ``n`` real transitions (obs, actions, next_obs) drawn uniformly
        """

        def triples(chunks: list[Generation]) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
            return tuple(th.cat([getattr(c, name) for c in chunks]) for name in ("obs", "actions", "next_obs"))  # type: ignore[return-value]

        if chunks is not None:
            drawn_from = triples(chunks)
        else:
            if getattr(self, "_all_triples", None) is None:
                self._all_triples = triples(self.generations)
            assert self._all_triples is not None
            drawn_from = self._all_triples
        index = th.randint(len(drawn_from[0]), (n,), generator=generator, device=self.device)
        return drawn_from[0][index], drawn_from[1][index], drawn_from[2][index]

    def sample_segments(
        self, chunk: Generation, n: int, horizon: int, generator: th.Generator | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        Draw ``n`` real segments of at most ``horizon`` steps from a chunk.

        :return: Start indices (n,) and lengths (n,), each length = min(horizon, steps_to_end[start]); only at the
            chunk's ``segment_starts`` where it has them
        """
        allowed = getattr(chunk, "segment_starts", None)  # None: anywhere (so in chunks saved before real_candidates)
        if allowed is None or len(allowed) == 0:  # empty: the buffer's cap trimmed every imitable step of the chunk
            starts = th.randint(len(chunk), (n,), generator=generator, device=self.device)
        else:
            starts = allowed[th.randint(len(allowed), (n,), generator=generator, device=self.device)]
        lengths = chunk.steps_to_end[starts].clamp(max=horizon)
        return starts, lengths
