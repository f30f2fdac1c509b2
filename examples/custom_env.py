"""
MI on your own env: a 2-D point mass that must reach a goal, with its own batched reward and termination functions.

MI's learned model predicts the next state only; the dream recomputes the reward and the termination from
(obs, action, next_obs). For gymnasium's envs sb3_mi knows these functions; for your env, pass them as
``reward_fn=`` / ``termination_fn=``: torch functions of batched tensors ``[B, obs_dim], [B, act_dim], [B, obs_dim]``
that return a ``[B]`` tensor, with no Python loop over the batch. (``sb3_mi.env_fns.register_env_fns(env_id, ...)``
registers them for an env id instead.) Without them MI learns reward and termination heads and warns.

    python examples/custom_env.py --timesteps 5000
"""

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_mi.settings import TINY, evaluate, load_hyperparams

ENV_ID = "PointMassReach-v0"
DT, DAMPING, GOAL_RADIUS, ACTION_COST = 0.1, 0.9, 0.1, 0.1


class PointMassReach(gym.Env):
    """
    A point mass in the square [-1, 1]^2, pushed by a bounded 2-D force, must reach a random goal.
    Observation: position (2), velocity (2), goal (2). Reward: minus the distance to the goal after the step, minus a
    small action cost. The episode terminates within ``GOAL_RADIUS`` of the goal and is truncated after 100 steps
    (the ``TimeLimit`` of the registration).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self) -> None:
        super().__init__()
        self.observation_space = spaces.Box(-1.5, 1.5, shape=(6,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.state = np.zeros(6, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        position, goal = self.np_random.uniform(-1, 1, size=(2, 2))
        self.state = np.concatenate([position, np.zeros(2), goal]).astype(np.float32)
        return self.state.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        action = np.clip(action, -1.0, 1.0)
        velocity = DAMPING * self.state[2:4] + DT * action
        position = np.clip(self.state[:2] + DT * velocity, -1.0, 1.0)
        self.state = np.concatenate([position, velocity, self.state[4:]]).astype(np.float32)
        distance = float(np.linalg.norm(position - self.state[4:]))
        reward = -distance - ACTION_COST * float(np.square(action).sum())
        return self.state.copy(), reward, distance < GOAL_RADIUS, False, {}


def reward_fn(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
    """:return: The env's reward for a batch of transitions, shape ``[B]``"""
    distance = th.linalg.vector_norm(next_obs[:, :2] - next_obs[:, 4:6], dim=1)
    return -distance - ACTION_COST * action.clamp(-1.0, 1.0).square().sum(dim=1)


def termination_fn(obs: th.Tensor, action: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
    """:return: The env's termination for a batch of transitions, shape ``[B]`` (bool)"""
    return th.linalg.vector_norm(next_obs[:, :2] - next_obs[:, 4:6], dim=1) < GOAL_RADIUS


gym.register(ENV_ID, entry_point=PointMassReach, max_episode_steps=100)


def check_fns(n_steps: int = 200) -> float:
    """:return: The largest gap between the batched functions and the env over ``n_steps`` random steps"""
    env, gap = gym.make(ENV_ID), 0.0
    obs, _ = env.reset(seed=0)
    for _ in range(n_steps):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        batch = [th.as_tensor(x)[None] for x in (obs, action, next_obs)]
        gap = max(gap, abs(float(reward_fn(*batch)[0]) - reward), float(bool(termination_fn(*batch)[0]) != terminated))
        obs = env.reset()[0] if terminated or truncated else next_obs
    env.close()
    return gap


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=5000, help="real env steps to train for")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-eval-episodes", type=int, default=10, help="deterministic evaluation episodes")
    parser.add_argument("--tiny", action="store_true", help="tiny networks and updates (smoke test)")
    args = parser.parse_args()
    th.set_num_threads(1)
    print(f"reward_fn / termination_fn vs the env, largest gap over 200 random steps: {check_fns():.2e}")

    # An unlisted env id gets mi.yml's `default:` entry
    config = load_hyperparams(ENV_ID, "mi", TINY["mi"] if args.tiny else None)
    eval_env = config.make_env(args.seed, eval_env=True)
    agent = config.build(seed=args.seed, reward_fn=reward_fn, termination_fn=termination_fn)
    before = evaluate(agent, eval_env, args.n_eval_episodes, seed=args.seed + 10_000)
    start = time.perf_counter()
    agent.learn(total_timesteps=args.timesteps, progress_bar=True)
    wall = time.perf_counter() - start
    after = evaluate(agent, eval_env, args.n_eval_episodes, seed=args.seed + 10_000)
    print(f"{ENV_ID}: deterministic return {before[0]:.1f} ± {before[1]:.1f} before training, "
          f"{after[0]:.1f} ± {after[1]:.1f} after {agent.num_timesteps} real env steps ({wall:.1f} s)")  # fmt: skip
    for env in (agent.get_env(), eval_env):
        env.close()


if __name__ == "__main__":
    main()
