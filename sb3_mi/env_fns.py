"""
Batched reward and termination functions of known gymnasium environments.

A learned "dream" environment only predicts the next observation; the reward and the termination signal are then
recomputed from ``(obs, action, next_obs)`` with the functions registered here. They follow the gymnasium 1.x sources
with the default env kwargs. Where the true reward needs simulator state that the observation lacks (e.g. the
x-displacement over the frame skip), the best approximation from ``obs``/``next_obs`` is used; see ``docs/ENV_FNS.md``
for the formulas and the measured errors.

All functions take tensors of shape ``[B, obs_dim]``, ``[B, action_dim]``, ``[B, obs_dim]`` and return a ``[B]`` tensor
(rewards in the dtype of ``next_obs``, terminations as ``bool``). There is no Python loop over the batch.
"""

import math
from collections.abc import Callable
from typing import NamedTuple

import torch as th

RewardFn = Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]
TerminationFn = Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]
ProjectFn = Callable[[th.Tensor], th.Tensor]
HealthyFn = Callable[[th.Tensor], th.Tensor]


class EnvFns(NamedTuple):
    """Reward and termination functions of one environment, and the projection of its observations (if any)."""

    reward_fn: RewardFn
    termination_fn: TerminationFn
    project_fn: ProjectFn | None = None


_REGISTRY: dict[str, EnvFns] = {}


def register_env_fns(
    env_id: str, reward_fn: RewardFn, termination_fn: TerminationFn, project_fn: ProjectFn | None = None
) -> None:
    """
    Register (or override) the reward and termination functions of an environment.

    :param env_id: gymnasium id, e.g. ``"MyEnv-v0"``
    :param reward_fn: ``(obs [B,d], action [B,a], next_obs [B,d]) -> [B]`` float reward
    :param termination_fn: same inputs ``-> [B]`` bool, True when the episode terminated (not truncated)
    :param project_fn: ``next_obs [B,d] -> [B,d]``: maps a predicted observation onto the nearest one the env can
        produce (e.g. a (cos, sin) pair onto the unit circle); None: every observation in the space is possible
    """
    _REGISTRY[env_id] = EnvFns(reward_fn, termination_fn, project_fn)


def unit_circle(pairs: list[tuple[int, int]]) -> ProjectFn:
    """
    :param pairs: The (cos, sin) index pairs of the observation, each the cosine and sine of one angle
    :return: A projection that divides each pair by its norm, so it lies on the unit circle again (the angle the model
        predicted is kept, its radius, which no real observation has off 1, is dropped)
    """
    cos_idx, sin_idx = [c for c, _ in pairs], [s for _, s in pairs]

    def project(next_obs: th.Tensor) -> th.Tensor:
        radius = th.hypot(next_obs[:, cos_idx], next_obs[:, sin_idx]).clamp_min(1e-6)
        projected = next_obs.clone()
        projected[:, cos_idx] = next_obs[:, cos_idx] / radius
        projected[:, sin_idx] = next_obs[:, sin_idx] / radius
        return projected

    return project


def get_env_fns(env_id: str) -> EnvFns | None:
    """
    Return the registered functions for a gymnasium id such as ``"Hopper-v5"``.

    The lookup is on the id only: the functions assume the default env kwargs.

    :param env_id: gymnasium id
    :return: the registered functions, or None if the id is unknown
    """
    return _REGISTRY.get(env_id)


