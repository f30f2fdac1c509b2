"""The model-imitation update does what the paper says on real Pendulum data."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_mi.data import RealTransitions
from sb3_mi.dynamics import Critic, GaussianTransition
from sb3_mi.dynamics.imitation import ModelImitation
from sb3_mi.dynamics.rollouts import synthetic_rollouts
from sb3_mi.env_fns import never_terminates


@pytest.fixture(scope="module")
def pendulum_data():
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    rows = []
    for _ in range(400):
        action = rng.uniform(-2, 2, size=(1,)).astype(np.float32)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, reward, next_obs, terminated, truncated))
        obs = env.reset()[0] if terminated or truncated else next_obs
    data = RealTransitions()
    cols = [np.array([r[i] for r in rows])[:, None] for i in range(6)]
    data.add(0, *cols)
    return env, data


class RandomPolicy:
    """Uniform torques on Pendulum's [-2, 2]."""

    def get_distribution(self, obs):
        return th.distributions.Uniform(-2 * th.ones(obs.shape[0], 1), 2 * th.ones(obs.shape[0], 1))


def make_models(env, data):
    th.manual_seed(0)
    transition = GaussianTransition(env.observation_space, env.action_space, net_arch=[32, 32])
    transition.obs_normalizer.update(data.all_obs())
    return transition, Critic(transition, net_arch=[32])


def test_critic_separates_real_from_shifted(pendulum_data):
    env, data = pendulum_data
    transition, critic = make_models(env, data)
    imitation = ModelImitation(transition, critic, never_terminates, critic_learning_rate=1e-3)
    chunk = data.generations[0]
    real = Critic.features(transition, chunk.obs, chunk.actions, chunk.next_obs)
    shifted = chunk.next_obs + 0.5 * transition.obs_normalizer.std  # half a state-std off in every dimension
    fake = Critic.features(transition, chunk.obs, chunk.actions, shifted)
    first = imitation.critic_step(real, fake)
    for _ in range(300):
        last = imitation.critic_step(real, fake)
    # A shift by c in the 3 delta features moves every triple by ||c|| = 0.5 * sqrt(3): that is W1 of the two sets,
    # the most a 1-Lipschitz critic (gradient penalty) can separate them by, and the hinge loss cannot go below 2 - W1
    w1 = 0.5 * np.sqrt(3)
    assert 0.8 * w1 < last["w1_estimate"] < 1.1 * w1 and first["w1_estimate"] < 0.5 * w1
    assert 2 - 1.1 * w1 < last["hinge_loss"] < first["hinge_loss"]
    with th.no_grad():
        assert (critic(real) > critic(fake)).float().mean() > 0.95


def test_one_ppo_update_raises_the_pseudo_reward(pendulum_data):
    env, data = pendulum_data
    transition, critic = make_models(env, data)
    # a known critic: f = the first coordinate of the normalised delta, so the model should learn to push it up
    critic.net = nn.Sequential(nn.Linear(critic.in_dim, 1, bias=False))
    with th.no_grad():
        critic.net[0].weight.zero_()
        critic.net[0].weight[0, -3] = 1.0
    imitation = ModelImitation(transition, critic, never_terminates, eta=0.0, learning_rate=3e-3, horizon=5, batch_size=128)

    chunk = data.generations[0]
    starts, lengths = data.sample_segments(chunk, 256, 5, generator=th.Generator().manual_seed(1))
    starts, lengths = starts[None], lengths[None]  # one member
    low, high = -2 * th.ones(1), 2 * th.ones(1)

    def mean_reward() -> float:
        th.manual_seed(2)
        fake = synthetic_rollouts(transition, RandomPolicy(), chunk.obs[starts], lengths, 5, never_terminates, low, high)
        features = Critic.features(transition, fake.obs, fake.actions, fake.next_obs)[fake.valid]
        return critic(features).mean().item()

    before = mean_reward()
    fake = synthetic_rollouts(transition, RandomPolicy(), chunk.obs[starts], lengths, 5, never_terminates, low, high)
    stats = imitation.transition_step(fake, chunk.obs[None], chunk.actions[None], chunk.next_obs[None])
    after = mean_reward()
    assert after > before + 0.01, (before, after)
    assert 0.5 < stats["ratio_mean"] < 1.5 and stats["ratio_max"] > 1.0


