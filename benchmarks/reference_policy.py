"""
The policies a run keeps aside against the agent's own policy at the end of a run, all deterministic, on the evaluation
episodes of benchmarks/sample_efficiency.py (seed + 10,000): the reference of ``MIAgent(real_revert_tolerance=...)``
(the last policy whose real collection was not scored lower; the agent's policy is trained in the dream from it), and
with ``real_champion_at`` the champion and the new line's policy kept aside while ``learn`` returned the champion::

    python benchmarks/reference_policy.py --env HalfCheetah-v5 --seed 0 --out reference_policy.jsonl \\
        --checkpoint benchmarks/results/screen/HalfCheetah-v5/ckpt/real_4000_revert/HalfCheetah-v5_mi_0

Does the loop end on a policy the real env would keep? The reference's score (``real/reference_return``) is the return
of its collection's exploring episodes (with ``real_score_episodes``, of its mean-action ones), a candidate's and the
champion's (``real/champion_return``) one mean-action episode, or ``real_candidate_episodes`` of them; this measures
each as the benchmarks measure every policy.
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


def kept_policies(agent: MIAgent) -> dict[str, dict[str, th.Tensor]]:
    """:return: The policies ``agent`` keeps aside, by name: ``reference``, ``champion``, ``line`` (those it holds)"""
    kept = {"reference": agent.real_reference, "champion": agent.real_champion, "line": agent.real_line}
    return {name: state for name, state in kept.items() if state is not None}


def main(argv: list[str] | None = None) -> None:
    args = checkpoint_arguments(__doc__, argv)
    th.set_num_threads(1)
    agent = MIAgent.load(f"{args.checkpoint}.zip", device="cpu")
    kept = kept_policies(agent)
    if not kept:
        raise SystemExit(
            f"{args.checkpoint}.zip keeps no policy aside: it was trained with neither real_revert_tolerance (a reference) "
            "nor real_champion_at (a champion, crowned once that many real steps are collected)"
        )
    eval_env = load_hyperparams(args.env, "mi").make_env(args.seed, eval_env=True)
    final = evaluate(agent, eval_env, args.n_eval_episodes, args.seed + 10_000)
    row = dict(
        env=args.env, seed=args.seed, checkpoint=str(args.checkpoint), real_steps=int(agent.num_timesteps),
        final_mean=final[0], final_std=final[1], n_eval_episodes=args.n_eval_episodes,
    )  # fmt: skip
    said = [f"the agent's policy {final[0]:.1f} +- {final[1]:.1f}"]
    for name, state in kept.items():
        agent.policy.load_state_dict(state)
        mean, std = evaluate(agent, eval_env, args.n_eval_episodes, args.seed + 10_000)
        row.update({f"{name}_mean": mean, f"{name}_std": std})
        said.append(f"its {name} {mean:.1f} +- {std:.1f}")
        if name == "reference":
            row.update(reference_score=agent.real_reference_return, reverts=agent.n_real_reverts)
            how = "by its mean action" if agent.real_score_episodes > 0 else "exploring"
            said[-1] += f" (scored {agent.real_reference_return:.1f} {how}; {agent.n_real_reverts} reverts)"
        elif name == "champion":
            row.update(champion_chosen=agent.n_champion_chosen)
            said[-1] += f" (chosen by {agent.n_champion_chosen} checks)"
    eval_env.close()
    print(f"{args.env} seed {args.seed} at {row['real_steps']} real steps: {', '.join(said)}")
    if args.out is not None:
        append_row(args.out, row)


if __name__ == "__main__":
    main()
