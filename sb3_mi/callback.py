"""Algorithm 1 of the paper, as an SB3 callback on the TRPO learner that trains in the dream."""

from typing import TYPE_CHECKING

from stable_baselines3.common.callbacks import BaseCallback

from sb3_mi.real import collect_real

if TYPE_CHECKING:
    from sb3_mi.agent import MIAgent


class ModelImitationCallback(BaseCallback):
    """
    Drives Model Imitation from inside the inner TRPO's ``learn``. Each TRPO rollout is one TRPO iteration in the
    dream; before it, this callback decides what else Algorithm 1 does:

    .. code-block:: text

        for generation i = 0, 1, 2, ...                      (until total_timesteps real steps)
            collect D_i in the real env with pi_theta         (line 4; the user's callbacks see these steps; with
                                                               MIAgent's real_candidates, pi_theta is the best of the
                                                               copies the last training kept, and its start, scored
                                                               by a mean-action episode each in D_i)
            push pi_theta into the queue Q_pi of length q     (line 5)
            a new pi_theta where policy_reset_every is due    (not in the paper: MIAgent's policy_reset_every)
            pi_theta back to the last policy not reverted     (not in the paper: MIAgent's real_revert_tolerance)
              where D_i's whole episodes score it lower
            return if D_i is the budget's last collection     (not in the paper: MIAgent's real_revert_last; the
                                                               next learn call goes on from the line below; with
                                                               real_champion_at, D_i scored the champion too)
            set pi_theta aside as the champion, a new pi_theta (not in the paper: MIAgent's real_champion_at; once)
              where real_champion_at real steps are reached
            the dream's discount from gamma_schedule          (not in the paper: MIAgent's gamma_schedule)
            fit the model's mean by the L2 term, n_l2_steps   (not in the paper: MIAgent's n_l2_steps)
            for N epochs:                                     (line 6)
                n_transition model-imitation updates          (lines 7-9: Eq. (tloss) and Eq. (hinge-wgan-kai))
                reset the dream from real start states
                n_policy TRPO iterations in the dream         (lines 10-12: the rollouts between two such decisions;
                                                               fewer with policy_validation, ME-TRPO's stop; copies
                                                               kept for real_candidates)

    :param agent: The MIAgent that owns the real env, the data, the models and the inner TRPO
    :param callback: The user's callbacks, called on real env steps only (``model`` is the MIAgent)
    :param total_timesteps: Real-step budget at which training stops
    :param log_interval: Dump the logs every ``log_interval`` generations
    """

    def __init__(self, agent: "MIAgent", callback: BaseCallback, total_timesteps: int, log_interval: int = 1) -> None:
        super().__init__(verbose=0)
        self.agent, self.user_callback = agent, callback
        self.total_timesteps, self.log_interval = total_timesteps, log_interval
        self.iteration = 0  # TRPO iterations since the last real collection
        self.epoch = 0  # epochs since the last real collection
        self.n_iterations = 0  # TRPO iterations run since the last real collection (fewer than counted when validation stops)
        self.collected = False  # a generation has begun in this learn call (so its logs are not yet written)
        self.continue_training = True

    def _on_rollout_start(self) -> None:
        if not self.continue_training:
            return
        agent = self.agent
        n_policy = agent.policy_iterations  # n_policy (fewer after reverts with real_revert_shrink)
        in_epoch = self.iteration % n_policy
        end = self.iteration > 0 and in_epoch == 0  # the epoch's last TRPO iteration is done
        if agent.validation_stops(n_policy if end else in_epoch, end) and not end:  # no longer improves on most
            self.iteration += n_policy - in_epoch  # skip the epoch's remaining TRPO iterations
        agent.keep_candidate(self.iteration, agent.n_epochs * n_policy)  # real_candidates: a copy at each of its marks
        if self.iteration % n_policy == 0:
            if self.epoch % agent.n_epochs == 0:
                if self.collected:
                    agent.logger.record("dream/policy_iterations", self.n_iterations)
                self.iteration = self.epoch = self.n_iterations = 0
                done = agent.num_timesteps >= self.total_timesteps
                # a learn call that resumes an agent does not write the logs the last call ended on a second time
                if self.collected and (done or agent.generation % self.log_interval == 0):
                    agent.dump_logs()
                if done:
                    self.continue_training = False
                    return
                if agent.real_check_pending:  # real_revert_last: the last learn call ended on this collection's check
                    agent.real_check_pending = False
                    agent.restore_line()  # real_champion_at: the new line goes on where that check returned the champion
                elif not self._collect(agent):
                    return
                self.collected = True
                agent.crown_champion()  # real_champion_at (not in the paper): the policy set aside, a new one from here
                agent.apply_gamma_schedule()  # gamma_schedule (not in the paper): the dream's discount from here on
                agent.sync_policy_normalization()  # normalize_policy_obs: the pushed copy keeps the statistics it used
                agent.fit_transition()
            agent.train_transition(agent.n_transition)  # lines 7-9
            agent.reset_dream(new_generation=self.epoch == 0)
            self.epoch += 1
        self.iteration += 1
        self.n_iterations += 1

    def _collect(self, agent: "MIAgent") -> bool:
        """
        Algorithm 1, lines 4-5, and what MIAgent's options do to the policy once D_i is in.

        :return: False if the learn call ends here (a user callback stopped it, or ``real_revert_last``'s check)
        """
        n_steps = min(agent.n_real_steps, self.total_timesteps - agent.num_timesteps)
        collected = collect_real(agent, self.user_callback, n_steps)  # line 4; False: a user callback stopped it
        if collected:
            agent.push_policy()  # line 5
            agent.reset_policy()  # policy_reset_every (not in the paper): a new policy learns in this generation's dreams
            agent.revert_on_real_drop()  # real_revert_tolerance (not in the paper): back to the last policy not reverted
            # real_revert_last (not in the paper): the budget's last collection only checks the policy; learn returns
            agent.real_check_pending = agent.real_revert_last and agent.num_timesteps >= self.total_timesteps
        if not collected or agent.real_check_pending:
            agent.dump_logs()
            self.continue_training = False
        return self.continue_training

    def _on_step(self) -> bool:
        return self.continue_training
