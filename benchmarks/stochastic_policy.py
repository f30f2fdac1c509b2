"""
A checkpoint's policy evaluated twice on the same real episodes (those of benchmarks/sample_efficiency.py, seed +
10,000): its mean action (deterministic, what every table here reports) and its exploring, sampled actions, as the
real collection draws them (with gSDE a new noise matrix at each episode's start and every ``sde_sample_freq``
steps)::

    python benchmarks/stochastic_policy.py --env Hopper-v5 --seed 2 --out stochastic_policy.jsonl \\
        --checkpoint benchmarks/results/screen/Hopper-v5/ckpt/sde_4000/Hopper-v5_mi_2

Why: with gSDE on Hopper-v5 (the lever screen's ``sde_4000``) the exploring collections of one run returned a mean of
1,300-1,700 while its deterministic policy evaluated at 1,048. Which of the two hops further is what a user who
deploys the policy wants to know, and whether the benchmarks' deterministic measure understates it.
"""

from typing import Any

import numpy as np
import torch as th
from reference_policy import checkpoint_arguments
from report import append_row

from sb3_mi import MIAgent
from sb3_mi.settings import evaluate, load_hyperparams


def episodes(agent: MIAgent, env_id: str, seed: int, n_episodes: int, deterministic: bool) -> tuple[list[float], list[int]]:
    """
    :return: The returns and lengths of ``n_episodes`` real episodes of the agent's policy (its exploring actions drawn
        from torch's generator seeded by ``seed``, gSDE's matrices sampled as :func:`sb3_mi.real.collect_real` does)
    """
    returns: list[float] = []
    lengths: list[int] = []

    def on_step(local: dict[str, Any], _: dict[str, Any]) -> None:
        if local["done"]:
            returns.append(float(local["current_rewards"][local["i"]]))
            lengths.append(int(local["current_lengths"][local["i"]]))
        new_episode = local["done"] or (
            agent.sde_sample_freq > 0 and local["current_lengths"][local["i"]] % agent.sde_sample_freq == 0
        )
        if agent.use_sde and new_episode:
            agent.policy.reset_noise(1)

    th.manual_seed(seed)
    if agent.use_sde:
        agent.policy.reset_noise(1)
    eval_env = load_hyperparams(env_id, "mi").make_env(seed, eval_env=True)
    evaluate(agent, eval_env, n_episodes, seed + 10_000, callback=on_step, deterministic=deterministic)
    eval_env.close()
    return returns, lengths


def main(argv: list[str] | None = None) -> None:
    args = checkpoint_arguments(__doc__, argv)
    th.set_num_threads(1)
    agent = MIAgent.load(f"{args.checkpoint}.zip", device="cpu")
    row: dict[str, Any] = dict(
        env=args.env, seed=args.seed, checkpoint=str(args.checkpoint), real_steps=int(agent.num_timesteps)
    )
    row.update(use_sde=agent.use_sde, sde_sample_freq=agent.sde_sample_freq, n_eval_episodes=args.n_eval_episodes)
    for name, deterministic in (("deterministic", True), ("stochastic", False)):
        returns, lengths = episodes(agent, args.env, args.seed, args.n_eval_episodes, deterministic)
        row[name] = dict(mean=float(np.mean(returns)), std=float(np.std(returns)), returns=returns, lengths=lengths)
        print(
            f"{args.env} seed {args.seed} at {row['real_steps']} real steps, {name}: {np.mean(returns):.1f} +- "
            f"{np.std(returns):.1f} over {len(returns)} episodes, lengths {min(lengths)}-{max(lengths)} (median "
            f"{np.median(lengths):.0f})"
        )
    if args.out is not None:
        append_row(args.out, row)


if __name__ == "__main__":
    main()
