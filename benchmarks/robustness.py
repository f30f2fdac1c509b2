"""
Robustness: MIAgent with its DEFAULT settings (no mi.yml entry) on every gymnasium env with continuous actions, for a
number of real steps, recording per (env, seed) whether the run finished, the rollbacks of the recovery rule and what
they were for, the error if it stopped, the wall time and the deterministic return at the end.

    python benchmarks/robustness.py --envs Hopper-v5 Ant-v5 --seeds 0 --timesteps 20000

Rows go to ``--out`` (JSON lines; an (env, seed) already run by this version of sb3-mi is skipped), and the table is
printed from them.
"""

import argparse
import json
import time
import traceback
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from report import append_row, load_rows
from sample_efficiency import machine_info, package_versions
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_mi import MIAgent
from sb3_mi.settings import TINY

ENVS = [
    "Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Humanoid-v5", "HumanoidStandup-v5", "InvertedDoublePendulum-v5",
    "InvertedPendulum-v5", "Pusher-v5", "Reacher-v5", "Swimmer-v5", "Walker2d-v5", "Pendulum-v1", "MountainCarContinuous-v0",
]  # fmt: skip
"""Every MuJoCo and classic-control env with continuous actions that gymnasium ships."""


def run(env_id: str, seed: int, timesteps: int, overrides: dict[str, Any]) -> dict[str, Any]:
    """:return: The row of one run of MIAgent's defaults (plus ``overrides``) on ``env_id``"""
    th.set_num_threads(1)
    start, row = time.perf_counter(), {"env": env_id, "seed": seed, "timesteps": timesteps, "overrides": overrides}
    agent = MIAgent("MlpPolicy", env_id, seed=seed, **overrides)
    try:
        agent.learn(timesteps)
        row["finished"], row["error"] = True, None
    except (FloatingPointError, ValueError, RuntimeError) as error:
        row["finished"], row["error"] = False, f"{type(error).__name__}: {error}"
        row["traceback"] = traceback.format_exc(limit=3)
    row["wall_time_s"] = round(time.perf_counter() - start, 1)
    row["real_steps"], row["generations"] = int(agent.num_timesteps), agent.generation
    row["model_rollbacks"], row["policy_rollbacks"] = agent.model_rollback.total, agent.trpo.rollback.total
    row["model_faults"], row["policy_faults"] = agent.model_rollback.faults[:5], agent.trpo.rollback.faults[:5]
    row["dream_clipped_states"], row["dream_halted_steps"] = agent.dynamics.n_clipped, agent.dynamics.n_halted
    row["dream_left_data_box"], row["dream_steps"] = agent.dynamics.n_left_data, agent.trpo.num_timesteps
    per_dim = agent.dynamics.n_clipped_dims
    top = th.argsort(per_dim, descending=True)[:10]
    row["clipped_dims_top"] = {int(d): int(per_dim[d]) for d in top if per_dim[d] > 0}  # state dim: dream steps clipped
    row["constant_dims"] = int((agent.transition.obs_normalizer.varying == 0).sum())
    params_finite = all(bool(th.isfinite(p).all()) for p in agent.policy.parameters())
    if params_finite:
        mean, _ = evaluate_policy(agent, gym.make(env_id), n_eval_episodes=5, deterministic=True)
        row["final_return"] = float(mean)
    row.update(machine=machine_info(), versions=package_versions(), time=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    return row


def table(rows: list[dict[str, Any]]) -> str:
    """:return: A markdown table of the rows"""
    lines = ["| env | seed | code | finished | model / policy rollbacks | first fault | clipped dream steps | wall time (s) "
             "| return at the end |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        fault = (r["model_faults"] or r["policy_faults"] or [r["error"] or "-"])[0]
        ret = f"{r['final_return']:.1f}" if r.get("final_return") is not None else "-"
        clipped = f"{r['dream_clipped_states'] / r['dream_steps']:.1%}" if r.get("dream_steps") else "-"
        code = " ".join(filter(None, (r["versions"].get("sb3-mi"), r["versions"].get("sb3-mi-commit"))))
        lines.append(f"| {r['env']} | {r['seed']} | {code} | {'yes' if r['finished'] else 'NO'} | {r['model_rollbacks']} / "
                     f"{r['policy_rollbacks']} | {fault} | {clipped} | {r['wall_time_s']:.0f} | {ret} |")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=ENVS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--timesteps", type=int, default=20_000, help="real steps of each run (20 generations)")
    parser.add_argument("--tiny", action="store_true", help="tiny networks and updates (a smoke test, not results)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "robustness.jsonl")
    parser.add_argument("--table-only", action="store_true")
    args = parser.parse_args()
    # TINY holds the zoo's strings ("dict(net_arch=[16])"): evaluated here as the zoo evaluates them
    overrides = {k: eval(v) if isinstance(v, str) else v for k, v in TINY["mi"].items()} if args.tiny else {}
    if not args.table_only:
        # a run already made by this version of sb3-mi is skipped (one made by an older version is run again)
        version = package_versions()["sb3-mi"]
        done = {
            (r["env"], r["seed"], r["timesteps"])
            for r in load_rows(args.out)
            if r.get("overrides") == overrides and r["versions"].get("sb3-mi") == version
        }
        for env_id in args.envs:
            for seed in args.seeds:
                if (env_id, seed, args.timesteps) in done:
                    continue
                row = run(env_id, seed, args.timesteps, overrides)
                append_row(args.out, row)
                print(json.dumps({k: row[k] for k in ("env", "seed", "finished", "error", "model_rollbacks",
                                                      "policy_rollbacks", "wall_time_s") if k in row}))  # fmt: skip
    rows = [r for r in load_rows(args.out) if r["env"] in args.envs and r.get("overrides") == overrides]
    print(table(rows))
    if rows:
        print(f"total wall time {sum(r['wall_time_s'] for r in rows):.0f} s over {len(rows)} runs; "
              f"finished {int(np.sum([r['finished'] for r in rows]))}")  # fmt: skip


if __name__ == "__main__":
    main()
