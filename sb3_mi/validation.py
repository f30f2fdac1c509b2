"""Checks of MIAgent's settings and spaces, made at construction time with messages that say what to do."""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecNormalize


def validate_settings(agent: Any) -> None:
    """
    :param agent: An MIAgent whose constructor arguments are set
    :raises ValueError: On an inconsistent setting, naming it and the accepted values
    """
    positive = ("n_real_steps", "n_epochs", "n_transition", "n_policy", "horizon", "n_queue", "n_dream_envs", "dream_horizon")
    for name in (*positive, "model_batch_size", "model_ppo_epochs", "real_candidate_episodes"):
        value = getattr(agent, name)
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if not 0 < agent.sigma_min <= agent.sigma_max:
        raise ValueError(
            f"The policy std bounds need 0 < sigma_min <= sigma_max, got sigma_min={agent.sigma_min}, "
            f"sigma_max={agent.sigma_max} (the paper uses 0.1 and 0.3)"
        )
    if agent.model_loss not in ("wgan", "l2"):
        raise ValueError(
            f"model_loss must be 'wgan' (Model Imitation) or 'l2' (the L2-only ablation), got {agent.model_loss!r}"
        )
    if not isinstance(agent.max_rollbacks, int) or agent.max_rollbacks < 1:
        raise ValueError(f"max_rollbacks must be an integer >= 1, got {agent.max_rollbacks!r}")
    for name in ("n_l2_steps", "policy_reset_every", "real_score_episodes", "real_candidates"):  # 0: none, never
        value = getattr(agent, name)
        if not isinstance(value, int) or value < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    validate_revert_settings(agent)
    if agent.l2_data not in ("queue", "all"):
        raise ValueError(
            f"l2_data must be 'queue' (the last q generations) or 'all' (all real data kept), got {agent.l2_data!r}"
        )
    for name in ("eta", "lambda_gp", "delta", "ent_coef"):
        if getattr(agent, name) < 0:
            raise ValueError(f"{name} must be >= 0, got {getattr(agent, name)}")
    validate_dream_settings(agent)
    validate_ensemble_settings(agent)
    for name in ("reward_fn", "termination_fn"):
        if getattr(agent, name) is not None and not callable(getattr(agent, name)):
            raise ValueError(f"{name} must be a callable (obs, action, next_obs) -> tensor of shape (batch,), or None")


def validate_revert_settings(agent: Any) -> None:
    """
    :param agent: An MIAgent whose constructor arguments are set
    :raises ValueError: If ``real_revert_tolerance``, ``real_revert_shrink``, ``real_revert_noise``,
        ``real_revert_last``, ``real_revert_after_gain`` or ``real_revert_pin`` is invalid, or set beside an option that
        also replaces the policy
    """
    tolerance = agent.real_revert_tolerance
    if tolerance is not None and not tolerance >= 0:
        raise ValueError(f"real_revert_tolerance must be >= 0 or None, got {tolerance!r}")
    if not 0 < agent.real_revert_shrink <= 1 or (agent.real_revert_shrink < 1 and tolerance is None):
        raise ValueError(
            f"real_revert_shrink must be in (0, 1] (1: off), and below 1 only with real_revert_tolerance set, got "
            f"{agent.real_revert_shrink!r} with real_revert_tolerance={tolerance!r}"
        )
    if not agent.real_revert_noise >= 0 or (agent.real_revert_noise > 0 and tolerance is None):
        raise ValueError(
            f"real_revert_noise must be >= 0 (0: off), and above 0 only with real_revert_tolerance set, got "
            f"{agent.real_revert_noise!r} with real_revert_tolerance={tolerance!r}"
        )
    if agent.real_revert_after_gain and tolerance is None:
        raise ValueError(
            "real_revert_after_gain delays the reverts of real_revert_tolerance: set real_revert_tolerance (0.1, ...) or "
            "real_revert_after_gain=False"
        )
    if agent.real_revert_last and tolerance is None and not agent.real_candidates:
        raise ValueError(
            "real_revert_last ends learn on the real check of real_revert_tolerance or real_candidates: set one of them "
            "(real_revert_tolerance=0.1, real_candidates=2, ...) or real_revert_last=False"
        )
    if agent.real_revert_pin and (tolerance is None or agent.n_queue < 2):
        raise ValueError(
            "real_revert_pin keeps real_revert_tolerance's reference generation in the model imitation's queue beside "
            f"newer ones: set real_revert_tolerance (0.1, ...) and n_queue >= 2 (got real_revert_tolerance={tolerance!r}, "
            f"n_queue={agent.n_queue!r}) or real_revert_pin=False"
        )
    if agent.real_candidates_average and not agent.real_candidates:
        raise ValueError(
            "real_candidates_average ranks the start among real_candidates' copies: set real_candidates (2, ...) or "
            "real_candidates_average=False"
        )
    if agent.real_candidate_episodes > 1 and not agent.real_candidates:
        raise ValueError(
            "real_candidate_episodes scores real_candidates' copies: set real_candidates (2, ...) or real_candidate_episodes=1"
        )
    if agent.real_candidate_spacing not in ("even", "geometric"):
        raise ValueError(
            f"real_candidate_spacing must be 'even' or 'geometric' (most copies early), got {agent.real_candidate_spacing!r}"
        )
    if agent.real_candidates:
        for name, off in (("real_revert_tolerance", None), ("real_score_episodes", 0), ("policy_reset_every", 0)):
            if getattr(agent, name) != off:
                raise ValueError(
                    f"real_candidates chooses the policy by its own mean-action episodes in each real collection; "
                    f"{name} also decides the policy or its episodes there: set one of them ({name}={off!r} or "
                    "real_candidates=0; real_candidate_episodes scores each candidate by several episodes)"
                )
    at = agent.real_champion_at
    if at is not None and not (isinstance(at, int) and at >= 0 and agent.real_candidates and agent.real_revert_last):
        raise ValueError(
            f"real_champion_at (real steps, an integer >= 0) sets a champion aside that the last real collection of each "
            f"learn call scores beside the candidates: it needs real_candidates >= 1 and real_revert_last=True (got "
            f"real_champion_at={at!r}, real_candidates={agent.real_candidates!r}, real_revert_last={agent.real_revert_last!r})"
        )
    if tolerance is not None and agent.policy_reset_every > 0:
        raise ValueError(
            "real_revert_tolerance and policy_reset_every both replace the policy once a generation's data are "
            "collected: set one of them (real_revert_tolerance=None or policy_reset_every=0)"
        )


