"""
Quickstart: Model Imitation on InvertedPendulum-v5 with the paper's settings, in a few thousand real env steps.

MI learns a model of the env from the real transitions it collects (matching the distribution of the model's
multi-step rollouts to the real ones with a WGAN) and trains a TRPO policy inside that model. ``learn`` counts REAL
env steps only: the steps taken in the model are free.

    python examples/quickstart.py                    # 10000 real steps, then 10 evaluation episodes
    python examples/quickstart.py --timesteps 10000 --seed 1
"""

import argparse
import time

import torch as th

from sb3_mi import MIAgent
from sb3_mi.settings import TINY, evaluate, load_hyperparams


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="InvertedPendulum-v5", help="gymnasium id (settings: its mi.yml entry)")
    parser.add_argument("--timesteps", type=int, default=10_000, help="real env steps to train for")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-eval-episodes", type=int, default=10, help="deterministic evaluation episodes")
    parser.add_argument("--tiny", action="store_true", help="tiny networks and updates (smoke test)")
    args = parser.parse_args()
    th.set_num_threads(1)

    # The tuned settings of sb3_mi/zoo_hyperparams/mi.yml for this env, read as rl-zoo3 reads them
    config = load_hyperparams(args.env, "mi", TINY["mi"] if args.tiny else None)
    print(f"{args.env} settings: {config.hyperparams}")
    agent = MIAgent(env=config.make_env(args.seed), seed=args.seed, **config.kwargs)

    start = time.perf_counter()
    agent.learn(total_timesteps=args.timesteps, progress_bar=True)
    wall = time.perf_counter() - start

    eval_env = config.make_env(args.seed, eval_env=True)
    mean, std = evaluate(agent, eval_env, args.n_eval_episodes, seed=args.seed + 10_000)
    for env in (agent.get_env(), eval_env):
        env.close()
    print(f"{args.env}: deterministic return {mean:.1f} ± {std:.1f} over {args.n_eval_episodes} episodes "
          f"after {agent.num_timesteps} real env steps")  # fmt: skip
    print(f"wall time: {wall:.1f} s for {agent.num_timesteps} real steps ({agent.generation} generations)")


if __name__ == "__main__":
    main()
