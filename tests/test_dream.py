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
        agent.transition.net[-1].bias[:, : agent.transition.obs_dim] = 1000.0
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


def test_clips_at_the_data_box_are_told_from_clips_at_the_space_bounds():
    from conftest import TINY

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, state_clip=0.1, **TINY).learn(200)
    agent.dynamics.state_bounds()
    data_high = agent.dynamics._data_bounded[1]
    # 200 random steps: sin(theta) reaches its space bound 1, cos(theta) (the pole never upright) stays below 0.7
    assert data_high[0] and not data_high[1], "the precondition on Pendulum's data box no longer holds"
    dream: DreamVecEnv = agent.dream_env
    for dim, leaves_data in ((1, False), (0, True)):
        with th.no_grad():  # one dimension runs away: its predicted delta is 1000 state-stds
            agent.transition.net[-1].bias[:, :3] = 0.0
            agent.transition.net[-1].bias[:, dim] = 1000.0
        dream.reset()
        clipped, left = agent.dynamics.n_clipped, agent.dynamics.n_left_data
        dream.step(np.zeros((dream.num_envs, 1), dtype=np.float32))
        assert agent.dynamics.n_clipped - clipped == dream.num_envs
        assert agent.dynamics.n_left_data - left == (dream.num_envs if leaves_data else 0)


@pytest.mark.parametrize("project_states", [True, False])
def test_dream_states_are_projected_onto_the_unit_circle(project_states, tmp_path):
    from conftest import TINY

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, project_states=project_states, **TINY).learn(200)
    agent.save(tmp_path / "agent.zip")  # the setting is saved, and load can change it
    assert (MIAgent.load(tmp_path / "agent.zip").dynamics.project_fn is not None) == project_states
    assert MIAgent.load(tmp_path / "agent.zip", project_states=False).dynamics.project_fn is None
    with th.no_grad():  # a model whose every step shrinks (cos, sin) by about half a state-std: off the unit circle
        agent.transition.net[-1].bias[:, :2] = -0.5
    dream: DreamVecEnv = agent.dream_env
    obs = dream.reset()
    for _ in range(5):
        obs, _, _, _ = dream.step(np.zeros((dream.num_envs, 1), dtype=np.float32))
    radius = np.hypot(obs[:, 0], obs[:, 1])
    if project_states:  # the angle of the model's prediction, on the circle every real observation lies on
        assert np.allclose(radius, 1.0, atol=1e-5)
    else:
        assert not np.allclose(radius, 1.0, atol=1e-2)


def test_pessimistic_halt_reward():
    from sb3_mi.dream import pessimistic_halt_reward

    # worst real reward -2, gamma 0.5, 3 steps left at most: -2 * (1 + 0.5 + 0.25)
    assert pessimistic_halt_reward(lambda: -2.0, 0.5, 3)() == pytest.approx(-3.5)
    assert pessimistic_halt_reward(lambda: -2.0, 1.0, 3)() == pytest.approx(-6.0)
    assert pessimistic_halt_reward(lambda: 1.0, 0.99, 200)() == 0.0  # rewards never negative: a plain termination


def test_leaving_the_data_box_halts_with_the_pessimistic_reward():
    from conftest import TINY

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, clip_terminates=True, state_clip=0.1, **TINY).learn(200)
    halt = agent.dynamics.halt_reward()
    assert halt == pytest.approx(agent.real_data.worst_reward() * (1 - 0.99**50) / (1 - 0.99)) and halt < -100
    dream: DreamVecEnv = agent.dream_env
    dream.reset()
    states = dream.states.clone()
    # with state_clip 0.1 the data's box bounds thdot from below (above the space's -8): thdot running away is a halt
    agent.dynamics.state_bounds()
    assert agent.dynamics._data_bounded[0][2]  # the lower bound of thdot (-7.996: the data's -6.65 minus 10% of its range)
    with th.no_grad():
        agent.transition.net[-1].bias[:, : agent.transition.obs_dim] = 0.0
        agent.transition.net[-1].weight[:, : agent.transition.obs_dim] = 0.0
    _, _, terminated, _ = agent.dynamics.step(states, th.zeros(len(states), 1))
    assert not terminated.any()  # the model predicts no change: inside the box, nothing halts
    with th.no_grad():
        agent.transition.net[-1].bias[:, 2] = -1e4  # thdot runs away
    halted_before = agent.dynamics.n_halted
    next_obs, rewards, terminated, truncated = agent.dynamics.step(states, th.zeros(len(states), 1))
    assert terminated.all() and not truncated.any() and th.allclose(rewards, th.full_like(rewards, halt))
    assert agent.dynamics.n_halted - halted_before == len(states)
    # with state_clip 1 the box of thdot is the space's +-8 (the real env clips thdot there too): clipped, no halt
    agent.dynamics.state_clip, agent.dynamics._bounds = 1.0, None
    agent.dynamics.state_bounds()
    assert not agent.dynamics._data_bounded[0][2]
    next_obs, _, terminated, _ = agent.dynamics.step(states, th.zeros(len(states), 1))
    assert not terminated.any() and th.allclose(next_obs[:, 2], th.full_like(next_obs[:, 2], -8.0))


def test_normalize_dream_reward_scales_what_trpo_sees_and_is_saved(tmp_path, tiny):
    from stable_baselines3.common.vec_env import VecNormalize

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, normalize_dream_reward=True, **tiny).learn(400)
    env, rms = agent.trpo.get_env(), agent.dream_reward_rms
    assert isinstance(env, VecNormalize) and env.venv is agent.dream_env and env.ret_rms is rms and not env.norm_obs
    # every dream step: 2 generations x 2 TRPO iterations x 32 steps x 4 envs, and the one step of the rollout that the
    # loop stops when the budget is reached (SB3 steps the env once before a callback can end a rollout)
    assert rms.count == pytest.approx((2 * 2 * 32 + 1) * 4, abs=1e-3)
    assert min(agent.dream_env.episode_returns) < -50  # the dream's own returns stay in Pendulum's units
    env.reset()
    _, rewards, _, _ = env.step(np.zeros((4, 1), dtype=np.float32))
    # VecNormalize: the discounted return's statistics updated with this step, then r / sqrt(var + 1e-8), clipped to 10
    assert np.allclose(rewards, np.clip(env.get_original_reward() / np.sqrt(rms.var + 1e-8), -10, 10))
    assert np.abs(env.get_original_reward()).max() > np.abs(rewards).max()  # Pendulum's costs are >1, its return std larger
    agent.save(tmp_path / "agent")
    loaded = MIAgent.load(tmp_path / "agent")
    assert loaded.trpo.get_env().ret_rms is loaded.dream_reward_rms
    assert loaded.dream_reward_rms.var == rms.var and loaded.dream_reward_rms.count == rms.count
    plain = MIAgent("MlpPolicy", "Pendulum-v1", **tiny)
    assert plain.trpo.get_env() is plain.dream_env and plain.dream_reward_rms is None  # off by default
