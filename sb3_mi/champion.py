"""
``real_champion_at`` (not in the paper): a policy set aside as the champion while a new one learns, the real env
deciding which of them ``learn`` returns.

On Hopper-v5 a discount of 0.999 makes MI's policy stand still for 1,000 steps by 20k real steps (a score of about
1,000, above the zoo's PPO), while 0.99 makes it hop later (past 2,000 at 100k); a 0.99 training from the stand breaks
it, and the real env's choice among the copies of such a training keeps the stand instead (docs/BENCHMARKS.md). So at
the first generation that begins at ``real_champion_at`` real steps or later, the policy becomes the champion: a frozen
copy kept aside, which neither trains nor acts, and a new policy (a new initialisation, as ``policy_reset_every`` makes)
learns from there in the same model and data, judged only against its own predecessors (its candidates, and
``real_revert_tolerance``'s reference, forgotten at the crowning). Each ``learn`` call's last real collection
(``real_revert_last``) scores the champion by mean-action episodes beside the new line's candidates, the champion
first (a last collection of 2,000 real steps need not have room for every candidate's episode): if it scores best,
``learn`` returns with the champion in ``policy``, the new line's best candidate kept aside, and the next ``learn``
call goes on with that line (:meth:`MIChampion.restore_line`). A discount switch at the same step
(``gamma_schedule``) makes the two lines learn different things.
"""

import torch as th

from sb3_mi.candidates import CandidateScoring, MICandidates
from sb3_mi.policies import policy_state


class MIChampion(MICandidates):
    """The ``real_champion_at`` side of :class:`sb3_mi.MIAgent` (the champion, the line kept aside). A base class only."""

    real_champion_at: int | None
    real_champion: dict[str, th.Tensor] | None
    real_line: dict[str, th.Tensor] | None
    real_champion_index: int | None
    n_champion_chosen: int

    def _new_policy(self) -> None:
        raise NotImplementedError  # MIDreamLearning's

    def _forget_real_reference(self) -> None:
        raise NotImplementedError  # MIDreamLearning's

    def _init_real_champion(self, at: int | None) -> None:
        """``real_champion_at`` and its state: the champion's parameters, the line kept aside while it is returned."""
        self.real_champion_at, self.real_champion, self.real_line = at, None, None
        self.real_champion_index, self.n_champion_chosen = None, 0  # its place among a collection's candidates

    def crown_champion(self) -> bool:
        """
        Once ``real_champion_at`` real steps are collected (at the first generation to train from then on): the
        policy becomes the champion and a new policy takes its place, with no candidates, start scores or revert
        reference of the old line. Called once a generation's data are in, before its dream training.

        :return: Whether the champion was crowned now
        """
        if self.real_champion_at is None or self.real_champion is not None or self.num_timesteps < self.real_champion_at:
            return False
        self.real_champion = policy_state(self.policy)
        self._new_policy()
        self._forget_real_reference()
        self.real_start_scores, self.real_candidates_kept = [], 0
        self.real_candidate_states = [policy_state(self.policy)] if self.real_candidates else []
        self.logger.record("real/champion_crowned_at", self.num_timesteps)
        return True

    def restore_line(self) -> None:
        """A new ``learn`` call after one that returned the champion: the new line's policy is back in ``policy``."""
        if self.real_line is None:
            return
        self._load_policy(self.real_line)
        self.real_line = None
        if self.real_candidates:
            self.real_candidate_states = [policy_state(self.policy)]

    def candidate_scoring(self, n_envs: int, final: bool = False) -> CandidateScoring | None:
        """
        :param n_envs: Number of real envs
        :param final: The collection is the ``learn`` call's last: the champion, if crowned, is scored too, first (a
            short last collection may not score every candidate; it is placed before the newest, which the envs not
            scoring act by)
        :return: The scoring of the candidates kept for this collection (None: off, or nothing to choose from)
        """
        self.real_champion_index = None
        if final and self.real_champion is not None and self.real_candidate_states:
            states = self.real_candidate_states
            self.real_champion_index = len(states) - 1
            self.real_candidate_states = [*states[:-1], self.real_champion, states[-1]]
        scoring = super().candidate_scoring(n_envs, final)
        if scoring is not None and self.real_champion_index is not None:
            scoring.put_first(self.real_champion_index)
        return scoring

    def adopt_candidate(self, scoring: CandidateScoring) -> None:
        """Load the chosen candidate into the policy; if it is the champion, the new line's best candidate is kept aside."""
        index = self.real_champion_index
        if index is not None and scoring.chosen == index:
            line = {j: score for j, score in scoring.ranking().items() if j != index}
            newest = len(self.real_candidate_states) - 1
            best = max(line, key=lambda j: (line[j], j)) if line else newest
            self.real_line = self.real_candidate_states[best]
            self.n_champion_chosen += 1
        super().adopt_candidate(scoring)

    def end_candidates(self, scoring: CandidateScoring | None) -> None:
        """After a real collection: log the champion's score beside the candidates', then as :class:`MICandidates`."""
        index = self.real_champion_index
        if scoring is not None and index is not None:
            score = scoring.scores.get(index, float("nan"))
            self.logger.record("real/champion_return", score)
            self.logger.record("real/champion_chosen", int(scoring.chosen == index))
            self.logger.record("real/champion_chosen_total", self.n_champion_chosen)
        self.real_champion_index = None
        super().end_candidates(scoring)
