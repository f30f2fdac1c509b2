"""Real collection (Algorithm 1, line 4): the current policy acts in the real env and D_i is stored."""

import time
from typing import TYPE_CHECKING

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import obs_as_tensor

from sb3_mi.candidates import CandidateScoring
from sb3_mi.data import whole_episode_returns

if TYPE_CHECKING:
    from sb3_mi.agent import MIAgent


def policy_actions(
    agent: "MIAgent", acting: np.ndarray, scoring: CandidateScoring | None
) -> tuple[th.Tensor, np.ndarray | None]:
    """
    :param agent: The MIAgent
    :param acting: The envs whose episode acts by the policy's mean action (``real_score_episodes``)
    :param scoring: ``real_candidates``' scoring of this collection (None: off)
    :return: The actions of the real envs at their current observations (the policy's draws, its mean action in the
        ``acting`` envs, a candidate's mean action in the envs scoring it; NaN if the policy's parameters are), and the
        candidate each env acts by (None without ``scoring``)
    """
    n_envs, shape = len(acting), agent.action_space.shape
    by = None if scoring is None else np.full(n_envs, scoring.current)
    try:
        with th.no_grad():  # the policy's own actions (the draws of its forward pass, without the value net)
            obs = obs_as_tensor(agent._last_obs, agent.device)  # type: ignore[arg-type]
            assert isinstance(obs, th.Tensor)  # MIAgent's validate_spaces refuses any space but a Box
            distribution = agent.policy.get_distribution(obs)
            actions = distribution.get_actions().reshape((n_envs, *shape))
            if acting.any():  # real_score_episodes: these envs act by the mean action
                mask = th.as_tensor(acting, device=actions.device)
                actions[mask] = distribution.get_actions(deterministic=True).reshape(actions.shape)[mask]
            if scoring is not None:  # real_candidates: the scoring envs act by their candidate's mean action
                by = scoring.act(obs, actions, np.array(agent._last_episode_starts, dtype=bool))
    except ValueError as error:  # torch's distributions refuse NaN parameters
        actions = th.full((n_envs, *shape), float("nan"))
        if all(th.isfinite(param).all() for param in agent.policy.parameters()):
            raise error
    return actions, by


