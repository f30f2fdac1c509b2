"""
``real_candidates`` (not in the paper): the real env chooses among policies along the dream's last training.

A generation's dream training keeps ``real_candidates`` copies of the policy at evenly spaced TRPO iterations (the last
one the policy it ends on; with ``real_candidate_spacing="geometric"`` geometrically spaced, most of them early). The
next real collection scores each of them, and the policy that training began from, by one episode of its mean action
(by the mean of ``real_candidate_episodes`` of them, taken in rounds), and goes on with the best: the rest of the
collection explores with it, it is queued (Algorithm 1, line 5) and the next dream training starts from it. The real
env so picks how far to follow the dream each generation, the policy a training began from scored again beside its
successors (no stale or lucky score stands as a bar; with ``real_candidates_average`` that start is scored by the mean
of its re-scores since it was chosen, not the latest alone). The episodes of the candidates not chosen teach the L2
term and give the dream its start states but no real segments of the model imitation, whose synthetic rollouts are
those of the queued policy.
"""

from collections import deque
from collections.abc import Sequence

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_mi.policies import policy_like, policy_state


def candidate_marks(n_iterations: int, n_candidates: int, spacing: str = "even") -> list[int]:
    """
    :param n_iterations: TRPO iterations of a generation's dream training
    :param n_candidates: ``real_candidates``
    :param spacing: ``real_candidate_spacing``: ``"even"``, mark j of k at j / k of the training; ``"geometric"``, at
        ``n_iterations ** (j / k)`` (2 of 100 iterations: after 10 and 100), where a hopping policy's dream training
        still gains before it breaks it (the lever screen's nineteenth part)
    :return: The iterations after which a candidate is kept, the last one ``n_iterations`` (fewer than ``n_candidates``
        where the training has fewer iterations)
    """
    steps = range(1, n_candidates + 1)
    if spacing == "geometric":
        return sorted({max(1, round(n_iterations ** (j / n_candidates))) for j in steps})
    return sorted({max(1, round(j * n_iterations / n_candidates)) for j in steps})


class CandidateScoring:
    """
    One real collection's scoring of the candidates: each env's episodes that begin while a candidate owes an episode
    act by the next candidate's mean action, in rounds (every candidate once, then every candidate again, ...); once
    every candidate has its ``episodes`` whole episodes (or the collection ends), the best one by the mean return of
    its episodes is chosen (ties to the newer). Until then the envs not scoring act by the agent's policy, the newest
    candidate.

    :param modules: The candidates as policies (the one the training began from first, the newest last)
    :param n_envs: Number of real envs
    :param start_scores: ``real_candidates_average``: the scores of the first candidate in the earlier collections since
        it was chosen, averaged with this collection's (empty: this collection's alone)
    :param episodes: ``real_candidate_episodes``: the mean-action episodes that score each candidate
    """

    def __init__(
        self, modules: Sequence[ActorCriticPolicy], n_envs: int, start_scores: Sequence[float] = (), episodes: int = 1
    ) -> None:
        self.modules, self.start_scores = modules, list(start_scores)
        self.pending = deque(j for _ in range(episodes) for j in range(len(modules)))  # episodes still to begin
        self.acting = np.full(n_envs, -1)  # the candidate acting by its mean action in each env (-1: the agent's policy)
        self.returns = np.zeros(n_envs)
        self.episode_returns: dict[int, list[float]] = {}  # each candidate's whole episodes so far
        self.current = len(modules) - 1  # the candidate the agent's policy is: the newest until the choice
        self.chosen: int | None = None

    def put_first(self, j: int) -> None:
        """Score candidate ``j`` first in each round (before any episode has begun): a collection cut short has it."""
        rounds = len(self.pending) // len(self.modules)
        order = [j, *(k for k in range(len(self.modules)) if k != j)]
        self.pending = deque(k for _ in range(rounds) for k in order)

    def act(self, obs: th.Tensor, actions: th.Tensor, episode_starts: np.ndarray) -> np.ndarray:
        """
        Put the mean actions of the scoring candidates into ``actions`` (in place).

        :param obs: The envs' observations, as the policy reads them
        :param actions: The agent's policy's actions, (n_envs, action_dim)
        :param episode_starts: True where an env's step begins an episode
        :return: The candidate each env's step acts by (the agent's policy counts as the candidate it is)
        """
        for env in np.flatnonzero(episode_starts & (self.acting < 0)):
            if self.pending:
                self.acting[env], self.returns[env] = self.pending.popleft(), 0.0
        for j in np.unique(self.acting[self.acting >= 0]):
            mask = th.as_tensor(self.acting == j, device=actions.device)
            mean = self.modules[j].get_distribution(obs[mask]).get_actions(deterministic=True)
            actions[mask] = mean.reshape(actions[mask].shape)
        return np.where(self.acting >= 0, self.acting, self.current)

    def observe(self, rewards: np.ndarray, dones: np.ndarray) -> bool:
        """
        :param rewards: The step's rewards
        :param dones: The step's episode ends
        :return: Whether the choice was made at this step
        """
        scoring = self.acting >= 0
        self.returns[scoring] += rewards[scoring]
        for env in np.flatnonzero(dones & scoring):
            self.episode_returns.setdefault(int(self.acting[env]), []).append(float(self.returns[env]))
            self.acting[env] = -1
        if self.chosen is None and not self.pending and (self.acting < 0).all():
            self.choose()
            return True
        return False

    @property
    def scores(self) -> dict[int, float]:
        """:return: Each scored candidate's mean return over its whole episodes of this collection"""
        return {j: float(np.mean(returns)) for j, returns in self.episode_returns.items()}

    def ranking(self) -> dict[int, float]:
        """:return: The scores the choice compares: this collection's, the first candidate's averaged with ``start_scores``"""
        ranked = dict(self.scores)
        if 0 in ranked and self.start_scores:
            ranked[0] = float(np.mean([*self.start_scores, ranked[0]]))
        return ranked

    def choose(self) -> int:
        """:return: The best ranked candidate (ties to the newer; none scored: the newest), now the current one"""
        self.acting[:] = -1  # a collection that ends mid-episode leaves that candidate unscored
        ranked = self.ranking()
        self.chosen = self.current = max(ranked, key=lambda j: (ranked[j], j)) if ranked else self.current
        return self.chosen


