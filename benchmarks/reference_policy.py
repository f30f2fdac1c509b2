"""
The policy that ``MIAgent(real_revert_tolerance=...)`` keeps as its reference (the last one whose real collection was
not scored lower) against the agent's own policy at the end of a run (trained in the dream from that reference), both
deterministic, on the evaluation episodes of benchmarks/sample_efficiency.py (seed + 10,000)::

    python benchmarks/reference_policy.py --env HalfCheetah-v5 --seed 0 --out reference_policy.jsonl \\
        --checkpoint benchmarks/results/screen/HalfCheetah-v5/ckpt/real_4000_revert/HalfCheetah-v5_mi_0

Does the loop end on a policy the real env would keep? The reference's score (``real/reference_return``) is the return
of its collection's exploring episodes (with ``real_score_episodes``, of its mean-action ones); this measures it as the
benchmarks measure every policy.
"""

import argparse
from pathlib import Path

import torch as th
from report import append_row

from sb3_mi import MIAgent
from sb3_mi.settings import evaluate, load_hyperparams


def checkpoint_arguments(doc: str | None, argv: list[str] | None = None) -> argparse.Namespace:
    """:return: The command line of a script that evaluates one checkpoint's policy two ways (``doc``: its help)"""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True, help="path of the checkpoint's .zip, without suffix")
    parser.add_argument("--env", required=True, help="gymnasium id of the run")
    parser.add_argument("--seed", type=int, default=0, help="the run's seed (the evaluation episodes use seed + 10,000)")
    parser.add_argument("--n-eval-episodes", type=int, default=10, help="episodes per policy")
    parser.add_argument("--out", type=Path, default=None, help="JSON-lines file to append the row to")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = checkpoint_arguments(__doc__, argv)
    th.set_num_threads(1)
    agent = MIAgent.load(f"{args.checkpoint}.zip", device="cpu")
    if agent.real_reference is None:
        raise SystemExit(f"{args.checkpoint}.zip holds no reference policy: it was not trained with real_revert_tolerance")
    eval_env = load_hyperparams(args.env, "mi").make_env(args.seed, eval_env=True)
    final = evaluate(agent, eval_env, args.n_eval_episodes, args.seed + 10_000)
    agent.policy.load_state_dict(agent.real_reference)
    reference = evaluate(agent, eval_env, args.n_eval_episodes, args.seed + 10_000)
    eval_env.close()
    row = dict(
        env=args.env, seed=args.seed, checkpoint=str(args.checkpoint), real_steps=int(agent.num_timesteps),
        final_mean=final[0], final_std=final[1], reference_mean=reference[0], reference_std=reference[1],
        reference_score=agent.real_reference_return, reverts=agent.n_real_reverts, n_eval_episodes=args.n_eval_episodes,
    )  # fmt: skip
    how = "by its mean action" if agent.real_score_episodes > 0 else "exploring"
    print(
        f"{args.env} seed {args.seed} at {row['real_steps']} real steps: the agent's policy {final[0]:.1f} +- {final[1]:.1f}, "
        f"its reference {reference[0]:.1f} +- {reference[1]:.1f} (scored {agent.real_reference_return:.1f} {how}; "
        f"{agent.n_real_reverts} reverts)"
    )
    if args.out is not None:
        append_row(args.out, row)


if __name__ == "__main__":
    main()