def validate_ensemble_settings(agent: Any) -> None:
    """
    :param agent: An MIAgent whose constructor arguments are set
    :raises ValueError: If a setting of the ensemble (``n_models`` and how the dream uses the members) is invalid
    """
    if not isinstance(agent.n_models, int) or agent.n_models < 1:
        raise ValueError(f"n_models must be an integer >= 1 (1: a single model, as in the paper), got {agent.n_models!r}")
    if agent.dream_member not in ("random", "mean", "elite"):
        raise ValueError(
            f"dream_member must be 'random' (a member drawn per env per step), 'mean' (the members' mean) or 'elite' "
            f"(drawn among the n_elites best on held-out data), got {agent.dream_member!r}"
        )
    if agent.n_elites is not None and not (isinstance(agent.n_elites, int) and 1 <= agent.n_elites <= agent.n_models):
        raise ValueError(f"n_elites must be an integer in [1, n_models={agent.n_models}] or None, got {agent.n_elites!r}")
    if agent.disagreement_penalty < 0:
        raise ValueError(f"disagreement_penalty must be >= 0 (0: off), got {agent.disagreement_penalty}")
    if agent.disagreement_truncate is not None and agent.disagreement_truncate <= 0:
        raise ValueError(f"disagreement_truncate must be > 0 or None (off), got {agent.disagreement_truncate}")
    if agent.disagreement_halt is not None and agent.disagreement_halt <= 0:
        raise ValueError(f"disagreement_halt must be > 0 or None (off), got {agent.disagreement_halt}")
    if not isinstance(agent.validation_freq, int) or agent.validation_freq < 1:
        raise ValueError(f"validation_freq must be an integer >= 1, got {agent.validation_freq!r}")
    if not 0.0 <= agent.validation_ratio <= 1.0:
        raise ValueError(f"validation_ratio must be in [0, 1], got {agent.validation_ratio}")
    if agent.validation_revert and not agent.policy_validation:
        raise ValueError("validation_revert=True reverts failed checks of policy_validation: set policy_validation=True too")
    if agent.validation_revert and agent.keep_best_policy:
        raise ValueError(
            "validation_revert=True and keep_best_policy=True both choose the policy an epoch ends on: set one of them"
        )
    if agent.keep_generation_start and not agent.keep_best_policy:
        raise ValueError("keep_generation_start=True adds a candidate to keep_best_policy's selection: set it True too")
    if agent.validation_starts is not None and not (isinstance(agent.validation_starts, int) and agent.validation_starts >= 1):
        raise ValueError(f"validation_starts must be an integer >= 1 or None (n_dream_envs), got {agent.validation_starts!r}")


def validate_dream_settings(agent: Any) -> None:
    """
    :param agent: An MIAgent whose constructor arguments are set
    :raises ValueError: If a setting of the dream (its discounts, start states, state box, how a clipped episode ends) is
        invalid
    """
    for step, gamma in (agent.gamma_schedule or {}).items():
        if not isinstance(step, int) or step < 0 or not 0 < gamma <= 1:
            raise ValueError(
                f"gamma_schedule maps real steps (integers >= 0) to discounts in (0, 1], like {{30_000: 0.999}}; got "
                f"{agent.gamma_schedule!r}"
            )
    if not 0.0 <= agent.dream_initial_fraction <= 1.0:
        raise ValueError(f"dream_initial_fraction must be in [0, 1], got {agent.dream_initial_fraction}")
    if agent.state_clip is not None and agent.state_clip < 0:
        raise ValueError(f"state_clip must be >= 0 or None, got {agent.state_clip}")
    if agent.clip_terminates and agent.clip_truncates:
        raise ValueError("clip_terminates and clip_truncates both decide how a clipped dream episode ends: choose one")
    if agent.clip_terminates and agent.state_clip is None:
        raise ValueError("clip_terminates ends dream episodes that leave the real data's box: it needs a state_clip")


