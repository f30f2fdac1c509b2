"""
ME-TRPO's policy validation (Kurutach et al., 2018) for an ensemble dream: the policy's TRPO iterations in the dream go
on only while its return improves on most members, each member judged on its own from the same real start states
(and, with ``revert``, a failed check puts the policy back to the last passed one). With ``keep_best`` the same checks
select: an epoch ends on the best policy the checks saw in it, its start included (and, with ``keep_generation_start``,
the policy the generation started from, scored in each later epoch's model).
"""

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy

from sb3_mi.dream import DreamDynamics
from sb3_mi.policies import policy_state


@th.no_grad()
def member_returns(policy: BasePolicy, dynamics: DreamDynamics, starts: th.Tensor, horizon: int, gamma: float) -> th.Tensor:
    """
    The deterministic policy's discounted return in each member of the ensemble separately: one batched rollout of
    every member from the same start states, on each member's own mean prediction (no member is drawn).

    :param policy: The policy (its deterministic action)
    :param dynamics: The dream dynamics (transition, reward and termination functions, action and state bounds)
    :param starts: Real start states, (n, obs_dim)
    :param horizon: Rollout length
    :param gamma: Discount factor
    :return: The mean return over the start states of each member, (K,)
    """
    transition = dynamics.transition
    n_models, n = transition.n_models, len(starts)
    obs = starts.expand(n_models, *starts.shape).clone()
    alive = th.ones(n_models, n, dtype=th.bool)
    returns = th.zeros(n_models, n, dtype=th.float64)
    low, high = dynamics.state_bounds(obs.dtype)
    low_action, high_action = dynamics.action_low.to(obs.dtype), dynamics.action_high.to(obs.dtype)
    for step in range(horizon):
        flat = obs.flatten(0, 1)
        predicted, _ = policy.predict(flat.float().numpy(), deterministic=True)
        actions = th.clamp(th.as_tensor(predicted, dtype=obs.dtype), low_action, high_action)
        next_obs = th.clamp(transition.member_means(obs, actions.view(n_models, n, -1)), low, high)
        flat_next = next_obs.flatten(0, 1)
        rewards = dynamics.reward_fn(flat, actions, flat_next).reshape(n_models, n).double()
        returns += gamma**step * rewards * alive
        alive &= ~dynamics.termination_fn(flat, actions, flat_next).reshape(n_models, n).bool()
        obs = next_obs
    return returns.mean(dim=1)


