"""Check the batched reward / termination functions of sb3_mi.env_fns against the real gymnasium environments."""

import functools

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_mi.env_fns import EnvFns, get_env_fns, never_terminates, register_env_fns, unit_circle

SEED = 0
N_STEPS = 500
# Actions are drawn uniformly from a box 1.2x wider than the action space (1/6 of the action components are out of
# bounds), so that the tests check that the functions clip the action exactly where the env does (Pendulum torque) and
# not where it does not (MuJoCo control costs, MountainCar action cost). Reacher / Pendulum / MountainCar are exact, so
# a wrong choice there would exceed the bounds below by orders of magnitude.
ACTION_SCALE = 1.2

# env id -> (max abs reward error, mean abs reward error) allowed on the N_STEPS transitions of _rollout(env_id).
# Measured with gymnasium 1.4.0, mujoco 4.0.1, SEED = 0, N_STEPS = 500 (max / mean), v4 and v5 alike unless noted:
#   HalfCheetah          0.389 / 0.0753    Only approximate term: the forward reward (x-displacement over the
#   Swimmer              0.317 / 0.0099    frame skip / dt) estimated as (1 - w) v_start + w v_end from the obs
#   Hopper               0.046 / 0.0018    velocities. The large max errors come from impacts and joint limits
#   Walker2d             0.147 / 0.0097    inside the frame skip (v4: 0.147 / 0.0095).
#   Ant                  0.414 / 0.0474
#   InvertedDoublePend.  1.4e-4 / 1.5e-5   forward kinematics exact; obs velocities are clipped to [-10, 10]
#   InvertedPendulum     0 / 0             exact
#   Reacher              1.5e-7 / 2.7e-8   exact (rounding of the MuJoCo body positions)
#   Pendulum-v1          4.0e-7 / 6.8e-8   exact up to the float32 observation (theta from atan2)
#   MountainCarCont.-v0  0 / 0             exact
# The bounds leave ~2x headroom (other seeds / MuJoCo versions; over 5000 steps the max errors grow to ~0.7).
REWARD_BOUNDS: dict[str, tuple[float, float]] = {
    "HalfCheetah-v5": (0.8, 0.12),
    "HalfCheetah-v4": (0.8, 0.12),
    "Swimmer-v5": (0.6, 0.02),
    "Swimmer-v4": (0.6, 0.02),
    "Hopper-v5": (0.1, 0.004),
    "Hopper-v4": (0.1, 0.004),
    "Walker2d-v5": (0.3, 0.02),
    "Walker2d-v4": (0.3, 0.02),
    "Ant-v5": (0.8, 0.1),
    "Ant-v4": (0.8, 0.1),
    "InvertedPendulum-v5": (1e-9, 1e-9),
    "InvertedPendulum-v4": (1e-9, 1e-9),
    "InvertedDoublePendulum-v5": (1e-3, 1e-4),
    "InvertedDoublePendulum-v4": (1e-3, 1e-4),
    "Reacher-v5": (1e-6, 1e-7),
    "Reacher-v4": (1e-6, 1e-7),
    "Pendulum-v1": (1e-5, 1e-6),
    "MountainCarContinuous-v0": (1e-6, 1e-7),
}
ENV_IDS = list(REWARD_BOUNDS)
# Envs that can terminate: the rollout must contain terminations for the termination check to mean something
TERMINATING = {
    "Hopper-v5",
    "Hopper-v4",
    "Walker2d-v5",
    "Walker2d-v4",
    "Ant-v5",
    "Ant-v4",
    "InvertedPendulum-v5",
    "InvertedPendulum-v4",
    "InvertedDoublePendulum-v5",
    "InvertedDoublePendulum-v4",
    "MountainCarContinuous-v0",
}