class MICandidates(BaseAlgorithm):
    """The ``real_candidates`` side of :class:`sb3_mi.MIAgent` (its state, the copies kept, the choice). A base class only."""

    policy: ActorCriticPolicy
    real_candidates: int
    real_candidates_average: bool
    real_candidate_spacing: str
    real_candidate_episodes: int
    real_candidate_states: list[dict[str, th.Tensor]]
    real_candidates_kept: int
    real_start_scores: list[float]

    def _load_policy(self, state: dict[str, th.Tensor]) -> None:
        raise NotImplementedError  # MIDreamLearning's

    def _init_real_candidates(self, n_candidates: int, average: bool, spacing: str, episodes: int) -> None:
        """``real_candidates`` and its state: the candidates kept (their parameters), the marks they were kept at, the
        re-scores of the policy chosen last (``real_candidates_average``)."""
        self.real_candidates, self.real_candidate_states, self.real_candidates_kept = n_candidates, [], 0
        self.real_candidate_spacing, self.real_candidate_episodes = spacing, episodes
        self.real_candidates_average, self.real_start_scores = average, []

    def keep_candidate(self, iteration: int, n_iterations: int) -> None:
        """
        Keep a copy of the policy where ``iteration`` has reached one of :func:`candidate_marks` not yet kept.

        :param iteration: TRPO iterations of the generation's dream training done (or skipped) so far
        :param n_iterations: TRPO iterations of the generation's dream training
        """
        if not self.real_candidates or not self.real_candidate_states or iteration == 0:
            return
        marks = candidate_marks(n_iterations, self.real_candidates, self.real_candidate_spacing)
        due = sum(mark <= iteration for mark in marks)
        if due > self.real_candidates_kept:
            self.real_candidate_states.append(policy_state(self.policy))
            self.real_candidates_kept = due

    def candidate_scoring(self, n_envs: int, final: bool = False) -> CandidateScoring | None:
        """
        :param n_envs: Number of real envs
        :param final: The collection is the ``learn`` call's last (:class:`sb3_mi.champion.MIChampion` reads it)
        :return: The scoring of the candidates kept for this collection (None: off, or nothing to choose from)
        """
        if not self.real_candidates or len(self.real_candidate_states) < 2:
            return None
        modules = []
        for state in self.real_candidate_states:
            module = policy_like(self.policy)
            module.load_state_dict(state)
            module.set_training_mode(False)
            modules.append(module)
        start_scores = self.real_start_scores if self.real_candidates_average else ()
        return CandidateScoring(modules, n_envs, start_scores, self.real_candidate_episodes)

    def adopt_candidate(self, scoring: CandidateScoring) -> None:
        """Load the chosen candidate into the policy (in place; the newest, the policy itself, is left untouched)."""
        assert scoring.chosen is not None
        if scoring.chosen != len(self.real_candidate_states) - 1:
            self._load_policy(self.real_candidate_states[scoring.chosen])

    def end_candidates(self, scoring: CandidateScoring | None) -> None:
        """After a real collection: log the candidates' scores and the choice; the policy now is the first candidate."""
        if scoring is not None:
            scores = scoring.scores
            for j, score in sorted(scores.items()):
                self.logger.record(f"real/candidate_{j}_return", score)
            self.logger.record("real/chosen_candidate", scoring.chosen)
            if scoring.chosen in scores:
                self.logger.record("real/chosen_return", scores[scoring.chosen])
            if self.real_candidates_average:
                if 0 in scores:
                    self.logger.record("real/start_mean_return", scoring.ranking()[0])
                if scoring.chosen != 0:  # a new start: the score that chose it, the best of several, is left out
                    self.real_start_scores = []
                elif 0 in scores:
                    self.real_start_scores.append(scores[0])
        if self.real_candidates:
            self.real_candidate_states = [policy_state(self.policy)]
            self.real_candidates_kept = 0
