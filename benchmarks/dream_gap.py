"""
The dream gap: does the dream tell the policy the truth? From the same real states, the agent's policy is run for H
steps in the real MuJoCo env (its simulator state set to the stored observation) and in the dream, and the two returns
are compared. A dream that the policy exploits shows up as a dream return far above the real one, with little
correlation between the two across start states.

    python benchmarks/dream_gap.py --checkpoint benchmarks/results/ckpt/HalfCheetah-v5_mi_0 --env HalfCheetah-v5

``--checkpoint`` is the path without suffix of an MIAgent zip and its real data (``.zip`` and ``.real.pkl``, as
benchmarks/sample_efficiency.py writes them after each budget). Works for the MuJoCo envs whose observation is
``qpos[k:]`` followed by ``qvel`` (HalfCheetah, Hopper, Walker2d, Swimmer, InvertedPendulum; Ant with mi.yml's
``env_kwargs``, which every checkpoint-reading benchmark makes its real env with) and for Pendulum-v1
(observation cos, sin, angular velocity). ``--initial-states`` draws the starts from the real episodes' first states
(where an evaluation starts: Pendulum hanging at a random angle) instead of from all real states.
"""

import argparse
import inspect
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from report import append_row

from sb3_mi import MIAgent
from sb3_mi.dynamics import GaussianTransition
from sb3_mi.settings import load_hyperparams


def checkpoint_parser(description: str, out: str) -> argparse.ArgumentParser:
    """:return: A parser with the options every checkpoint-reading benchmark takes (checkpoint, env, seed, out)"""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="path of the MIAgent zip and .real.pkl, without suffix")
    parser.add_argument("--env", required=True, help="gymnasium id of the agent's env")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=out, help="JSON lines file to append to")
    return parser


def real_env(env_id: str) -> gym.Env:
    """:return: The real env of a run of mi.yml's entry: ``gym.make`` with the entry's ``env_kwargs`` (Ant-v5's 27 dims)"""
    return gym.make(env_id, **load_hyperparams(env_id, "mi").env_kwargs)


def load_checkpoint(args: argparse.Namespace, **kwargs: Any) -> MIAgent:
    """
    One torch thread, torch seeded with ``args.seed``.

    :param kwargs: MIAgent keywords replacing the saved ones before the dream is built (``dream_horizon=1000``, ...);
        the dream's TRPO keywords (``gamma``, ``target_kl``, ...) reach it (:meth:`sb3_mi.MIAgent.load`)
    :return: The MIAgent saved at ``args.checkpoint`` (.zip) with its real data (.real.pkl), on a fresh ``args.env`` env
    """
    unknown = sorted(set(kwargs) - set(inspect.signature(MIAgent.__init__).parameters))
    if unknown:  # MIAgent.load sets any attribute it is given: a misspelt keyword would change nothing, silently
        raise SystemExit(f"not MIAgent keywords: {', '.join(unknown)} (MIAgent's docstring lists them)")
    th.set_num_threads(1)
    th.manual_seed(args.seed)
    agent = MIAgent.load(f"{args.checkpoint}.zip", env=real_env(args.env), device="cpu", **kwargs)
    agent.load_replay_buffer(f"{args.checkpoint}.real.pkl")
    return agent


def real_episode(
    agent: MIAgent, env: gym.Env, seed: int, max_steps: int | None = None
) -> tuple[np.ndarray, np.ndarray, list[float], bool]:
    """
    :param agent: Its policy acts, deterministic
    :param env: The real gymnasium env, reset with ``seed``
    :param max_steps: Stop after this many steps (None: at the episode's end)
    :return: The states of one deterministic real episode (its first included), its actions, its rewards and whether
        it terminated
    """
    obs, _ = env.reset(seed=seed)
    states, terminated, truncated = [obs], False, False
    actions: list[np.ndarray] = []
    rewards: list[float] = []
    while not (terminated or truncated) and (max_steps is None or len(actions) < max_steps):
        action, _ = agent.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        states.append(obs)
        actions.append(action)
        rewards.append(float(reward))
    return np.array(states), np.array(actions), rewards, bool(terminated)


