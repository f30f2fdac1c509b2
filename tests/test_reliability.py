"""Determinism, interruption and faults of the real env."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_mi import MIAgent


def parameters(agent: MIAgent) -> list[th.Tensor]:
    return [p.detach().clone() for module in (agent.policy, agent.transition, agent.critic) for p in module.parameters()]


def test_same_seed_same_parameters(tiny):
    first = parameters(MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=3, **tiny).learn(400))
    second = parameters(MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=3, **tiny).learn(400))
    other = parameters(MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=4, **tiny).learn(400))
    assert all(th.equal(a, b) for a, b in zip(first, second, strict=True))
    assert not all(th.equal(a, b) for a, b in zip(first, other, strict=True))


class FaultyEnv(gym.Wrapper):
    """Pendulum that raises, or returns NaN, at a chosen step."""

    def __init__(self, fault: str, at_step: int) -> None:
        super().__init__(gym.make("Pendulum-v1"))
        self.fault, self.at_step, self.steps = fault, at_step, 0

    def step(self, action):
        self.steps += 1
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.steps == self.at_step:
            if self.fault == "raise":
                raise RuntimeError("simulator crashed")
            obs = np.full_like(obs, np.nan)
        return obs, reward, terminated, truncated, info


def test_nan_observation_names_the_step(tiny):
    agent = MIAgent("MlpPolicy", FaultyEnv("nan", at_step=250), seed=0, **tiny)
    with pytest.raises(ValueError, match=r"non-finite observation or reward at generation 1, step 49 "):
        agent.learn(600)
    # the generation collected before the fault is intact and the agent still works
    assert len(agent.real_data) == 200 and agent.real_data.generations[0].obs.isfinite().all()
    assert agent.predict(np.zeros(3, dtype=np.float32))[0].shape == (1,)


def test_env_exception_propagates_and_data_before_it_survives(tiny, tmp_path):
    agent = MIAgent("MlpPolicy", FaultyEnv("raise", at_step=300), seed=0, **tiny)
    with pytest.raises(RuntimeError, match="simulator crashed"):
        agent.learn(600)
    assert agent.num_timesteps == 299 and len(agent.real_data) == 200
    agent.save(tmp_path / "after_fault.zip")
    assert MIAgent.load(tmp_path / "after_fault.zip").num_timesteps == 299


def test_keyboard_interrupt_leaves_a_usable_agent(tiny, tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    class CtrlC(BaseCallback):
        def _on_step(self) -> bool:
            if self.model.num_timesteps == 300:
                raise KeyboardInterrupt
            return True

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny)
    with pytest.raises(KeyboardInterrupt):
        agent.learn(1000, callback=CtrlC())
    agent.save(tmp_path / "interrupted.zip")
    agent.learn(200, reset_num_timesteps=False)  # and training goes on from there
    assert agent.num_timesteps == 500
    assert MIAgent.load(tmp_path / "interrupted.zip").num_timesteps == 300


def test_non_finite_model_stops_after_max_rollbacks_naming_the_part(tiny):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, max_rollbacks=3, **tiny)
    with th.no_grad():  # no finite state to go back to: every update fails, and the third in a row stops training
        agent.critic.net[0].weight.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match=r"The critic model produced non-finite values .* at generation 1 in 3 up"):
        agent.learn(400)


def poison_critic(agent: MIAgent, bad_updates: set[int]) -> None:
    """The critic returns NaN throughout the chosen model updates (counted from 0), as a bad batch would make it."""
    update, forward, count = agent.imitation.update, agent.critic.forward, {"update": -1}

    def counted_update(*args, **kwargs):
        count["update"] += 1
        return update(*args, **kwargs)

    def poisoned_forward(features):
        out = forward(features)
        return out * float("nan") if count["update"] in bad_updates else out

    agent.imitation.update, agent.critic.forward = counted_update, poisoned_forward


def test_non_finite_model_update_is_rolled_back_and_training_goes_on(tiny):
    from stable_baselines3.common.logger import configure

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny)  # 3 model updates a generation
    agent.set_logger(configure(None, []))
    poison_critic(agent, bad_updates={1, 4, 5})
    agent.learn(800)  # 4 generations, 12 updates: 3 of them bad
    assert agent.model_rollback.total == 3 and agent.logger.name_to_value.get("mi/rollbacks", 3) == 3
    for module in (agent.transition, agent.critic, agent.imitation.value_net):
        assert all(th.isfinite(p).all() for p in module.parameters())
    assert agent.num_timesteps == 800


def test_rolled_back_update_restores_the_last_finite_state(tiny):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny).learn(200)
    before = {k: v.clone() for k, v in agent.transition.state_dict().items()}
    critic_before = {k: v.clone() for k, v in agent.critic.state_dict().items()}
    poison_critic(agent, bad_updates={0, 1, 2})
    agent.train_transition(3)  # every update of the batch poisoned: all three dropped
    assert all(th.equal(before[k], v) for k, v in agent.transition.state_dict().items())
    assert all(th.equal(critic_before[k], v) for k, v in agent.critic.state_dict().items())
    assert agent.model_rollback.total == 3


def test_non_finite_policy_update_in_the_dream_is_rolled_back(tiny):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny)
    reward_fn, calls = agent.dynamics.reward_fn, {"n": 0}
    n_steps = agent.trpo.n_steps

    def poisoned_reward(obs, action, next_obs):  # NaN rewards through the whole rollout of the 2nd TRPO iteration
        calls["n"] += 1
        reward = reward_fn(obs, action, next_obs)
        return reward * float("nan") if n_steps < calls["n"] <= 2 * n_steps else reward

    agent.dynamics.reward_fn = poisoned_reward
    agent.learn(600)
    assert agent.trpo.rollback.total == 1
    assert all(th.isfinite(p).all() for p in agent.policy.parameters())
    assert agent.num_timesteps == 600


def test_non_finite_policy_stops_training(tiny):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny)
    with th.no_grad():
        agent.policy.action_net.weight.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match="policy produced non-finite actions at generation 0, step 0"):
        agent.learn(400)


class ConstantAndRareDims(gym.ObservationWrapper):
    """Pendulum with two more state dimensions: one always 3.0, one 0.0 except on one step in 150, where it jumps by 5."""

    def __init__(self) -> None:
        super().__init__(gym.make("Pendulum-v1"))
        low, high = self.env.observation_space.low, self.env.observation_space.high
        low, high = np.append(low, [-10, -10]).astype(np.float32), np.append(high, [10, 10]).astype(np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.steps = 0

    def observation(self, obs):
        self.steps += 1
        return np.append(obs, [3.0, 5.0 if self.steps % 150 == 0 else 0.0]).astype(np.float32)


def test_constant_and_rarely_moving_dims_train_with_finite_statistics(tiny):
    from stable_baselines3.common.logger import configure

    agent = MIAgent("MlpPolicy", ConstantAndRareDims(), seed=0, **{**tiny, "n_l2_steps": 50})  # Pendulum's reward fn
    agent.set_logger(configure(None, []))
    agent.learn(1200)  # 6 generations
    stats = agent.logger.name_to_value
    assert agent.num_timesteps == 1200 and agent.model_rollback.total == 0 and agent.trpo.rollback.total == 0
    assert all(np.isfinite(value) for key, value in stats.items() if key.startswith("mi/"))
    for module in (agent.transition, agent.critic, agent.policy):
        assert all(th.isfinite(p).all() for p in module.parameters())
    # the constant dim is predicted constant, without noise: the dream never drifts along it, so it is never clipped
    assert agent.transition.obs_normalizer.varying.tolist() == [1.0, 1.0, 1.0, 0.0, 1.0]
    assert int(agent.dynamics.n_clipped_dims[3]) == 0 and agent.trpo.num_timesteps > 0
    states = agent.real_data.all_obs()[:64]
    actions = th.rand(64, 1) * 4 - 2
    assert (agent.transition.predict_mean(states, actions)[:, 3] == 3.0).all()
    next_obs, deltas = agent.transition.sample(states[None], actions[None])
    assert (next_obs[..., 3] == 3.0).all() and (deltas[..., 3] == 0.0).all()


class EpisodeTarget(gym.ObservationWrapper):
    """Pendulum with Reacher's kind of target: one more dimension, drawn at each reset, that never changes in an episode."""

    def __init__(self) -> None:
        super().__init__(gym.make("Pendulum-v1", max_episode_steps=50))
        low, high = self.env.observation_space.low, self.env.observation_space.high
        self.observation_space = gym.spaces.Box(np.append(low, -1).astype(np.float32), np.append(high, 1).astype(np.float32))
        self.target = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.target = float(self.np_random.uniform(-1, 1))
        return self.observation(obs), info

    def observation(self, obs):
        return np.append(obs, self.target).astype(np.float32)