def validate_spaces(observation_space: spaces.Space, action_space: spaces.Space, vec_normalize: VecNormalize | None) -> None:
    """
    :param observation_space: The real env's observation space
    :param action_space: The real env's action space
    :param vec_normalize: The VecNormalize wrapper of the real env, if any
    :raises ValueError: If MIAgent cannot model the env
    """
    if not isinstance(action_space, spaces.Box):
        raise ValueError(
            f"MIAgent supports continuous (Box) action spaces only, got {action_space}: the Gaussian transition model "
            "reads real-valued actions. For discrete actions use a model-free algorithm (PPO, TRPO) instead."
        )
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(
            f"MIAgent supports flat Box observation spaces only (a state vector), got {observation_space}. "
            "Flatten the observation with gymnasium.wrappers.FlattenObservation, or use a model-free algorithm for images."
        )
    if vec_normalize is not None and vec_normalize.norm_obs:
        raise ValueError(
            "VecNormalize(norm_obs=True) is not supported: MIAgent keeps its own state normaliser and its dream env serves "
            "raw states. Use VecNormalize(norm_obs=False) (rewards may be normalised) or no VecNormalize."
        )


def env_id_of(env: VecEnv) -> str | None:
    """:return: The gymnasium id of the (first) real env, if it has a spec"""
    try:
        spec = env.get_attr("spec", indices=[0])[0]
    except (AttributeError, IndexError):
        return None
    return getattr(spec, "id", None)


def check_env_fns(reward_fn: Any, termination_fn: Any, observation_space: spaces.Box, action_space: spaces.Box) -> None:
    """
    Call the dream's reward and termination functions once on a small batch of the spaces' samples, so a wrong output
    is found before any training time is spent.

    :param reward_fn: Batched reward (obs, action, next_obs) -> (batch,) float
    :param termination_fn: Batched termination (obs, action, next_obs) -> (batch,) bool
    :param observation_space: The real env's observation space
    :param action_space: The real env's action space
    :raises ValueError: On a wrong shape, dtype or non-finite reward
    """
    dtype = th.float64 if observation_space.dtype == np.float64 else th.float32
    obs, next_obs = (th.as_tensor(np.stack([observation_space.sample() for _ in range(3)]), dtype=dtype) for _ in range(2))
    actions = th.as_tensor(np.stack([action_space.sample() for _ in range(3)]))
    hint = "it must map tensors obs (batch, obs_dim), action (batch, act_dim), next_obs (batch, obs_dim) to"
    reward = reward_fn(obs, actions, next_obs)
    if not isinstance(reward, th.Tensor) or reward.shape != (3,) or not reward.is_floating_point():
        got = f"{type(reward).__name__} {getattr(reward, 'shape', '')} {getattr(reward, 'dtype', '')}"
        raise ValueError(f"reward_fn returned {got} for a batch of 3: {hint} a float tensor of shape (batch,)")
    if not th.isfinite(reward).all():
        raise ValueError(f"reward_fn returned non-finite rewards {reward.tolist()} for a batch of the spaces' samples")
    terminated = termination_fn(obs, actions, next_obs)
    if not isinstance(terminated, th.Tensor) or terminated.shape != (3,) or terminated.dtype != th.bool:
        got = f"{type(terminated).__name__} {getattr(terminated, 'shape', '')} {getattr(terminated, 'dtype', '')}"
        raise ValueError(f"termination_fn returned {got} for a batch of 3: {hint} a bool tensor of shape (batch,)")


CRITIC_STATS = ("critic_loss", "hinge_loss", "gradient_penalty", "w1_estimate")


def check_finite_stats(stats: dict[str, float], generation: int, n_rollbacks: int = 0) -> None:
    """
    :param stats: The statistics of one model-imitation update
    :param generation: The current generation, for the message
    :param n_rollbacks: The rollbacks in a row that came before (for the message)
    :raises FloatingPointError: If a statistic is NaN or infinite, naming the model (critic or transition) that produced it
    """
    bad = sorted(key for key, value in stats.items() if not np.isfinite(value))
    if bad:
        part = "critic" if any(key in CRITIC_STATS for key in bad) else "transition"
        after = f" in {n_rollbacks} updates in a row (each rolled back)" if n_rollbacks else ""
        raise FloatingPointError(
            f"The {part} model produced non-finite values ({', '.join(bad)}) at generation {generation}{after}. "
            "Training stopped rather than continue on NaN: lower model_learning_rate / critic_learning_rate or eta."
        )