def set_env_state(env: gym.Env, obs: np.ndarray) -> None:
    """
    Put the env in the state of an observation: a MuJoCo env whose observation is ``qpos[k:] ++ qvel`` (the excluded
    positions keep their value), or Pendulum-v1 (angle and angular velocity from cos, sin, velocity).
    """
    sim: Any = env.unwrapped  # a MujocoEnv or PendulumEnv: their state attributes are not on gym.Env
    env_id = sim.spec.id if sim.spec is not None else type(sim).__name__
    if env_id.startswith("Pendulum"):
        sim.state = np.array([np.arctan2(obs[1], obs[0]), obs[2]], dtype=np.float64)
        if not np.allclose(sim._get_obs(), obs, atol=1e-5):
            raise ValueError(f"{env_id}: setting the state did not reproduce the observation")
        return
    n_pos = len(obs) - sim.model.nv
    if n_pos < 0 or n_pos > sim.model.nq:
        raise ValueError(f"an observation of size {len(obs)} is not qpos[k:] ++ qvel for {env_id}")
    qpos = sim.data.qpos.copy()
    qpos[sim.model.nq - n_pos :] = obs[:n_pos]
    sim.set_state(qpos, obs[n_pos:])
    if not np.allclose(sim._get_obs(), obs):
        raise ValueError(f"{env_id}: setting the state did not reproduce the observation")


