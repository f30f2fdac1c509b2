"""The dream environments: the env checkers, batched stepping, SB3 truncation conventions, other algorithms."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_mi import DreamEnv, DreamVecEnv, MIAgent


@pytest.fixture(scope="module")
def trained_agent():
    from conftest import TINY

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **TINY)
    return agent.learn(400)


def test_dream_env_passes_the_checkers(trained_agent):
    env = trained_agent.make_dream_env()
    assert isinstance(env, DreamEnv)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)


def test_dream_spaces_equal_the_real_ones():
    env = gym.make("InvertedPendulum-v5")
    agent = MIAgent("MlpPolicy", env, seed=0, n_real_steps=50, n_transition=1, n_policy=1, n_steps=8, n_dream_envs=2)
    agent.learn(50)
    dream = agent.dream_env
    assert dream.observation_space == env.observation_space and dream.action_space == env.action_space
    obs = dream.reset()
    assert obs.dtype == np.float64 and obs.shape == (2, 4)
    assert all(env.observation_space.contains(o) for o in obs)


def test_dream_vec_env_is_one_batched_mean_step(trained_agent):
    dream: DreamVecEnv = trained_agent.dream_env
    obs = dream.reset()
    actions = np.stack([dream.action_space.sample() for _ in range(dream.num_envs)])
    next_obs, rewards, dones, infos = dream.step(actions)
    obs_t, act_t = th.as_tensor(obs), th.as_tensor(actions).double()
    low, high = trained_agent.dynamics.state_bounds()
    expected = trained_agent.transition.predict_mean(obs_t, act_t).clamp(low, high)
    assert (low >= th.as_tensor(dream.observation_space.low)).all() and (
        high <= th.as_tensor(dream.observation_space.high)
    ).all()
    np.testing.assert_allclose(next_obs[~dones], expected.numpy()[~dones], rtol=1e-6)
    # Pendulum's reward is a function of (s, a): the dream uses the registered one
    expected_r = -(np.arctan2(obs[:, 1], obs[:, 0]) ** 2 + 0.1 * obs[:, 2] ** 2 + 0.001 * np.clip(actions[:, 0], -2, 2) ** 2)
    np.testing.assert_allclose(rewards, expected_r, rtol=1e-5, atol=1e-6)
    assert all("episode" not in info for info in infos)


def test_dream_horizon_truncates_the_sb3_way(trained_agent):
    dream: DreamVecEnv = trained_agent.dream_env
    dream.reset()
    for step in range(dream.max_episode_steps):
        _, _, dones, infos = dream.step(np.zeros((dream.num_envs, 1), dtype=np.float32))
        if step < dream.max_episode_steps - 1:
            assert not dones.any()  # Pendulum never terminates
    assert dones.all()
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == (3,)
    assert len(dream.episode_returns) >= dream.num_envs


def test_dream_reset_is_reproducible(trained_agent):
    env = trained_agent.make_dream_env()
    first, _ = env.reset(seed=3)
    second, _ = env.reset(seed=3)
    np.testing.assert_array_equal(first, second)


def test_dream_needs_real_data():
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, n_dream_envs=2)
    with pytest.raises(RuntimeError, match="no start states"):
        agent.dream_env.reset()


@pytest.mark.parametrize("algo", [PPO, SAC])
def test_other_algorithms_train_in_the_dream(trained_agent, algo):
    env = trained_agent.make_dream_env(max_episode_steps=20)
    kwargs = dict(n_steps=32, batch_size=16) if algo is PPO else dict(learning_starts=10, batch_size=16)
    model = algo("MlpPolicy", env, policy_kwargs=dict(net_arch=[16]), seed=0, **kwargs).learn(64)
    assert model.num_timesteps >= 64


def test_dream_can_start_from_initial_states(tiny):
    agent = MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=0, dream_initial_fraction=1.0, **tiny).learn(200)
    initial = agent.real_data.initial_obs()
    chunk = agent.real_data.generations[0]
    assert len(initial) == int(chunk.episode_starts.sum()) >= 2  # a random policy ends episodes within tens of steps
    obs = agent.dream_env.reset()
    # every dream episode starts from one of the real initial states
    assert all(any(np.array_equal(o, i) for i in initial.numpy()) for o in obs)


@pytest.mark.parametrize("clip_truncates", [False, True])
def test_runaway_dream_states_are_clipped_counted_and_optionally_cut(clip_truncates):
    from conftest import TINY

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, clip_truncates=clip_truncates, **TINY).learn(200)
    with th.no_grad():  # a model that runs away: every predicted delta is 1000 state-stds
        agent.transition.net[-1].bias[: agent.transition.obs_dim] = 1000.0
    dream: DreamVecEnv = agent.dream_env
    dream.reset()
    before = agent.dynamics.n_clipped
    next_obs, _, dones, infos = dream.step(np.zeros((dream.num_envs, 1), dtype=np.float32))
    low, high = (bound.numpy() for bound in agent.dynamics.state_bounds())
    states = np.stack([info.get("terminal_observation", obs) for info, obs in zip(infos, next_obs, strict=True)])
    assert (states <= high + 1e-6).all() and (states >= low - 1e-6).all()
    assert np.isclose(states, high, atol=1e-5).any(axis=1).all()  # pinned at the bound, not at 1000 stds
    assert agent.dynamics.n_clipped - before == dream.num_envs
    if clip_truncates:
        assert dones.all() and all(info["TimeLimit.truncated"] for info in infos)
    else:
        assert not dones.any()