class PolicyValidation:
    """
    Stops the TRPO iterations of an epoch in the dream when the policy stopped improving on most members: every
    ``freq`` iterations, the deterministic policy's return in each member from a fixed set of real start states (drawn
    when the epoch's dream starts) is compared with the last check; if it rose on fewer than ``ratio`` of the members,
    the epoch's remaining iterations are skipped (ME-TRPO). It saves their compute too.

    :param dynamics: The dream dynamics
    :param freq: TRPO iterations between two checks
    :param ratio: Share of the members on which the return must have improved to go on
    :param n_starts: Number of real start states of the check
    :param horizon: Length of the check's rollouts
    :param gamma: Discount of the check's returns
    :param seed: Seed of the draw of start states
    :param revert: Not in ME-TRPO: a failed check also puts the policy back to its parameters at the last passed check
        (or the epoch's start), and the epoch's end is checked too, so an epoch never ends on a policy that the check
        found worse on most members than the one it started from
    :param stop: Whether a failed check skips the epoch's remaining iterations (ME-TRPO's validation); False: the
        checks only serve ``keep_best``
    :param keep_best: Not in ME-TRPO: the epoch's end is checked too, and the epoch ends on the policy with the highest
        return averaged over the members among the epoch's start and its checks (the parameters of the best are kept)
    :param keep_generation_start: With ``keep_best``: the policy a generation started from (the one that collected its
        real data) is a candidate of every later epoch of the generation too, scored in that epoch's model, so a
        generation does not end on a policy that its last model finds worse than its start
    """

    def __init__(
        self,
        dynamics: DreamDynamics,
        freq: int,
        ratio: float,
        n_starts: int,
        horizon: int,
        gamma: float,
        seed: int | None,
        revert: bool = False,
        stop: bool = True,
        keep_best: bool = False,
        keep_generation_start: bool = False,
    ) -> None:
        if revert and keep_best:
            raise ValueError("revert and keep_best both choose the policy an epoch ends on: use one of them")
        if keep_generation_start and not keep_best:
            raise ValueError("keep_generation_start adds a candidate to keep_best's selection: set keep_best too")
        self.dynamics, self.freq, self.ratio, self.n_starts = dynamics, freq, ratio, n_starts
        self.horizon, self.gamma, self.revert, self.stop, self.keep_best = horizon, gamma, revert, stop, keep_best
        self.keep_generation_start = keep_generation_start
        self.rng = np.random.default_rng(seed)
        self.starts: th.Tensor | None = None
        self.last: th.Tensor | None = None
        self.passed: dict[str, th.Tensor] | None = None  # revert: the policy's parameters at the last passed check
        self.n_stops = 0  # epochs cut short
        self.n_reverts = 0  # revert: failed checks that put the policy back
        self.last_improved = float("nan")  # share of the members that improved at the last check
        self.best: dict[str, th.Tensor] | None = None  # keep_best: the parameters of the epoch's best policy so far
        self.best_return = -float("inf")  # keep_best: its return, averaged over the members
        self.n_kept = 0  # keep_best: epochs that ended on an earlier policy than their last iterate
        self.generation_start: dict[str, th.Tensor] | None = None  # keep_generation_start: the generation's first policy
        self.n_generation_start_best = 0  # keep_generation_start: later epochs whose start was beaten by it

    def begin(self, policy: BasePolicy, new_generation: bool = False) -> None:
        """
        A new epoch's dream (a new model): draw the start states and the policy's returns to beat.

        :param policy: The policy at the epoch's start
        :param new_generation: This is a generation's first epoch (``policy`` collected the generation's real data)
        """
        self.starts = self.dynamics.draw_start_states(self.rng, self.n_starts)
        self.last = member_returns(policy, self.dynamics, self.starts, self.horizon, self.gamma)
        self._keep(policy)
        if self.keep_best:
            self.best, self.best_return = policy_state(policy), float(self.last.mean())
        if not self.keep_generation_start:
            return
        if new_generation:
            self.generation_start = self.best
        elif self.generation_start is not None:  # the generation's start, scored in this epoch's model
            current = self.best  # the copy of the epoch's start just taken
            assert current is not None
            policy.load_state_dict(self.generation_start)
            start_return = float(member_returns(policy, self.dynamics, self.starts, self.horizon, self.gamma).mean())
            policy.load_state_dict(current)
            if start_return > self.best_return:
                self.best, self.best_return = self.generation_start, start_return
                self.n_generation_start_best += 1

    def _keep(self, policy: BasePolicy) -> None:
        if self.revert:
            self.passed = policy_state(policy)

    def _select(self, policy: BasePolicy, returns: th.Tensor) -> None:
        """keep_best: remember the policy if it is the epoch's best so far."""
        if float(returns.mean()) > self.best_return:
            self.best, self.best_return = policy_state(policy), float(returns.mean())

    def _load_best(self, policy: BasePolicy, returns: th.Tensor) -> None:
        """keep_best: the epoch ends on ``policy`` (its returns checked): put it back to the epoch's best, if worse."""
        if self.best is not None and float(returns.mean()) < self.best_return:
            policy.load_state_dict(self.best)
            self.n_kept += 1

    def stops(self, policy: BasePolicy, iteration: int, end: bool = False) -> bool:
        """
        :param policy: The policy after ``iteration`` TRPO iterations of the epoch
        :param iteration: TRPO iterations done in the epoch
        :param end: The epoch's iterations are all done (checked then only with ``revert`` or ``keep_best``)
        :return: Whether the check failed: the epoch's remaining iterations are skipped (checked every ``freq``
            iterations only) and, with ``revert``, the policy is back at the last passed check's parameters. With
            ``keep_best`` the epoch's end (or a failed check) puts the policy back to the best the checks saw
        """
        due = self.revert or self.keep_best if end else iteration % self.freq == 0
        if iteration == 0 or not due or self.starts is None or self.last is None:
            return False
        returns = member_returns(policy, self.dynamics, self.starts, self.horizon, self.gamma)
        if self.keep_best:
            self._select(policy, returns)
            if end:
                self._load_best(policy, returns)
                return False
            if not self.stop:
                return False
        self.last_improved = float((returns > self.last).double().mean())
        if self.last_improved >= self.ratio:
            self.last = returns
            self._keep(policy)
            return False
        if self.revert and self.passed is not None:
            policy.load_state_dict(self.passed)
            self.n_reverts += 1
        else:
            self.last = returns
        if self.keep_best:  # the epoch is cut here: it ends on its best policy
            self._load_best(policy, returns)
        if not end:  # an epoch's end has no iterations left to skip
            self.n_stops += 1
        return True
