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


def test_non_finite_model_stops_training_naming_the_part(tiny):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny)
    with th.no_grad():
        agent.critic.net[0].weight.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match=r"The critic model produced non-finite values .* at generation 1"):
        agent.learn(400)


def test_non_finite_policy_stops_training(tiny):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny)
    with th.no_grad():
        agent.policy.action_net.weight.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match="policy produced non-finite actions at generation 0, step 0"):
        agent.learn(400)