@th.no_grad()
def one_step_error(transition: GaussianTransition, obs: th.Tensor, actions: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
    """
    :param transition: The model (an agent's ``transition``)
    :return: Its one-step error on real transitions, per transition and state dimension: the distance between its mean
        prediction (the members' mean) and the real next state, in units of the state's std, (n, obs_dim)
    """
    obs, actions, next_obs = (th.as_tensor(x, dtype=th.float64) for x in (obs, actions, next_obs))
    return (transition.predict_mean(obs, actions) - next_obs).abs() / transition.obs_normalizer.std


def dream_from(agent: MIAgent, start: th.Tensor, horizon: int, deterministic: bool) -> tuple[list[float], np.ndarray, bool]:
    """
    :return: The rewards and the states of ``horizon`` policy steps from the state ``start`` (1, obs_dim) in the dream,
        and whether its episode terminated (it ends there); an ensemble's members are drawn with a fixed generator
    """
    state, rewards, states = start.clone(), [], []
    members = np.random.default_rng(0)  # an ensemble's draws of members (dream_member "random" or "elite")
    for _ in range(horizon):
        action, _ = agent.predict(state[0].numpy(), deterministic=deterministic)
        state, reward, terminated, _ = agent.dynamics.step(state, th.as_tensor(action)[None], members)
        rewards.append(float(reward[0]))
        states.append(state[0].numpy())
        if bool(terminated[0]):
            return rewards, np.array(states), True
    return rewards, np.array(states), False


def trajectories_from(
    agent: MIAgent, env: gym.Env, start: th.Tensor, horizon: int, deterministic: bool
) -> tuple[list[float], list[float], np.ndarray, np.ndarray]:
    """
    :return: The rewards and the states of ``horizon`` policy steps from the state ``start`` (1, obs_dim), in the real
        env and in the dream (each ends early where its episode terminates)
    """
    env.reset(seed=0)
    set_env_state(env, start[0].numpy())
    obs, real_rewards, real_states = start[0].numpy(), [], []
    for _ in range(horizon):
        action, _ = agent.predict(obs, deterministic=deterministic)
        obs, reward, terminated, _, _ = env.step(action)
        real_rewards.append(float(reward))
        real_states.append(obs)
        if terminated:
            break
    dream_rewards, dream_states, _ = dream_from(agent, start, horizon, deterministic)
    return real_rewards, dream_rewards, np.array(real_states), dream_states


def returns_from(agent: MIAgent, env: gym.Env, start: th.Tensor, horizon: int, deterministic: bool) -> tuple[float, float]:
    """:return: The real and the dream return of ``horizon`` policy steps from the state ``start`` (1, obs_dim)"""
    real, dream, _, _ = trajectories_from(agent, env, start, horizon, deterministic)
    return sum(real), sum(dream)


def plot_trajectories(agent: MIAgent, env: gym.Env, start: th.Tensor, horizon: int, path: str) -> None:
    """
    Plot each state dimension of one start's real and dream trajectories (and, if the dream projects its states, of
    the dream without the projection) to ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    real_rewards, dream_rewards, real_states, dream_states = trajectories_from(agent, env, start, horizon, True)
    curves = [("real env", real_states, real_rewards), ("dream", dream_states, dream_rewards)]
    project_fn = agent.dynamics.project_fn
    if project_fn is not None:
        agent.dynamics.project_fn = None
        try:
            _, unprojected_rewards, _, unprojected_states = trajectories_from(agent, env, start, horizon, True)
        finally:
            agent.dynamics.project_fn = project_fn
        curves.append(("dream without project_states", unprojected_states, unprojected_rewards))
    obs_dim = start.shape[1]
    fig, axes = plt.subplots(obs_dim, 1, figsize=(7, 1.6 * obs_dim + 0.6), sharex=True, squeeze=False)
    for label, states, rewards in curves:
        for dim, ax in enumerate(axes[:, 0]):
            ax.plot(states[:, dim], label=f"{label} (return {sum(rewards):.0f})", linewidth=1.2)
            ax.set_ylabel(f"obs[{dim}]")
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("policy step from the same real state")
    fig.suptitle(f"{env.spec.id if env.spec else ''}: real and dream trajectories, {agent.num_timesteps} real steps")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def main() -> None:
    parser = checkpoint_parser(__doc__, "benchmarks/results/dream_gap.jsonl")
    parser.add_argument("--horizons", nargs="+", type=int, default=[20, 50, 200], help="steps of each comparison")
    parser.add_argument("--n-starts", type=int, default=24, help="real start states, drawn uniformly from the real data")
    parser.add_argument("--last-generations", type=int, default=None, help="draw starts from the last n generations only")
    parser.add_argument("--initial-states", action="store_true", help="draw starts from the real episodes' first states")
    parser.add_argument("--stochastic", action="store_true", help="sample the policy (default: deterministic, as evaluated)")
    parser.add_argument("--plot", default=None, help="plot the first start's trajectories (longest horizon) to this PNG")
    args = parser.parse_args()
    agent = load_checkpoint(args)
    agent.transition.eval()
    generations = agent.real_data.generations[-args.last_generations :] if args.last_generations else None
    if args.initial_states:
        states = agent.real_data.initial_obs()
    else:
        states = th.cat([g.obs for g in generations]) if generations else agent.real_data.all_obs()
    picks = np.random.default_rng(args.seed).integers(len(states), size=args.n_starts)
    env = real_env(args.env)
    row = {"env": args.env, "checkpoint": args.checkpoint, "real_steps": agent.num_timesteps, "n_starts": args.n_starts}
    row.update(last_generations=args.last_generations, initial_states=args.initial_states, deterministic=not args.stochastic)
    row["project_states"] = agent.dynamics.project_fn is not None
    row["horizons"] = {}
    for horizon in args.horizons:
        pairs = np.array([returns_from(agent, env, states[i : i + 1], horizon, not args.stochastic) for i in picks])
        real, dream = pairs[:, 0], pairs[:, 1]
        corr = float(np.corrcoef(real, dream)[0, 1]) if real.std() > 0 and dream.std() > 0 else float("nan")
        row["horizons"][horizon] = {
            "real_mean": float(real.mean()),
            "dream_mean": float(dream.mean()),
            "correlation": corr,
            "dream_minus_real_median": float(np.median(dream - real)),
        }
        print(f"H={horizon:4d}: real {real.mean():9.2f}  dream {dream.mean():9.2f}  correlation {corr:5.2f}")
    append_row(args.out, row)
    if args.plot:
        plot_trajectories(agent, env, states[picks[0] : picks[0] + 1], max(args.horizons), args.plot)


if __name__ == "__main__":
    main()