def test_l2_ablation_fits_the_real_next_state(pendulum_data):
    env, data = pendulum_data
    transition, critic = make_models(env, data)
    imitation = ModelImitation(transition, critic, never_terminates, model_loss="l2", learning_rate=3e-3, horizon=5)
    chunk = data.generations[0]
    before = transition.l2_loss(chunk.obs, chunk.actions, chunk.next_obs).item()
    for _ in range(100):
        stats = imitation.update(data, [None])  # the L2 ablation rolls no policy out: only the queue's length counts
    assert "critic_loss" not in stats
    assert transition.l2_loss(chunk.obs, chunk.actions, chunk.next_obs).item() < 0.2 * before


def two_generations(env, data):
    """The random-action data as generation 0, and a generation 1 in which the torque is always +2."""
    two = RealTransitions()
    two.append(data.generations[0])
    obs, _ = env.reset(seed=1)
    rows = []
    for _ in range(400):
        next_obs, reward, terminated, truncated, _ = env.step(np.array([2.0], dtype=np.float32))
        rows.append((obs, np.array([2.0], dtype=np.float32), reward, next_obs, terminated, truncated))
        obs = env.reset()[0] if terminated or truncated else next_obs
    two.add(1, *[np.array([r[i] for r in rows])[:, None] for i in range(6)])
    return two


@pytest.mark.parametrize("model_loss", ["l2", "wgan"])
def test_l2_data_all_draws_the_l2_rows_from_every_generation(pendulum_data, model_loss):
    env, data = pendulum_data
    two = two_generations(env, data)
    old = two.generations[0].obs
    seen = {}
    for l2_data in ("queue", "all"):
        transition, critic = make_models(env, two)
        imitation = ModelImitation(transition, critic, never_terminates, model_loss=model_loss, horizon=5, l2_data=l2_data)

        def record(fake, obs, actions, next_obs, mask=None, key=l2_data):
            seen[key] = obs.flatten(0, 1)  # (K, n, obs_dim): every member's rows
            return {}

        imitation.transition_step = record
        imitation.update(two, [RandomPolicy()])  # a queue of one policy: the WGAN side sees generation 1 only
        from_old = (seen[l2_data][:, None, :] == old[None, :, :]).all(-1).any(-1)
        seen[l2_data] = from_old.float().mean().item()
    assert seen["queue"] == 0.0
    assert 0.3 < seen["all"] < 0.7  # half the real data is generation 0


def test_l2_data_all_keeps_the_fit_of_an_old_generation(pendulum_data):
    env, data = pendulum_data
    two = two_generations(env, data)
    old = two.generations[0]
    errors = {}
    for l2_data in ("queue", "all"):
        transition, critic = make_models(env, two)
        imitation = ModelImitation(transition, critic, never_terminates, model_loss="l2", learning_rate=3e-3, horizon=5,
                                   l2_data=l2_data)  # fmt: skip
        for _ in range(150):
            imitation.update(two, [None])  # a queue of one: the last generation (always +2 torque)
        errors[l2_data] = transition.l2_loss(old.obs, old.actions, old.next_obs).item()
    assert errors["all"] < 0.5 * errors["queue"], errors


def test_n_l2_steps_fits_the_model_after_each_collection(tiny):
    from stable_baselines3.common.logger import configure

    from sb3_mi import MIAgent

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **{**tiny, "n_l2_steps": 300, "n_transition": 1})
    agent.set_logger(configure(None, []))
    agent.learn(200)  # one generation: the fit runs after its collection, before the model-imitation update
    chunk = agent.real_data.generations[0]
    fitted = agent.transition.l2_loss(chunk.obs, chunk.actions, chunk.next_obs).item()
    unfitted = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **{**tiny, "n_l2_steps": 0, "n_transition": 1}).learn(200)
    assert fitted < 0.5 * unfitted.transition.l2_loss(chunk.obs, chunk.actions, chunk.next_obs).item()
    agent.fit_transition()
    stats = agent.logger.name_to_value
    assert stats["mi/l2_fit_last"] < stats["mi/l2_fit_first"] and agent.model_rollback.total == 0
