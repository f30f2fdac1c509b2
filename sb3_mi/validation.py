"""Checks of MIAgent's settings and spaces, made at construction time with messages that say what to do."""

from typing import Any

from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecNormalize


def validate_settings(agent: Any) -> None:
    """
    :param agent: An MIAgent whose constructor arguments are set
    :raises ValueError: On an inconsistent setting, naming it and the accepted values
    """
    positive = ("n_real_steps", "n_epochs", "n_transition", "n_policy", "horizon", "n_queue", "n_dream_envs", "dream_horizon")
    for name in (*positive, "model_batch_size", "model_ppo_epochs"):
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
    for name in ("eta", "lambda_gp", "delta", "ent_coef"):
        if getattr(agent, name) < 0:
            raise ValueError(f"{name} must be >= 0, got {getattr(agent, name)}")
    if agent.state_clip is not None and agent.state_clip < 0:
        raise ValueError(f"state_clip must be >= 0 or None, got {agent.state_clip}")
    for name in ("reward_fn", "termination_fn"):
        if getattr(agent, name) is not None and not callable(getattr(agent, name)):
            raise ValueError(f"{name} must be a callable (obs, action, next_obs) -> tensor of shape (batch,), or None")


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