@functools.cache
def _rollout(env_id: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Run the real env with random actions and record the transitions.

    The next observation of the last step of an episode is the one returned by ``step`` (not the reset observation),
    and the episode continues from the reset observation.

    :param env_id: gymnasium id
    :return: obs, action, reward, next_obs, terminated, each with N_STEPS rows
    """
    env = gym.make(env_id, disable_env_checker=True)
    rng = np.random.default_rng(SEED)
    low, high = env.action_space.low, env.action_space.high
    center, half = (high + low) / 2, ACTION_SCALE * (high - low) / 2
    obs, _ = env.reset(seed=SEED)
    transitions = []
    for _ in range(N_STEPS):
        action = rng.uniform(center - half, center + half).astype(env.action_space.dtype)
        if env_id == "MountainCarContinuous-v0" and rng.random() < 0.8:
            # random actions never reach the goal: mostly push along the velocity to pump energy
            action[:] = half * (1.0 if obs[1] >= 0 else -1.0)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        transitions.append((obs, action, reward, next_obs, terminated))
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return tuple(np.array(column) for column in zip(*transitions, strict=True))  # type: ignore[return-value]


def _apply(fns: EnvFns, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, dtype: th.dtype):
    tensors = [th.as_tensor(x, dtype=dtype) for x in (obs, action, next_obs)]
    return fns.reward_fn(*tensors), fns.termination_fn(*tensors)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_matches_real_env(env_id: str) -> None:
    fns = get_env_fns(env_id)
    assert fns is not None
    obs, action, reward, next_obs, terminated = _rollout(env_id)
    pred_reward, pred_terminated = _apply(fns, obs, action, next_obs, th.float64)

    assert pred_reward.shape == (N_STEPS,) and pred_reward.dtype == th.float64
    assert pred_terminated.shape == (N_STEPS,) and pred_terminated.dtype == th.bool
    error = np.abs(pred_reward.numpy() - reward)
    max_bound, mean_bound = REWARD_BOUNDS[env_id]
    assert error.max() <= max_bound, f"max abs reward error {error.max():.3g}"
    assert error.mean() <= mean_bound, f"mean abs reward error {error.mean():.3g}"
    # Termination is exact for every env on these transitions. (The only rule the obs cannot always decide is the
    # Hopper |qvel| < 100 check, since obs velocities are clipped to [-10, 10]; it never triggers here.)
    np.testing.assert_array_equal(pred_terminated.numpy(), terminated)
    if env_id in TERMINATING:
        assert terminated.sum() >= 1


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_float32(env_id: str) -> None:
    fns = get_env_fns(env_id)
    assert fns is not None
    obs, action, _, next_obs, _ = _rollout(env_id)
    reward64, terminated64 = _apply(fns, obs, action, next_obs, th.float64)
    reward32, terminated32 = _apply(fns, obs, action, next_obs, th.float32)
    assert reward32.dtype == th.float32 and terminated32.dtype == th.bool
    th.testing.assert_close(reward32.double(), reward64, rtol=1e-5, atol=1e-4)
    # no state of these rollouts lies within float32 rounding of a termination threshold
    assert th.equal(terminated32, terminated64)
    # float32 actions with float64 observations: the result follows the observations
    obs64, next_obs64 = th.as_tensor(obs, dtype=th.float64), th.as_tensor(next_obs, dtype=th.float64)
    mixed = fns.reward_fn(obs64, th.as_tensor(action, dtype=th.float32), next_obs64)
    assert mixed.dtype == th.float64
    th.testing.assert_close(mixed, reward64, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Walker2d-v5", "Ant-v5", "InvertedPendulum-v5"])
def test_non_finite_terminates(env_id: str) -> None:
    fns = get_env_fns(env_id)
    assert fns is not None
    obs, action, _, next_obs, _ = _rollout(env_id)
    obs, action, next_obs = (th.as_tensor(x[:4]) for x in (obs, action, next_obs))
    next_obs = next_obs.clone()
    next_obs[:, 0] = th.nan
    assert fns.termination_fn(obs, action, next_obs).all()


def test_registry() -> None:
    assert get_env_fns("NotAnEnv-v0") is None
    assert get_env_fns("CartPole-v1") is None

    def reward_fn(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        return -next_obs.square().sum(dim=-1)

    register_env_fns("MyTestEnv-v0", reward_fn, never_terminates)
    fns = get_env_fns("MyTestEnv-v0")
    assert fns is not None
    assert isinstance(fns, EnvFns) and fns.reward_fn is reward_fn and fns.termination_fn is never_terminates
    obs = th.ones(3, 2, dtype=th.float32)
    assert th.equal(fns.reward_fn(obs, obs[:, :1], obs), th.full((3,), -2.0))
    terminated = fns.termination_fn(obs, obs[:, :1], obs)
    assert terminated.dtype == th.bool and terminated.shape == (3,) and not terminated.any()


def test_unit_circle_projection_hand_case() -> None:
    project = unit_circle([(0, 2)])
    obs = th.tensor([[1.2, 7.0, 1.6], [0.0, -3.0, -0.5]])  # (cos, sin) = (1.2, 1.6): radius 2; (0, -0.5): radius 0.5
    expected = th.tensor([[0.6, 7.0, 0.8], [0.0, -3.0, -1.0]])
    assert th.allclose(project(obs), expected) and obs[0, 0] == 1.2  # the other dims kept, the input untouched


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "Reacher-v5", "InvertedDoublePendulum-v5"])
def test_projection_keeps_real_observations(env_id: str) -> None:
    # the registered pairs are the env's (cos, sin) pairs: its real observations are fixed points of the projection
    fns = get_env_fns(env_id)
    assert fns is not None and fns.project_fn is not None
    obs = th.as_tensor(_rollout(env_id)[0], dtype=th.float64)
    assert th.allclose(fns.project_fn(obs), obs, atol=1e-5)
    assert not th.allclose(fns.project_fn(1.1 * obs), 1.1 * obs, atol=1e-3)
