"""
The model-imitation update (Algorithm 1, lines 7-9): synthetic rollouts of the queued policies in the learned model,
one critic step on the hinge loss (Eq. hinge-wgan-kai) with gradient penalty, and one PPO step of the transition model
on the critic's pseudo-reward plus eta times the L2 loss (Eq. tloss).
"""

from collections.abc import Sequence

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from sb3_mi.data import Generation, RealTransitions
from sb3_mi.dynamics.critic import Critic, gradient_penalty, hinge_loss, wasserstein_estimate
from sb3_mi.dynamics.ensemble import clip_grad_norm_per_member
from sb3_mi.dynamics.ppo import gae, ppo_objective, probability_ratio, transition_loss
from sb3_mi.dynamics.rollouts import Segments, TerminationFn, pack_rows, real_segments, synthetic_rollouts
from sb3_mi.dynamics.transition import GaussianTransition, gaussian_log_prob, l2_distance, mlp


class ModelImitation(nn.Module):
    """
    The transition learner of Model Imitation. Holds the optimizers of the transition and the critic and a value
    network for the transition's PPO (state (s, a, k/horizon) of the transition MDP). The members of an ensemble
    transition (K = ``transition.n_models``) are trained side by side, each on its own draw of real segments and its own
    synthetic rollouts and by its own loss. The value net is shared (it averages over the members' MDPs); the critic is
    shared (it tells real data from the mixture of the members' rollouts) or, built with ``n_members=K``, one per member
    (critic k judges member k's rollouts against member k's real segments).

    :param transition: The Gaussian transition model (the generator)
    :param critic: The WGAN critic
    :param termination_fn: Batched termination function used to cut synthetic rollouts
    :param horizon: Length of the synthetic rollouts ("horizon for model update")
    :param batch_size: Number of rollouts per queued policy in one update
    :param eta: Weight of the L2 loss (Eq. tloss)
    :param delta: Hinge margin (Eq. hinge-wgan-kai)
    :param lambda_gp: Gradient penalty weight
    :param model_loss: "wgan" (Model Imitation) or "l2" (the ablation: the same network and data, L2 loss only)
    :param learning_rate: Adam learning rate of the transition (and of its value network)
    :param critic_learning_rate: Adam learning rate of the critic
    :param clip_range: PPO clip range epsilon
    :param gamma: Discount of the pseudo-reward
    :param gae_lambda: GAE lambda of the pseudo-reward
    :param n_ppo_epochs: Gradient steps on one batch of synthetic rollouts (the clipped ratio keeps them close)
    :param normalize_advantage: Standardise the advantages. Off by default: unnormalised, the PPO gradient is as large as
        the critic's verdicts differ, so an undecided critic barely moves the model (normalised, it always pushes at full
        strength, and early critic noise outweighs the L2 term)
    :param max_grad_norm: Clip the gradient norm of each transition step (as SB3's PPO does); None: no clipping.
        The score-function gradient of the PPO term grows as 1 / sigma while the critic teaches the model to shrink
        its noise: the clip keeps one noisy batch from undoing what the L2 term fitted
    :param value_net_arch: Hidden sizes of the value network
    :param l2_data: The real data of the L2 term: ``"queue"``, the segments of the last q generations that the critic
        also sees (Algorithm 1, line 8, read literally), or ``"all"``, as many single transitions drawn uniformly from
        all real data kept (as SLBO and ME-TRPO fit their models), so the model does not forget the states that older
        policies visited while the dream still starts from them. The WGAN term matches the queue's mixture either way
    """

    def __init__(
        self,
        transition: GaussianTransition,
        critic: Critic,
        termination_fn: TerminationFn,
        horizon: int = 20,
        batch_size: int = 64,
        eta: float = 10.0,
        delta: float = 1.0,
        lambda_gp: float = 10.0,
        model_loss: str = "wgan",
        learning_rate: float = 3e-4,
        critic_learning_rate: float = 1e-4,
        clip_range: float = 0.2,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        n_ppo_epochs: int = 3,
        normalize_advantage: bool = False,
        max_grad_norm: float | None = 0.5,
        value_net_arch: Sequence[int] = (64, 64),
        l2_data: str = "all",
    ) -> None:
        super().__init__()
        self.transition, self.critic, self.termination_fn = transition, critic, termination_fn
        self.horizon, self.batch_size, self.eta, self.delta, self.lambda_gp = horizon, batch_size, eta, delta, lambda_gp
        self.model_loss, self.clip_range, self.gamma, self.gae_lambda = model_loss, clip_range, gamma, gae_lambda
        self.n_ppo_epochs, self.normalize_advantage, self.max_grad_norm = n_ppo_epochs, normalize_advantage, max_grad_norm
        self.l2_data = l2_data
        self.value_net = mlp(transition.obs_dim + transition.act_dim + 1, 1, value_net_arch, nn.Tanh, spectral_norm=False)
        self.transition_optimizer = th.optim.Adam(transition.parameters(), lr=learning_rate)
        self.critic_optimizer = th.optim.Adam(critic.parameters(), lr=critic_learning_rate, betas=(0.5, 0.9))
        self.value_optimizer = th.optim.Adam(self.value_net.parameters(), lr=learning_rate)
        self.transition_optimizer.register_load_state_dict_pre_hook(_stacked_moments)

    def values(self, segments: Segments) -> th.Tensor:
        """:return: V(s_k, a_k, k / horizon) of the transition MDP, shape (K * batch, horizon)"""
        horizon = segments.valid.shape[-1]
        batch = segments.valid.numel() // horizon
        inputs = self.transition.inputs(segments.obs.flatten(0, 2), segments.actions.flatten(0, 2))
        time = (th.arange(horizon, device=inputs.device, dtype=inputs.dtype) / horizon).repeat(batch)[:, None]
        return self.value_net(th.cat([inputs, time], dim=-1)).view(batch, horizon)

    def sample(
        self, data: RealTransitions, policies: Sequence[BasePolicy], chunks: Sequence[Generation] | None = None
    ) -> tuple[Segments, Segments | None]:
        """
        Real segments from the last q generations D_{i-q+1..i} and, from the same start states, synthetic rollouts
        of the policy pi_j that collected each D_j: samples of the mixtures rho^{pi^(q)} of Eq. (hinge-wgan-kai).

        :param data: The real transitions
        :param policies: The queued policies, oldest first, one per generation in ``chunks``
        :param chunks: The generations matched (None: ``data.last(len(policies))``)
        :return: Real and synthetic segments (K, batch, horizon, ...), concatenated over the queue in each member's batch
            (no synthetic ones for the L2 ablation)
        """
        chunks = data.last(len(policies)) if chunks is None else chunks
        policies = policies[-len(chunks) :]
        low = self.transition.action_center - self.transition.action_half_range
        high = self.transition.action_center + self.transition.action_half_range
        n_models = self.transition.n_models
        real, fake = [], []
        for chunk, policy in zip(chunks, policies, strict=True):
            starts, lengths = data.sample_segments(chunk, n_models * self.batch_size, self.horizon)
            starts, lengths = starts.view(n_models, -1), lengths.view(n_models, -1)  # each member its own draw
            real.append(real_segments(chunk, starts, lengths, self.horizon))
            if self.model_loss == "wgan":
                fake.append(
                    synthetic_rollouts(
                        self.transition, policy, chunk.obs[starts], lengths, self.horizon, self.termination_fn, low, high
                    )
                )
        return Segments.cat(real), Segments.cat(fake) if fake else None

    def critic_step(
        self, real: th.Tensor, fake: th.Tensor, real_mask: th.Tensor | None = None, fake_mask: th.Tensor | None = None
    ) -> dict[str, float]:
        """
        One Adam step of the critic on Eq. (hinge-wgan-kai) plus lambda times the gradient penalty.

        :param real: Features of real triples, (n, d); for one critic per member (K, n, d), member k's in row k
        :param fake: Features of synthetic triples
        :param real_mask: Per member, the real rows that exist, (K, n) (None: all)
        :param fake_mask: Per member, the synthetic rows that exist
        :return: Statistics to log (means over the members)
        """
        f_real, f_fake = self.critic(real), self.critic(fake)
        hinge = hinge_loss(f_real, f_fake, self.delta, real_mask, fake_mask)
        pairs_real, pairs_fake, pair_mask = self._pairs(real, fake, real_mask, fake_mask)
        penalty = gradient_penalty(self.critic, pairs_real, pairs_fake, mask=pair_mask)
        loss = (hinge + self.lambda_gp * penalty).sum()
        self.critic_optimizer.zero_grad()
        loss.backward()
        self.critic_optimizer.step()
        return {
            "critic_loss": loss.item() / max(1, self.critic.n_members),
            "hinge_loss": hinge.mean().item(),
            "gradient_penalty": penalty.mean().item(),
            "w1_estimate": wasserstein_estimate(f_real, f_fake, real_mask, fake_mask).mean().item(),
        }

    @staticmethod
    def _pairs(
        real: th.Tensor, fake: th.Tensor, real_mask: th.Tensor | None, fake_mask: th.Tensor | None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """
        :return: Real and synthetic features paired at random for the gradient penalty (per member for (K, n, d)), and
            the mask of the pairs that exist (None: all)
        """
        if real.dim() == 2:
            n_pairs = min(len(real), len(fake))
            pairs_real = real[th.randperm(len(real), device=real.device)[:n_pairs]]
            pairs_fake = fake[th.randperm(len(fake), device=fake.device)[:n_pairs]]
            return pairs_real, pairs_fake, None
        members = th.arange(real.shape[0], device=real.device)[:, None]
        n_pairs = min(real.shape[1], fake.shape[1])
        shuffled, counts = [], []
        for features, mask in ((real, real_mask), (fake, fake_mask)):
            keys = th.rand(features.shape[:2], device=features.device)
            if mask is not None:  # the rows that exist first, in random order
                keys = keys + (~mask).to(keys.dtype)
            shuffled.append(features[members, th.argsort(keys, dim=1)[:, :n_pairs]])
            counts.append(mask.sum(dim=1) if mask is not None else th.full((len(features),), features.shape[1]))
        pair_mask = th.arange(n_pairs, device=real.device)[None, :] < th.minimum(*counts)[:, None]
        return shuffled[0], shuffled[1], pair_mask

    def advantages(self, fake: Segments) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """
        The hat A_t of Eq. (obj_ppo) for synthetic rollouts: the critic's pseudo-rewards f(s_t, a_t, s_{t+1}), the value
        net's estimates and GAE over each rollout.

        :param fake: Synthetic rollouts
        :return: Pseudo-rewards (K * batch, horizon); values (K * batch, horizon), with their graph for the value net's
            step; advantages on every step (K, batch, horizon) and returns on the valid steps (flat), with no graph
        """
        valid = fake.valid.flatten(0, 1)
        values = self.values(fake)  # the value net is not touched by the transition's steps: one forward serves both uses
        with th.no_grad():
            features = Critic.features(self.transition, fake.obs, fake.actions, fake.next_obs)
            # one critic: every member's rows at once; one per member: member k's rows to critic k
            rewards = self.critic(features.flatten(1, 2) if self.critic.n_members else features.flatten(0, 2))
            rewards = rewards.reshape(valid.shape)
            advantages_all = gae(rewards, values.detach(), valid, self.gamma, self.gae_lambda)
            returns = (advantages_all + values.detach())[valid]
            if self.normalize_advantage:
                valid_advantages = advantages_all[valid]
                advantages_all = (advantages_all - valid_advantages.mean()) / (valid_advantages.std() + 1e-8)
        return rewards, values, advantages_all.view(fake.valid.shape), returns

    def _step_transition(self, losses: th.Tensor) -> None:
        """One Adam step of every member on its own loss (``losses``, (K,)), its gradient clipped on its own."""
        self.transition_optimizer.zero_grad()
        losses.sum().backward()
        if self.max_grad_norm is not None:
            clip_grad_norm_per_member(self.transition.parameters(), self.max_grad_norm, self.transition.n_models)
        self.transition_optimizer.step()

    def _draw_transitions(
        self, data: RealTransitions, n: int, chunks: list[Generation] | None = None
    ) -> tuple[th.Tensor, ...]:
        """:return: ``n`` real transitions for each member, each its own draw (``data.sample_transitions``), (K, n, ...)"""
        n_models = self.transition.n_models
        return tuple(t.view(n_models, n, *t.shape[1:]) for t in data.sample_transitions(n_models * n, chunks=chunks))

    def fit_l2(self, data: RealTransitions, n_steps: int, chunks: list[Generation] | None = None) -> dict[str, float]:
        """
        ``n_steps`` steps of the transition on the L2 term alone (eta L_l2 of Eq. (tloss)), each on ``batch_size *
        horizon`` real transitions drawn from the data of ``l2_data`` (the generations the model imitation matches, or
        all): a supervised fit of the model's mean that the model-imitation updates then refine. Without it the model
        gets only n_transition Adam steps a generation, too few to fit even its own data (see MIAgent's ``n_l2_steps``).

        :param data: The real transitions
        :param n_steps: Number of steps
        :param chunks: With ``l2_data="queue"``, the generations matched (the last q, or with ``real_revert_pin`` the
            reference's in the oldest's place); None, or ``l2_data="all"``: every stored generation
        :return: Statistics to log (the L2 loss before and after)
        """
        chunks = None if self.l2_data == "all" else chunks
        losses = []
        for _ in range(n_steps):
            loss = self.transition.l2_loss(*self._draw_transitions(data, self.batch_size * self.horizon, chunks))
            self._step_transition(self.eta * loss)
            losses.append(loss.mean().item())
        return {"l2_fit_first": losses[0], "l2_fit_last": losses[-1]} if losses else {}

    @th.no_grad()
    def heldout_error(self, data: RealTransitions) -> th.Tensor:
        """
        :return: Each member's L2 term (Eq. tloss) on the newest generation of real data, (K,): held out from every
            member if called before the model is fitted on it (MBPO ranks its elites on held-out data)
        """
        newest = data.last(1)[0]
        return self.transition.l2_loss(newest.obs, newest.actions, newest.next_obs)

    def transition_step(
        self, fake: Segments | None, real_obs: th.Tensor, real_actions: th.Tensor, real_next: th.Tensor,
        real_mask: th.Tensor | None = None,
    ) -> dict:  # fmt: skip
        """
        Update the transition by Eq. (tloss): PPO on the critic's (untruncated) pseudo-reward f over the synthetic
        rollouts, plus eta times the L2 loss on the real triples. With ``model_loss="l2"`` only the L2 term is used.
        Each member is stepped on its own rollouts and real triples.

        :param fake: Synthetic rollouts (with their sampled deltas)
        :param real_obs: Real states, (K, n, obs_dim): member k's in row k
        :param real_actions: Real actions
        :param real_next: Real next states
        :param real_mask: The real rows that exist, (K, n) (None: all)
        :return: Statistics to log
        """
        stats: dict[str, float] = {}
        if self.model_loss == "l2":
            loss = self.transition.l2_loss(real_obs, real_actions, real_next, real_mask)
            self._step_transition(loss)
            return {"l2_loss": loss.mean().item()}
        assert fake is not None and fake.deltas is not None, "model_loss='wgan' needs synthetic rollouts"
        rewards, values, advantages_all, returns = self.advantages(fake)
        (obs, actions, deltas, advantages), fake_mask = pack_rows(
            [fake.obs, fake.actions, fake.deltas, advantages_all], fake.valid
        )
        # one forward a PPO epoch serves both terms: the synthetic rows give log T_phi, the real rows the L2 loss
        n_fake, real_delta = obs.shape[1], self.transition.normalized_delta(real_obs, real_next)
        both_obs = th.cat([obs, real_obs.to(obs.dtype)], dim=1)
        both_actions = th.cat([actions, real_actions.to(actions.dtype)], dim=1)
        old_log_prob = None
        for _ in range(self.n_ppo_epochs):
            mean, log_std = self.transition(both_obs, both_actions)
            log_prob = gaussian_log_prob(mean[:, :n_fake], log_std[:, :n_fake], deltas, self.transition.varying_dims())
            if old_log_prob is None:  # T_phi_old: the model as it sampled, i.e. before its first step on this batch
                old_log_prob = log_prob.detach()
            ppo = ppo_objective(log_prob, old_log_prob, advantages, self.clip_range, fake_mask)
            l2 = l2_distance(mean[:, n_fake:], real_delta, real_mask)
            loss = transition_loss(ppo, l2, self.eta)
            self._step_transition(loss)
        valid = fake.valid.flatten(0, 1)
        value_loss = (values[valid] - returns).pow(2).mean()
        self.value_optimizer.zero_grad()
        value_loss.backward()
        self.value_optimizer.step()
        assert old_log_prob is not None, "model_ppo_epochs >= 1"
        with th.no_grad():
            ratio = probability_ratio(log_prob, old_log_prob)
            ratio = ratio if fake_mask is None else ratio[fake_mask]
        stats.update(
            pseudo_reward=rewards[valid].mean().item(),
            ppo_objective=ppo.mean().item(),
            l2_loss=l2.mean().item(),
            transition_loss=loss.mean().item(),
            ratio_mean=ratio.mean().item(),
            ratio_max=ratio.max().item(),
            clip_fraction=((ratio - 1).abs() > self.clip_range).float().mean().item(),
            value_loss=value_loss.item(),
        )
        return stats

    def update(
        self, data: RealTransitions, policies: Sequence[BasePolicy], chunks: Sequence[Generation] | None = None
    ) -> dict[str, float]:
        """
        One model-imitation update (one of the n_transition of Algorithm 1, line 8): sample, critic step, transition step.

        :param data: The real transitions
        :param policies: The policy queue Q_pi, oldest first
        :param chunks: The generations they collected (None: ``data.last(len(policies))``)
        :return: Statistics to log
        """
        real, fake = self.sample(data, policies, chunks)
        stats: dict[str, float] = {}
        if fake is not None:
            fields = ("obs", "actions", "next_obs")
            if self.critic.n_members:  # each member's critic on that member's rows
                (real_rows, real_valid), (fake_rows, fake_valid) = real.member_rows(*fields), fake.member_rows(*fields)
            else:  # one critic on every member's rows
                (real_rows, real_valid), (fake_rows, fake_valid) = (real.rows(*fields), None), (fake.rows(*fields), None)
            real_features, fake_features = (Critic.features(self.transition, *rows) for rows in (real_rows, fake_rows))
            stats.update(self.critic_step(real_features, fake_features, real_valid, fake_valid))
            stats["synthetic_steps"] = float(fake.valid.sum().item())
        if self.l2_data == "all":
            n_real = int(real.valid.sum()) // self.transition.n_models
            (real_obs, real_actions, real_next), real_mask = self._draw_transitions(data, n_real), None
        else:
            (real_obs, real_actions, real_next), real_mask = real.member_rows("obs", "actions", "next_obs")
        stats.update(self.transition_step(fake, real_obs, real_actions, real_next, real_mask))
        return stats


def _stacked_moments(optimizer: th.optim.Optimizer, state_dict: dict) -> dict:
    """
    Load-state-dict pre-hook of the transition's optimizer: Adam's moments saved for the single model of sb3-mi 0.2.0
    and older, (out, in), are member 0 of the stacked (1, out, in) parameters they now belong to.
    """
    params = [p for group in optimizer.param_groups for p in group["params"]]
    saved_ids = [i for group in state_dict["param_groups"] for i in group["params"]]
    for param, saved_id in zip(params, saved_ids, strict=False):
        for key, value in state_dict["state"].get(saved_id, {}).items():
            if key != "step" and isinstance(value, th.Tensor) and value.dim() == param.dim() - 1:
                state_dict["state"][saved_id][key] = value.unsqueeze(0)
    return state_dict


def mean_stats(history: list[dict[str, float]]) -> dict[str, float]:
    """:return: The mean of each statistic over several updates"""
    return {key: float(np.mean([h[key] for h in history])) for key in history[0]} if history else {}
