"""The packaged settings as a public API (sb3_mi.settings.load_hyperparams, MIAgent.from_zoo)."""

import pytest
import yaml
from sb3_contrib import TRPO
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from sb3_mi import MIAgent
from sb3_mi.settings import ENV_KEYS, HYPERPARAMS_DIR, load_hyperparams


def entries(algo: str) -> dict:
    with open(HYPERPARAMS_DIR / f"{algo}.yml") as file:
        return {env: entry for env, entry in yaml.safe_load(file).items() if env != "default"}


@pytest.mark.parametrize("env_id", sorted(entries("mi")))
def test_mi_settings_match_mi_yml(env_id):
    entry = entries("mi")[env_id]
    settings = load_hyperparams(env_id)
    assert settings.kwargs == {key: value for key, value in entry.items() if key not in ENV_KEYS}
    assert settings.n_timesteps == int(entry["n_timesteps"]) and settings.normalize is None
    assert settings.env_kwargs == entry.get("env_kwargs", {})
    agent = MIAgent.from_zoo(env_id, seed=0)
    for key, value in settings.kwargs.items():
        if key != "policy":
            assert getattr(agent, key) == value, key
    assert agent.env.num_envs == settings.n_envs
    if env_id == "Ant-v5":  # env_kwargs reach the env: no contact forces in the observation
        assert agent.observation_space.shape == (27,)


def test_from_zoo_overrides_and_default_entry():
    agent = MIAgent.from_zoo("InvertedPendulum-v5", seed=1, n_real_steps=300, verbose=0)
    assert agent.n_real_steps == 300 and agent.n_policy == 50 and agent.clip_terminates and agent.seed == 1
    settings = load_hyperparams("Humanoid-v5")  # not listed: the yml's default entry, as rl-zoo3 does
    assert settings.kwargs["n_transition"] == 100 and settings.n_timesteps == 100_000


@pytest.mark.parametrize("algo, cls", [("trpo", TRPO), ("ppo", PPO)])
def test_trpo_and_ppo_entries_build_with_their_envs(algo, cls):
    for env_id, entry in entries(algo).items():
        settings = load_hyperparams(env_id, algo)
        model = settings.build(seed=0)
        assert isinstance(model, cls), env_id
        assert isinstance(model.get_env(), VecNormalize) == bool(entry.get("normalize", False)), env_id
        assert model.get_env().num_envs == entry.get("n_envs", 1)
        assert model.n_steps == entry.get("n_steps", model.n_steps)
        if "policy_kwargs" in entry:  # a python string in the yml, an object here
            assert isinstance(settings.kwargs["policy_kwargs"], dict)
        if entry.get("normalize"):
            assert model.get_env().gamma == settings.kwargs.get("gamma", 0.99)  # the algorithm's discount, as rl-zoo3
            eval_env = settings.make_env(0, eval_env=True)
            assert not eval_env.training and not eval_env.norm_reward and eval_env.num_envs == 1


def test_action_noise_and_schedules():
    with pytest.raises(ValueError, match="Unknown noise_type"):
        load_hyperparams("Pendulum-v1", "trpo", {"noise_type": "pink"}).build(seed=0)
    settings = load_hyperparams("Pendulum-v1", "ppo", {"learning_rate": "lin_0.001"})
    assert settings.kwargs["learning_rate"](0.5) == pytest.approx(0.0005)
