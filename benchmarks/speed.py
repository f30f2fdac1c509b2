"""
Where the time of an MI run goes, and how fast the dream env steps.

    python benchmarks/speed.py --env HalfCheetah-v5 --timesteps 5000

Prints (and appends to benchmarks/results/speed.jsonl) the real steps per second of a whole MI run with its split into
real collection, model imitation and TRPO in the dream; the dream-env steps per second of DreamVecEnv at 1, 16 and 256
envs against the real env's raw steps per second; and the peak resident memory of the process.

    python benchmarks/speed.py --env HalfCheetah-v5 --ensemble 1 5 7

times the ensemble instead: for each K, dream-env steps per second at 16 and 256 envs (every member in one batched
forward) and the wall time of one model-imitation update of all K members, against K times that of one model
(``--per-member-critic``: also with one critic per member instead of the shared one).
"""

import argparse
import json
import platform
import resource
import time

import gymnasium as gym
import numpy as np
import torch as th
from report import append_row

from sb3_mi import MIAgent


def real_env_steps_per_second(env_id: str, n_steps: int = 5000) -> float:
    """:return: Raw steps per second of the real env under random actions"""
    env = gym.make(env_id)
    env.reset(seed=0)
    actions = [env.action_space.sample() for _ in range(n_steps)]
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return n_steps / (time.perf_counter() - start)


def dream_steps_per_second(agent: MIAgent, n_envs: int, seconds: float = 2.0) -> float:
    """:return: Transitions per second of a DreamVecEnv with ``n_envs`` envs over the agent's learned model"""
    from sb3_mi.dream import DreamVecEnv

    dream = DreamVecEnv(agent.dynamics, n_envs, agent.observation_space, agent.action_space, agent.dream_horizon, seed=0)
    dream.reset()
    actions = np.stack([agent.action_space.sample() for _ in range(n_envs)])
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        dream.step(actions)
        steps += n_envs
    return steps / (time.perf_counter() - start)


def update_ms(agent: MIAgent, n_updates: int = 10) -> float:
    """:return: Milliseconds of one model-imitation update (critic and every member) on the agent's data and queue"""
    policies = agent.queued_policies()
    agent.imitation.train()
    agent.imitation.update(agent.real_data, policies)  # warm-up
    start = time.perf_counter()
    for _ in range(n_updates):
        agent.imitation.update(agent.real_data, policies)
    agent.imitation.eval()
    return 1000 * (time.perf_counter() - start) / n_updates


def ensemble_speed(env_id: str, n_models: list[int], kwargs: dict, per_member_critic: bool = False) -> dict:
    """
    :return: Per K: dream steps per second at 16 and 256 envs and the ms of one model update (after 2 generations);
        with ``per_member_critic``, for K > 1 also the ms of one update with one critic per member (``shared_critic=False``)
    """
    rows = {}
    for k in n_models:
        settings = {"n_transition": 5, "n_policy": 1, "n_l2_steps": 5, **kwargs, "n_models": k}
        agent = MIAgent("MlpPolicy", env_id, seed=0, **settings)
        agent.learn(2 * agent.n_real_steps)
        agent.transition.eval()
        rows[k] = {
            "dream_steps_per_s": {n: round(dream_steps_per_second(agent, n)) for n in (16, 256)},
            "model_update_ms": round(update_ms(agent), 1),
        }
        if per_member_critic and k > 1:
            agent = MIAgent("MlpPolicy", env_id, seed=0, **settings, shared_critic=False)
            agent.learn(2 * agent.n_real_steps)
            rows[k]["model_update_ms_per_member_critic"] = round(update_ms(agent), 1)
    one = rows.get(1)
    for k, row in rows.items():
        if one is not None:
            row["update_vs_k_single"] = round(row["model_update_ms"] / (k * one["model_update_ms"]), 2)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah-v5", help="gymnasium env id")
    parser.add_argument("--timesteps", type=int, default=5000, help="real steps of the timed MI run")
    parser.add_argument("--hyperparams", nargs="*", default=[], help="MIAgent keywords, key=value (python literals)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", default="benchmarks/results/speed.jsonl", help="JSON lines file to append to")
    parser.add_argument("--ensemble", nargs="+", type=int, default=None, metavar="K", help="time ensembles of K members")
    parser.add_argument("--per-member-critic", action="store_true", help="with --ensemble: also time one critic a member")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    kwargs = {key: eval(value) for key, value in (item.split("=", 1) for item in args.hyperparams)}
    if args.ensemble:
        machine = f"{platform.processor() or platform.machine()}, {th.get_num_threads()} torch thread(s)"
        row = {"env": args.env, "ensemble": ensemble_speed(args.env, args.ensemble, kwargs, args.per_member_critic)}
        row["hyperparams"] = kwargs
        row["machine"] = machine
        print(json.dumps(row, indent=2))
        append_row(args.out, row)
        return
    agent = MIAgent("MlpPolicy", args.env, seed=0, **kwargs)
    start = time.perf_counter()
    agent.learn(args.timesteps)
    wall = time.perf_counter() - start
    real_s, model_s = agent.timings["real_collection"], agent.timings["model_imitation"]
    row = {
        "env": args.env,
        "real_steps": agent.num_timesteps,
        "dream_steps": agent.trpo.num_timesteps,
        "wall_s": round(wall, 1),
        "real_steps_per_s": round(agent.num_timesteps / wall, 1),
        "split_s": {"real_collection": round(real_s, 1), "model_imitation": round(model_s, 1)},
        "real_env_raw_steps_per_s": round(real_env_steps_per_second(args.env)),
        "dream_steps_per_s": {n: round(dream_steps_per_second(agent, n)) for n in (1, 16, 256)},
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
        "hyperparams": kwargs,
        "machine": f"{platform.processor() or platform.machine()}, {th.get_num_threads()} torch thread(s)",
    }
    row["split_s"]["dream_policy"] = round(wall - real_s - model_s, 1)
    print(json.dumps(row, indent=2))
    append_row(args.out, row)


if __name__ == "__main__":
    main()
