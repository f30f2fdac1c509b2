"""
MI vs TRPO vs PPO on one env for one real-step budget, over several seeds, then a learning-curve PNG.

Every algorithm uses its packaged tuned settings (``sb3_mi.settings.load_hyperparams``: mi.yml, trpo.yml, ppo.yml)
and is evaluated deterministically at evenly spaced real-step budgets up to ``--timesteps``; the curve shows the
mean over seeds with the min-max band, real env steps on the x axis. (``benchmarks/sample_efficiency.py`` in a
checkout does the same with checkpoints, resumption and JSON lines.)

    python examples/compare_with_trpo.py --env InvertedPendulum-v5 --timesteps 10000 --seeds 0 1 2
"""

import argparse
from pathlib import Path

import matplotlib
import numpy as np
import torch as th

from sb3_mi.settings import TINY, evaluate, load_hyperparams

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def learning_curve(algo: str, env_id: str, seed: int, budgets: list[int], n_eval_episodes: int, tiny: bool) -> list[float]:
    """:return: The deterministic return of one (algo, seed) run at each real-step budget"""
    settings = load_hyperparams(env_id, algo, TINY.get(algo) if tiny else None)
    model, eval_env, returns = settings.build(seed=seed), settings.make_env(seed, eval_env=True), []
    for budget in budgets:
        model.learn(budget - model.num_timesteps, reset_num_timesteps=False)
        returns.append(evaluate(model, eval_env, n_eval_episodes, seed + 10_000)[0])
        print(f"{algo} seed {seed}: {returns[-1]:.1f} after {model.num_timesteps} real steps")
    for env in (model.get_env(), eval_env):
        env.close()
    return returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="InvertedPendulum-v5", help="gymnasium id")
    parser.add_argument("--timesteps", type=int, default=10_000, help="real-step budget of every run")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--algos", nargs="+", default=["mi", "trpo", "ppo"], help="algorithm names (rl-zoo3's)")
    parser.add_argument("--n-points", type=int, default=5, help="evaluations per run (evenly spaced budgets)")
    parser.add_argument("--n-eval-episodes", type=int, default=10, help="deterministic evaluation episodes per point")
    parser.add_argument("--out-dir", type=Path, default=Path("compare"), help="where the PNG goes")
    parser.add_argument("--tiny", action="store_true", help="tiny networks and updates (smoke test)")
    args = parser.parse_args()
    th.set_num_threads(1)

    budgets = sorted({round(args.timesteps * (i + 1) / args.n_points) for i in range(args.n_points)})
    fig, ax = plt.subplots(figsize=(7, 4.5))
    print(f"| algo | {' | '.join(f'{b:,}' for b in budgets)} |\n|---|{'---|' * len(budgets)}")
    for algo in args.algos:
        curves = np.array([learning_curve(algo, args.env, s, budgets, args.n_eval_episodes, args.tiny) for s in args.seeds])
        mean = curves.mean(axis=0)
        print(f"| {algo} | {' | '.join(f'{m:.1f} ± {s:.1f}' for m, s in zip(mean, curves.std(axis=0), strict=True))} |")
        (line,) = ax.plot(budgets, mean, marker="o", label=f"{algo} ({len(args.seeds)} seeds)")
        ax.fill_between(budgets, curves.min(axis=0), curves.max(axis=0), color=line.get_color(), alpha=0.2)
    ax.set(xlabel="real env steps", ylabel="deterministic evaluation return", title=args.env)
    ax.legend(title="mean over seeds, band = min-max")
    args.out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out_dir / f"{args.env}.png", dpi=120)
    print(f"wrote {args.out_dir / f'{args.env}.png'}")


if __name__ == "__main__":
    main()