def never_terminates(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
    """
    Termination function of environments that never terminate (only the time limit truncates them).

    :param obs: observations, shape ``[B, d]``
    :param action: actions, shape ``[B, a]``
    :param next_obs: next observations, shape ``[B, d]``
    :return: all False, shape ``[B]``
    """
    return th.zeros(next_obs.shape[0], dtype=th.bool, device=next_obs.device)


def _in_range(x: th.Tensor, low: float, high: float) -> th.Tensor:
    """
    Strict ``low < x < high`` (False for NaN), as in the gymnasium health checks.

    :param x: values
    :param low: lower bound (excluded)
    :param high: upper bound (excluded)
    :return: boolean tensor of the same shape
    """
    return (x > low) & (x < high)


def _ctrl_sq(action: th.Tensor, like: th.Tensor) -> th.Tensor:
    """
    Sum of squared actions, in the dtype of ``like``.

    The MuJoCo envs do not clip the action in the control cost (MuJoCo clamps ``ctrl`` for the dynamics only), so
    neither does this.

    :param action: actions, shape ``[B, a]``
    :param like: tensor whose dtype and device the result follows
    :return: shape ``[B]``
    """
    return action.to(dtype=like.dtype, device=like.device).square().sum(dim=-1)


def _make_locomotion_fns(
    x_vel_idx: int,
    ctrl_cost_weight: float,
    healthy_fn: HealthyFn | None = None,
    healthy_reward: float = 1.0,
    always_healthy_reward: bool = False,
    contact_slice: slice | None = None,
    contact_cost_weight: float = 0.0,
    forward_reward_weight: float = 1.0,
    end_velocity_weight: float = 0.5,
) -> EnvFns:
    """
    Build "forward velocity - control cost [- contact cost] [+ healthy reward]" functions of the locomotion envs.

    The env's forward reward is the x-displacement of the root over the frame skip divided by ``dt``, i.e. the mean
    x-velocity over the step. The observation only holds the instantaneous velocity at the start (``obs``) and at the
    end (``next_obs``) of the step, so ``(1 - w) * v_start + w * v_end`` is used: the trapezoid ``w = 0.5`` for the
    RK4 models, ``w = 0.7`` for HalfCheetah (semi-implicit Euler, see ``docs/ENV_FNS.md``).

    :param x_vel_idx: index of the root x-velocity in the observation
    :param ctrl_cost_weight: weight of ``sum(action**2)``
    :param healthy_fn: ``next_obs -> [B] bool`` health check; None for envs with no healthy reward and no termination
    :param healthy_reward: reward given when healthy
    :param always_healthy_reward: give the healthy reward on the terminating step too (the v4 behaviour)
    :param contact_slice: slice of the (already clipped) contact forces in the observation, for the contact cost
    :param contact_cost_weight: weight of ``sum(contact_forces**2)``
    :param forward_reward_weight: weight of the forward velocity
    :param end_velocity_weight: weight ``w`` of the end-of-step velocity in the mean-velocity estimate
    :return: the reward and termination functions
    """

    def reward_fn(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        x_velocity = (1.0 - end_velocity_weight) * obs[:, x_vel_idx] + end_velocity_weight * next_obs[:, x_vel_idx]
        reward = forward_reward_weight * x_velocity - ctrl_cost_weight * _ctrl_sq(action, next_obs)
        if contact_slice is not None:
            reward = reward - contact_cost_weight * next_obs[:, contact_slice].square().sum(dim=-1)
        if healthy_fn is not None:
            if always_healthy_reward:
                reward = reward + healthy_reward
            else:
                reward = reward + healthy_reward * healthy_fn(next_obs).to(reward.dtype)
        return reward

    def termination_fn(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        if healthy_fn is None:
            return never_terminates(obs, action, next_obs)
        return ~healthy_fn(next_obs)

    return EnvFns(reward_fn, termination_fn)


def _hopper_healthy(obs: th.Tensor) -> th.Tensor:
    """
    Hopper health check: ``state_vector()[2:]`` in (-100, 100), z in (0.7, inf), angle in (-0.2, 0.2).

    ``obs = [qpos[1:] (z, angle, 3 joints), clip(qvel, -10, 10)]``, so ``obs[:, 1:]`` is ``state_vector()[2:]``
    except that the velocities are clipped to [-10, 10]: a velocity beyond +-100 cannot be seen (NaN still is).

    :param obs: observations, shape ``[B, 11]``
    :return: shape ``[B]`` bool
    """
    healthy_state = _in_range(obs[:, 1:], -100.0, 100.0).all(dim=-1)
    return healthy_state & _in_range(obs[:, 0], 0.7, math.inf) & _in_range(obs[:, 1], -0.2, 0.2)


def _walker_healthy(obs: th.Tensor) -> th.Tensor:
    """
    Walker2d health check: z in (0.8, 2.0) and angle in (-1, 1), ``obs = [qpos[1:], clip(qvel, -10, 10)]``.

    :param obs: observations, shape ``[B, 17]``
    :return: shape ``[B]`` bool
    """
    return _in_range(obs[:, 0], 0.8, 2.0) & _in_range(obs[:, 1], -1.0, 1.0)


def _ant_healthy(obs: th.Tensor) -> th.Tensor:
    """
    Ant health check: finite ``qpos``/``qvel`` and 0.2 <= z <= 1.0 (inclusive), ``obs = [qpos[2:], qvel, ...]``.

    :param obs: observations, shape ``[B, 27 (+78 contact forces in v5)]``
    :return: shape ``[B]`` bool
    """
    z = obs[:, 0]
    return th.isfinite(obs[:, :27]).all(dim=-1) & (z >= 0.2) & (z <= 1.0)


def _make_inverted_pendulum_fns(reward_on_termination: bool) -> EnvFns:
    """
    InvertedPendulum: ``obs = [x, theta, x_dot, theta_dot]``, terminated when obs is non-finite or ``|theta| > 0.2``.

    :param reward_on_termination: the v4 reward is always 1, the v5 reward is ``not terminated``
    :return: the reward and termination functions
    """

    def termination_fn(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        return ~th.isfinite(next_obs).all(dim=-1) | (next_obs[:, 1].abs() > 0.2)

    def reward_fn(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        if reward_on_termination:
            return th.ones(next_obs.shape[0], dtype=next_obs.dtype, device=next_obs.device)
        return (~termination_fn(obs, action, next_obs)).to(next_obs.dtype)

    return EnvFns(reward_fn, termination_fn)


def _double_pendulum_tip(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    Tip (site ``"tip"``) x and z of InvertedDoublePendulum by forward kinematics.

    ``obs = [cart_x, sin(t1), sin(t2), cos(t1), cos(t2), clip(qvel, -10, 10) (3), clip(qfrc_constraint, -10, 10)]``,
    ``t2`` is relative to pole 1, both poles are 0.6 long and the cart is at z = 0.

    :param obs: observations, shape ``[B, 9 or 11]``
    :return: tip x and tip z, each shape ``[B]``
    """
    s1, s2, c1, c2 = obs[:, 1], obs[:, 2], obs[:, 3], obs[:, 4]
    s12 = s1 * c2 + c1 * s2
    c12 = c1 * c2 - s1 * s2
    return obs[:, 0] + 0.6 * (s1 + s12), 0.6 * (c1 + c12)


def _make_inverted_double_pendulum_fns(reward_on_termination: bool) -> EnvFns:
    """
    InvertedDoublePendulum: ``10 [alive] - 0.01 x_tip^2 - (z_tip - 2)^2 - 1e-3 v1^2 - 5e-3 v2^2``, terminated when
    ``z_tip <= 1``.

    The velocities are read from the observation, where they are clipped to [-10, 10].

    :param reward_on_termination: the v4 alive bonus is always 10, the v5 one is ``10 * (not terminated)``
    :return: the reward and termination functions
    """

    def termination_fn(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        return _double_pendulum_tip(next_obs)[1] <= 1.0

    def reward_fn(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        x, z = _double_pendulum_tip(next_obs)
        dist_penalty = 0.01 * x.square() + (z - 2.0).square()
        vel_penalty = 1e-3 * next_obs[:, 6].square() + 5e-3 * next_obs[:, 7].square()
        alive = 10.0 if reward_on_termination else 10.0 * (z > 1.0).to(next_obs.dtype)
        return alive - dist_penalty - vel_penalty

    return EnvFns(reward_fn, termination_fn)


def _make_reacher_fns(before_step: bool) -> EnvFns:
    """
    Reacher: ``-||fingertip - target|| - sum(action^2)``, never terminates.

    The fingertip-target vector is ``obs[:, 8:10]`` (v5) or ``obs[:, 8:11]`` (v4, z component is 0).
    Both bodies are at z = 0.01 so the planar distance is the 3D one.

    :param before_step: the v4 reward uses the distance before the step (``obs``), v5 the one after (``next_obs``)
    :return: the reward and termination functions
    """

    def reward_fn(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        state = obs if before_step else next_obs
        return -th.linalg.vector_norm(state[:, 8:], dim=-1) - _ctrl_sq(action, next_obs)

    return EnvFns(reward_fn, never_terminates)


def pendulum_reward(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
    """
    Pendulum-v1 reward ``-(theta^2 + 0.1 theta_dot^2 + 0.001 u^2)``, with the state *before* the step.

    ``obs = [cos(theta), sin(theta), theta_dot]``; ``theta = atan2(sin, cos)`` is already normalized to [-pi, pi].
    The torque is clipped to [-2, 2] like in the env.

    :param obs: observations, shape ``[B, 3]``
    :param action: actions, shape ``[B, 1]``
    :param next_obs: next observations, shape ``[B, 3]`` (unused)
    :return: shape ``[B]``
    """
    theta = th.atan2(obs[:, 1], obs[:, 0])
    u = action[:, 0].to(dtype=obs.dtype, device=obs.device).clamp(-2.0, 2.0)
    return -(theta.square() + 0.1 * obs[:, 2].square() + 0.001 * u.square()).to(next_obs.dtype)


def mountain_car_termination(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
    """
    MountainCarContinuous-v0 termination: ``position >= 0.45 and velocity >= 0`` after the step.

    :param obs: observations ``[position, velocity]``, shape ``[B, 2]``
    :param action: actions, shape ``[B, 1]``
    :param next_obs: next observations, shape ``[B, 2]``
    :return: shape ``[B]`` bool
    """
    return (next_obs[:, 0] >= 0.45) & (next_obs[:, 1] >= 0.0)


def mountain_car_reward(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
    """
    MountainCarContinuous-v0 reward ``100 * terminated - 0.1 * action[0]^2``.

    The env clips the force applied to the car, but not the action in the reward, so neither does this.

    :param obs: observations, shape ``[B, 2]``
    :param action: actions, shape ``[B, 1]``
    :param next_obs: next observations, shape ``[B, 2]``
    :return: shape ``[B]``
    """
    goal = mountain_car_termination(obs, action, next_obs).to(next_obs.dtype)
    return 100.0 * goal - 0.1 * _ctrl_sq(action[:, :1], next_obs)


def _register_defaults() -> None:
    """Register the functions of the known gymnasium environments."""
    # HalfCheetah, Swimmer: v4 and v5 have the same observation layout and reward.
    # HalfCheetah integrates with semi-implicit Euler over 5 substeps: a linear velocity profile would give w = 0.6,
    # w = 0.7 fits the measured displacements best (mean abs error 0.064 vs 0.089, same on 3 seeds).
    half_cheetah = _make_locomotion_fns(x_vel_idx=8, ctrl_cost_weight=0.1, end_velocity_weight=0.7)
    swimmer = _make_locomotion_fns(x_vel_idx=3, ctrl_cost_weight=1e-4)
    for version in ("v4", "v5"):
        register_env_fns(f"HalfCheetah-{version}", *half_cheetah)
        register_env_fns(f"Swimmer-{version}", *swimmer)
        # Same observation layouts in v4 and v5, but v4 rewards differ on the terminating step (healthy / alive
        # reward still given) and v4 Reacher uses the distance before the step (and has an 11-dim obs)
        v4 = version == "v4"
        register_env_fns(f"Hopper-{version}", *_make_locomotion_fns(5, 1e-3, _hopper_healthy, always_healthy_reward=v4))
        register_env_fns(f"Walker2d-{version}", *_make_locomotion_fns(8, 1e-3, _walker_healthy, always_healthy_reward=v4))
        register_env_fns(f"InvertedPendulum-{version}", *_make_inverted_pendulum_fns(reward_on_termination=v4))
        # obs [x, sin q1, sin q2, cos q1, cos q2, ...] and [cos q1, cos q2, sin q1, sin q2, ...]: the pairs are angles
        double_pendulum = _make_inverted_double_pendulum_fns(reward_on_termination=v4)[:2]
        register_env_fns(f"InvertedDoublePendulum-{version}", *double_pendulum, unit_circle([(3, 1), (4, 2)]))
        register_env_fns(f"Reacher-{version}", *_make_reacher_fns(before_step=v4)[:2], unit_circle([(0, 2), (1, 3)]))
    # Ant-v5 obs: [qpos[2:] (13), qvel (14), clip(cfrc_ext[1:], -1, 1) (78)]; Ant-v4 (default use_contact_forces=False)
    # has no contact forces in obs and no contact cost
    ant_v5 = _make_locomotion_fns(13, 0.5, _ant_healthy, contact_slice=slice(27, None), contact_cost_weight=5e-4)
    register_env_fns("Ant-v5", *ant_v5)
    register_env_fns("Ant-v4", *_make_locomotion_fns(13, 0.5, _ant_healthy, always_healthy_reward=True))
    register_env_fns("Pendulum-v1", pendulum_reward, never_terminates, unit_circle([(0, 1)]))  # obs [cos, sin, theta_dot]
    register_env_fns("MountainCarContinuous-v0", mountain_car_reward, mountain_car_termination)


_register_defaults()
