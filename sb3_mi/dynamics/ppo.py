"""
The transition's PPO (the model is the generator, its MDP's reward the critic's pseudo-reward): GAE over masked short
rollouts, the bounded probability ratio, L_PPO of Eq. (obj_ppo) and L_transition of Eq. (tloss).
"""

import torch as th

from sb3_mi.dynamics.ensemble import masked_mean


def gae(rewards: th.Tensor, values: th.Tensor, valid: th.Tensor, gamma: float, gae_lambda: float) -> th.Tensor:
    """
    Generalised advantage estimation (Schulman et al., 2016) over finite, masked rollouts: the hat A_t of Eq. (obj_ppo)
    for the transition MDP whose reward is the pseudo-reward f(s_t, a_t, s_{t+1}). A rollout ends at its last valid
    step and is not bootstrapped: the short-trajectory objective is a finite sum.

    :param rewards: Pseudo-rewards (batch, horizon)
    :param values: Value estimates (batch, horizon)
    :param valid: Step masks (batch, horizon)
    :param gamma: Discount factor
    :param gae_lambda: GAE lambda
    :return: Advantages (batch, horizon), zero on invalid steps
    """
    mask = valid.to(rewards.dtype)
    advantages = th.zeros_like(rewards)
    next_advantage = th.zeros_like(rewards[:, 0])
    next_value = th.zeros_like(rewards[:, 0])
    next_mask = th.zeros_like(rewards[:, 0])
    for step in reversed(range(rewards.shape[1])):
        td_error = rewards[:, step] + gamma * next_value * next_mask - values[:, step]
        next_advantage = (td_error + gamma * gae_lambda * next_mask * next_advantage) * mask[:, step]
        advantages[:, step] = next_advantage
        next_value, next_mask = values[:, step], mask[:, step]
    return advantages


LOG_RATIO_BOUND = 20.0
"""``|log r_t|`` is bounded by this before the exp: e^20 ~ 5e8 is far beyond any ratio the clipped objective can use, and
float32 overflows at e^88 (a model whose std sits near its floor gives log-ratios of hundreds on one noisy batch)."""


def probability_ratio(log_prob: th.Tensor, old_log_prob: th.Tensor) -> th.Tensor:
    """
    :return: r_t = T_phi / T_phi_old = exp(log_prob - old_log_prob), its log bounded by ``LOG_RATIO_BOUND`` first (past the
        bound the ratio is constant: no gradient flows through a ratio that large, as none flows through a clipped one)
    """
    return th.exp((log_prob - old_log_prob).clamp(-LOG_RATIO_BOUND, LOG_RATIO_BOUND))


def ppo_objective(
    log_prob: th.Tensor, old_log_prob: th.Tensor, advantages: th.Tensor, clip_range: float, mask: th.Tensor | None = None
) -> th.Tensor:
    """
    L_PPO of Eq. (obj_ppo): E_t[min(r_t A_t, clip(r_t, 1 - eps, 1 + eps) A_t)], r_t = T_phi(s_{t+1}|s_t,a_t) / T_phi_old(...).

    :param log_prob: log T_phi of the sampled transitions, (n,) or (K, n): each member's own
    :param old_log_prob: log T_phi_old of the same transitions (at sampling time)
    :param advantages: Advantages
    :param clip_range: epsilon
    :param mask: The rows that exist, (K, n) (None: all)
    :return: The objective, to maximise: a scalar for (n,) inputs, one a member for (K, n)
    """
    ratio = probability_ratio(log_prob, old_log_prob)
    return masked_mean(th.min(ratio * advantages, th.clamp(ratio, 1 - clip_range, 1 + clip_range) * advantages), mask)


def transition_loss(ppo: th.Tensor, l2: th.Tensor, eta: float) -> th.Tensor:
    """:return: L_transition = -L_PPO + eta * L_l2, Eq. (tloss)"""
    return -ppo + eta * l2
