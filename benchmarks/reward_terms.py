"""
What a locomotion return is made of: the deterministic evaluation episodes of checkpoints of ``sample_efficiency.py``
or ``lever_screen.py`` (MI, or the zoo's PPO and TRPO), with the sum of each of the MuJoCo env's reward terms (its
``info["reward_*"]``: forward, survive or healthy, ctrl, contact), the episode lengths and how far the body went
along x. A return of 1,000 on Ant-v5 can be an ant that walks or one that stands still for 1,000 steps; this says
which::

    python benchmarks/reward_terms.py --env Ant-v5 --algo mi --hyperparams n_real_steps=4000 \
        --checkpoints benchmarks/results/screen/Ant-v5/ckpt/real_4000/Ant-v5_mi_0
    python benchmarks/reward_terms.py --env Ant-v5 --algo ppo --checkpoints benchmarks/results/ckpt/Ant-v5_ppo_{0,1,2}

The episodes are the ones ``sample_efficiency.py`` evaluates (the same settings, seeds ``seed + 10000``), so the
return printed is the row's. One JSON line per checkpoint is appended to ``--out``.
"""

import argparse
import re
from pathlib import Path
from typing import Any

import numpy as np
from report import append_row
from sample_efficiency import load_checkpoint, load_zoo_config, parse_overrides

from sb3_mi.settings import evaluate


def reward_terms(env_id: str, algo: str, checkpoint: Path, n_episodes: int, overrides: dict[str, Any]) -> dict[str, Any]:
    """
    :param env_id: Gymnasium id of the run
    :param algo: Zoo algorithm of the run (``mi``, ``ppo``, ``trpo``)
    :param checkpoint: The checkpoint's path without suffix; its seed is the number the name ends with
    :param n_episodes: Deterministic evaluation episodes
    :param overrides: Hyperparameters of the run beside its yml entry (they only matter for how its env is made)
    :return: The row: per episode its return, length, distance along x and the sum of each reward term
    """
    seed = int(re.search(r"(\d+)$", checkpoint.name).group(1))  # type: ignore[union-attr]
    config = load_zoo_config(algo, env_id, overrides)
    model = load_checkpoint(config, checkpoint, seed, real_data=False)
    sums: dict[str, float] = {}
    episodes: list[dict[str, float]] = []

    def on_step(local: dict[str, Any], _: dict[str, Any]) -> None:
        info = local["info"]
        sums.setdefault("x_start", info.get("x_position", np.nan))
        step = {"episode_return": local["reward"], "length": 1} | {k: v for k, v in info.items() if k.startswith("reward_")}
        for key, value in step.items():
            sums[key] = sums.get(key, 0.0) + float(value)
        if local["done"]:
            distance = info.get("x_position", np.nan) - sums.pop("x_start")
            episodes.append({"distance": distance, **sums, "length": int(sums["length"])})
            sums.clear()

    # sample_efficiency.py's evaluation, its episodes (seed + 10000) and its env (VecNormalize synced, raw rewards)
    evaluate(model, config.make_env(seed, eval_env=True), n_episodes, seed + 10_000, callback=on_step)
    return dict(env=env_id, algo=algo, checkpoint=str(checkpoint), real_steps=model.num_timesteps, episodes=episodes)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True, help="gymnasium id")
    parser.add_argument("--algo", default="mi", help="zoo algorithm of the checkpoints")
    parser.add_argument("--checkpoints", nargs="+", type=Path, required=True, help="paths without suffix")
    parser.add_argument("--episodes", type=int, default=10, help="deterministic episodes (sample_efficiency.py's 10)")
    parser.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY=VALUE", help="the run's overrides (a lever's)")
    parser.add_argument("--out", type=Path, default=None, help="JSON-lines file to append the rows to")
    args = parser.parse_args(argv)
    overrides = parse_overrides(args.hyperparams, [args.algo])[args.algo]
    for checkpoint in args.checkpoints:
        row = reward_terms(args.env, args.algo, checkpoint, args.episodes, overrides)
        keys = [key for key in row["episodes"][0] if key not in ("episode_return", "length")]
        means = {key: float(np.mean([episode[key] for episode in row["episodes"]])) for key in keys}
        lengths = [episode["length"] for episode in row["episodes"]]
        print(
            f"{checkpoint.name} at {row['real_steps']} real steps: return "
            f"{np.mean([e['episode_return'] for e in row['episodes']]):.1f}, length {min(lengths)}-{max(lengths)}, "
            + ", ".join(f"{key.removeprefix('reward_')} {value:.1f}" for key, value in means.items())
        )
        if args.out is not None:
            append_row(args.out, row)


if __name__ == "__main__":
    main()
