"""save / load / resume of everything MIAgent learns (cf. sb3-contrib's tests/test_save_load.py)."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_mi import MIAgent


def test_save_load_round_trip(tiny, tmp_path):
    agent = MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=0, **tiny).learn(400)
    agent.save(tmp_path / "mi.zip")
    loaded = MIAgent.load(tmp_path / "mi.zip")
    obs = np.stack([agent.observation_space.sample() for _ in range(32)])
    np.testing.assert_array_equal(agent.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    # identical dream transitions, normaliser, critic, queue and counters
    obs_t, act_t = th.as_tensor(obs), th.as_tensor(np.stack([agent.action_space.sample() for _ in range(32)]))
    th.testing.assert_close(agent.transition.predict_mean(obs_t, act_t), loaded.transition.predict_mean(obs_t, act_t))
    th.testing.assert_close(agent.transition.obs_normalizer.std, loaded.transition.obs_normalizer.std)
    features = th.randn(8, agent.critic.in_dim)
    th.testing.assert_close(agent.critic(features), loaded.critic(features))
    assert len(loaded.policy_queue) == 2
    for saved, restored in zip(agent.policy_queue, loaded.policy_queue, strict=True):
        for key in saved:
            th.testing.assert_close(saved[key], restored[key])
    assert (loaded.num_timesteps, loaded.generation, loaded.env_id) == (400, 2, "InvertedPendulum-v5")
    assert loaded.imitation.transition_optimizer.state_dict()["state"]  # Adam moments came back too


def test_load_keywords_reach_the_dreams_trpo(tiny, tmp_path):
    """MIAgent.load(gamma=..., target_kl=...): the dream's TRPO uses them (from a path and from a file-like object)."""
    MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny).save(tmp_path / "mi.zip")
    saved = MIAgent.load(tmp_path / "mi")
    agent = MIAgent.load(tmp_path / "mi", gamma=0.9, target_kl=0.05, n_transition=0)
    assert (agent.trpo.gamma, agent.trpo.rollout_buffer.gamma, agent.trpo.target_kl) == (0.9, 0.9, 0.05)
    assert agent.trpo_kwargs == {**saved.trpo_kwargs, "gamma": 0.9, "target_kl": 0.05} and agent.n_transition == 0
    with open(tmp_path / "mi.zip", "rb") as file:  # read twice: for the TRPO keywords, then by SB3's load
        assert MIAgent.load(file, gamma=0.8).trpo.gamma == 0.8
    assert saved.trpo.gamma == 0.99


def test_gamma_schedule_switches_the_dreams_discount_and_survives_a_save(tiny, tmp_path):
    """gamma_schedule={400: 0.9}: 0.99 in the first two generations' dreams, 0.9 from the generation collected at 400."""
    kwargs = dict(gamma_schedule={400: 0.9}, normalize_dream_reward=True, state_clip=0.0, clip_terminates=True)
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **kwargs, **tiny).learn(200)
    assert agent.trpo.gamma == agent.trpo.rollout_buffer.gamma == agent.trpo.env.gamma == 0.99
    agent.save(tmp_path / "mi.zip")
    agent.save_replay_buffer(tmp_path / "real.pkl")
    loaded = MIAgent.load(tmp_path / "mi.zip", env=gym.make("Pendulum-v1"))  # the schedule's keys come back as strings
    loaded.load_replay_buffer(tmp_path / "real.pkl")
    loaded.learn(400, reset_num_timesteps=False)
    assert loaded.trpo.gamma == loaded.trpo.rollout_buffer.gamma == loaded.trpo.env.gamma == loaded.trpo_kwargs["gamma"] == 0.9
    steps = (1 - 0.9**50) / (1 - 0.9)  # the halt reward: the worst real reward at each of dream_horizon's 50 steps
    assert loaded.dynamics.halt_reward() == pytest.approx(min(0.0, loaded.real_data.worst_reward()) * steps)


def test_resume_continues(tiny, tmp_path):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny).learn(400)
    agent.save(tmp_path / "mi.zip")
    agent.save_replay_buffer(tmp_path / "real.pkl")
    loaded = MIAgent.load(tmp_path / "mi.zip", env="Pendulum-v1")  # a gymnasium id, as MIAgent(...) takes
    loaded.load_replay_buffer(tmp_path / "real.pkl")
    assert len(loaded.real_data) == 400
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.num_timesteps == 600 and loaded.generation == 3
    assert len(loaded.real_data) == 600 and [g.index for g in loaded.real_data.generations] == [0, 1, 2]
    assert loaded.transition.obs_normalizer.count.item() == 2 * 600  # states and next states of every real step