def collect_real(agent: "MIAgent", callback: BaseCallback, n_steps: int) -> bool:
    """
    Act with the agent's current policy in the real env for ``n_steps`` steps (rounded up to a multiple of the number of
    envs), store D_i with the true last observations of finished episodes, keep the returns of the episodes that began
    and ended in it (``real_returns``) and update the state normaliser. With ``real_score_episodes`` k > 0 (not in the
    paper), each env's first k episodes that begin in the collection act by the policy's mean action (the deterministic
    action the policy is evaluated by) and ``real_returns`` holds their returns alone; their steps are stored in D_i as
    the others are. With ``real_candidates`` (not in the paper), the episodes that begin while a candidate is unscored
    act by the candidates' mean actions, one each, and the policy becomes the best of them once all are scored
    (:class:`sb3_mi.candidates.CandidateScoring`); the steps of the others are no real segments of the model imitation.
    With ``real_champion_at``, the ``learn`` call's last collection scores the champion too (:mod:`sb3_mi.champion`).
    Like SB3's ``collect_rollouts``, it calls the user's callbacks after every real vector step and counts
    ``num_timesteps``.

    :param agent: The MIAgent
    :param callback: The user's callbacks
    :param n_steps: Number of real steps to collect
    :return: False if a callback asked to stop training
    """
    assert agent.env is not None and agent._last_obs is not None, "No real env: call set_env() before learn()"
    start, env, n_envs = time.perf_counter(), agent.env, agent.env.num_envs
    n_iters = -(-n_steps // n_envs)
    keys = ("obs", "actions", "rewards", "next", "terminated", "truncated", "episode_starts")
    record: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    owed = np.full(n_envs, agent.real_score_episodes)  # real_score_episodes: the mean-action episodes each env still owes
    acting = np.array(agent._last_episode_starts, dtype=bool) & (owed > 0)  # envs whose episode acts by the mean action
    scored, acted_by = [], []  # acted_by: the candidate each env's step acted by (real_candidates)
    final = agent.num_timesteps + n_iters * n_envs >= agent._total_timesteps  # the learn call's last collection
    scoring = agent.candidate_scoring(n_envs, final)  # real_candidates: the policies this collection chooses among
    agent.policy.set_training_mode(False)
    callback.on_rollout_start()
    continue_training = True
    for step in range(n_iters):
        if agent.use_sde and (step == 0 or (agent.sde_sample_freq > 0 and step % agent.sde_sample_freq == 0)):
            agent.policy.reset_noise(n_envs)  # as SB3's collect_rollouts samples gSDE's exploration matrices
        actions, by = policy_actions(agent, acting, scoring)
        if by is not None:
            acted_by.append(by)
        clipped_actions = np.clip(actions.cpu().numpy(), agent.action_space.low, agent.action_space.high)
        if not np.all(np.isfinite(clipped_actions)):
            raise FloatingPointError(
                f"The policy produced non-finite actions at generation {agent.generation}, step {step} of its real "
                "collection: its parameters hold NaN/inf. Training stopped before sending them to the real env."
            )
        new_obs, rewards, dones, infos = env.step(clipped_actions)
        agent.num_timesteps += n_envs
        next_obs = np.array(new_obs, copy=True)
        truncated = np.array([info.get("TimeLimit.truncated", False) for info in infos], dtype=bool)
        for i in np.flatnonzero(dones):
            next_obs[i] = infos[i]["terminal_observation"]
        if not np.all(np.isfinite(next_obs)) or not np.all(np.isfinite(rewards)):
            raise ValueError(
                f"The real env returned a non-finite observation or reward at generation {agent.generation}, "
                f"step {step} of its collection ({agent.num_timesteps} real steps in all). MIAgent cannot learn a "
                "model from NaN/inf states: check the env, or wrap it to end the episode on such states."
            )
        values = (
            agent._last_obs,
            clipped_actions,
            rewards,
            next_obs,
            dones & ~truncated,
            truncated,
            agent._last_episode_starts,
        )
        for key, value in zip(record, values, strict=True):
            record[key].append(np.array(value, copy=True))
        scored.append(acting)
        if scoring is not None and scoring.observe(rewards, dones):  # every candidate scored: go on with the best
            agent.adopt_candidate(scoring)
            if agent.use_sde:
                agent.policy.reset_noise(n_envs)  # the chosen policy explores by exploration matrices of its own std
        owed -= dones & acting  # a mean-action episode ended: the env owes one fewer
        acting = np.where(dones, owed > 0, acting)  # the next episode acts by the mean action while the env owes one
        callback.update_locals(locals())
        agent._update_info_buffer(infos, dones)
        agent._last_obs, agent._last_episode_starts = new_obs, dones  # type: ignore[assignment]
        if not callback.on_step():
            continue_training = False
            break
    callback.on_rollout_end()
    data = {key: np.stack(values) for key, values in record.items()}
    imitable = None  # real_candidates: the steps of the queued policy alone are the model imitation's real segments
    if scoring is not None:
        if scoring.chosen is None:  # the collection ended before every candidate had a whole episode
            scoring.choose()
            agent.adopt_candidate(scoring)
        imitable = np.stack(acted_by)[: len(data["rewards"])] == scoring.chosen
    chunk = agent.real_data.add(
        agent.generation, data["obs"], data["actions"], data["rewards"], data["next"], data["terminated"],
        data["truncated"], data["episode_starts"], imitable=imitable,
    )  # fmt: skip
    agent.end_candidates(scoring)
    ends = data["terminated"] | data["truncated"]
    starts = data["episode_starts"]
    if agent.real_score_episodes > 0:  # the mean-action episodes alone
        scored_steps = np.stack(scored)
        ends, starts = ends & scored_steps, starts & scored_steps
    agent.real_returns = whole_episode_returns(data["rewards"], ends, starts)  # real_revert_tolerance's score
    if agent.real_score_episodes > 0 and len(agent.real_returns) > 0:
        agent.logger.record("real/mean_action_return", float(np.mean(agent.real_returns)))
    agent.transition.observe(chunk.obs, chunk.next_obs)
    agent.timings["real_collection"] += time.perf_counter() - start
    return continue_training
