"""
MI vs TRPO vs PPO on one env for one real-step budget, over several seeds, then a learning-curve PNG.

Every algorithm uses its tuned settings (sb3_mi/zoo_hyperparams: mi.yml, trpo.yml, ppo.yml) and is evaluated
deterministically at evenly spaced real-step budgets up to ``--timesteps``; the curve shows the mean over seeds with
the min-max band, real env steps on the x axis. This is ``benchmarks/sample_efficiency.py`` on a small grid: the
results are JSON lines in ``--out-dir`` and an interrupted comparison resumes where it stopped.

    python examples/compare_with_trpo.py --env InvertedPendulum-v5 --timesteps 10000 --seeds 0 1 2
"""

import argparse
import sys
from pathlib import Path

import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from report import load_rows, plot_curves, summary_table
from sample_efficiency import TINY, run_seed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="InvertedPendulum-v5", help="gymnasium id")
    parser.add_argument("--timesteps", type=int, default=10_000, help="real-step budget of every run")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--algos", nargs="+", default=["mi", "trpo", "ppo"], help="zoo algorithm names")
    parser.add_argument("--n-points", type=int, default=5, help="evaluations per run (evenly spaced budgets)")
    parser.add_argument("--n-eval-episodes", type=int, default=10, help="deterministic evaluation episodes per point")
    parser.add_argument("--out-dir", type=Path, default=Path("compare"), help="results, checkpoints and the PNG")
    parser.add_argument("--log-x", action="store_true", help="logarithmic x axis")
    parser.add_argument("--tiny", action="store_true", help="tiny networks and updates (smoke test)")
    args = parser.parse_args()
    th.set_num_threads(1)

    budgets = sorted({round(args.timesteps * (i + 1) / args.n_points) for i in range(args.n_points)})
    out = args.out_dir / f"{args.env}.jsonl"
    for algo in args.algos:
        for seed in args.seeds:
            run_seed(args.env, algo, seed, budgets, out, args.n_eval_episodes, TINY.get(algo) if args.tiny else None)

    rows = [row for row in load_rows(out) if row["env"] == args.env and row["budget"] in budgets]
    print(summary_table(rows))
    title = f"{args.env}: {', '.join(args.algos)} ({len(args.seeds)} seeds)"
    print(f"wrote {plot_curves(rows, args.out_dir / f'{args.env}.png', title, log_x=args.log_x)}")


if __name__ == "__main__":
    main()