def test_a_dimension_that_never_changes_within_a_transition_is_predicted_unchanged(tiny):
    """Reacher-v5's target position moves between episodes only: the model keeps it, and the dream never drifts along it."""
    agent = MIAgent("MlpPolicy", EpisodeTarget(), seed=0, **tiny)  # Pendulum's reward fn
    agent.learn(400)
    assert agent.transition.obs_normalizer.varying.tolist() == [1.0] * 4  # it varies across the data...
    assert agent.transition.varying_dims().tolist() == [1.0, 1.0, 1.0, 0.0]  # ...but never within a transition
    assert int(agent.dynamics.n_clipped_dims[3]) == 0 and agent.trpo.num_timesteps > 0
    states, actions = agent.real_data.all_obs()[:64], th.rand(64, 1) * 4 - 2
    assert th.equal(agent.transition.predict_mean(states, actions)[:, 3], states[:, 3])
    next_obs, deltas = agent.transition.sample(states[None], actions[None])
    assert th.equal(next_obs[0, :, 3], states[:, 3].to(next_obs.dtype)) and (deltas[..., 3] == 0.0).all()
    # a real transition that moves it makes it a moving dimension again
    agent.transition.observe(states[:1], states[:1] + th.tensor([[0.0, 0.0, 0.0, 0.1]], dtype=states.dtype))
    assert agent.transition.varying_dims().tolist() == [1.0] * 4