def test_buffer_size_caps_real_data(tiny):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, buffer_size=300, **tiny).learn(600)
    assert len(agent.real_data) == 300
    assert [g.index for g in agent.real_data.generations] == [1, 2]
    assert len(agent.real_data.generations[0]) == 100  # the oldest chunk lost its oldest half


def test_save_is_atomic(tiny, tmp_path, monkeypatch):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny)
    agent.save(tmp_path / "mi")
    before = (tmp_path / "mi.zip").read_bytes()

    import stable_baselines3.common.base_class as base_class

    def crash_midway(save_path, data=None, params=None, pytorch_variables=None, verbose=0):
        with open(save_path, "wb") as file:
            file.write(b"half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(base_class, "save_to_zip_file", crash_midway)
    with pytest.raises(OSError, match="disk full"):
        agent.save(tmp_path / "mi.zip")
    assert (tmp_path / "mi.zip").read_bytes() == before  # the old save is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mi.zip"]  # and no partial file is left


def test_a_zip_saved_by_version_0_1_0_loads():
    # tests/data/mi_v0.1.0_pendulum.zip was saved by sb3-mi 0.1.0 (TINY settings, 400 real steps, seed 0);
    # a later version must keep loading it
    path = Path(__file__).parent / "data" / "mi_v0.1.0_pendulum.zip"
    agent = MIAgent.load(path)
    assert agent.num_timesteps == 400 and agent.generation == 2 and len(agent.policy_queue) == 2
    action, _ = agent.predict(np.zeros(3, dtype=np.float32), deterministic=True)
    assert action.shape == (1,)
    env = agent.make_dream_env()
    agent.load_replay_buffer(path.with_suffix(".real.pkl"))
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    # and it trains on: its single model's weights and Adam moments became member 0 of the stacked ensemble (K = 1)
    assert agent.transition.n_models == 1 and agent.transition.net[0].bias.shape == (1, 32)
    agent.set_env(make_vec_env("Pendulum-v1", n_envs=1, seed=0))
    agent.learn(200, reset_num_timesteps=False)
    assert agent.num_timesteps == 600


class Fall(gym.Env):
    """An env no reward or termination function is registered for: MIAgent learns both (it terminates at |x| > 1)."""

    observation_space = gym.spaces.Box(-10, 10, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-0.5, 0.5, (2,)).astype(np.float32)
        return self.x.copy(), {}

    def step(self, action):
        self.x = (self.x + np.array([0.1 * action[0], 0.05], dtype=np.float32)).astype(np.float32)
        return self.x.copy(), float(-abs(self.x[0])), bool(abs(self.x[0]) > 1 or abs(self.x[1]) > 1), False, {}


def test_sb3_parameter_round_trip_with_learned_reward_and_termination(tiny, tmp_path):
    """What SB3's own test_save_load does to every algorithm: every tensor of get_parameters() perturbed and set back."""
    from collections import OrderedDict
    from copy import deepcopy

    with pytest.warns(UserWarning, match="learned reward and a learned termination"):
        model = MIAgent("MlpPolicy", Fall(), seed=0, **tiny)
    model.learn(400)
    assert model.learned_fns is not None and model.learned_fns.has_terminations
    original = deepcopy(model.get_parameters())
    assert all(t.is_floating_point() for name, p in original.items() if "optim" not in name for t in p.values())
    random_params = {
        name: params if "optim" in name else OrderedDict((key, th.rand_like(value)) for key, value in params.items())
        for name, params in original.items()
    }
    model.set_parameters(random_params, exact_match=True)
    new = model.get_parameters()
    for name in new:
        if "optim" not in name:
            for key, value in new[name].items():
                assert not th.allclose(original[name][key], value), f"{name}.{key} did not change"
                assert th.equal(value, random_params[name][key]), f"{name}.{key} did not round-trip exactly"
    model.save(tmp_path / "mi.zip")
    model.save_replay_buffer(tmp_path / "real.pkl")
    loaded = MIAgent.load(tmp_path / "mi.zip", env=Fall())
    for name, params in loaded.get_parameters().items():
        if "optim" not in name:
            assert all(th.equal(value, new[name][key]) for key, value in params.items())
    assert not loaded.learned_fns.has_terminations  # a property of the real data: it comes back with them
    loaded.load_replay_buffer(tmp_path / "real.pkl")
    assert loaded.learned_fns.has_terminations
