"""
A checkpoint's policies evaluated on the same real episodes (those of benchmarks/sample_efficiency.py, seed +
10,000), each twice: by its mean action (deterministic, what every table here reports) and by its exploring, sampled
actions, as the real collection draws them (with gSDE a new noise matrix at each episode's start and every
``sde_sample_freq`` steps). The policies: the agent's own at the end of the run (``final``) and those that
collected the run's last real data (``collector_1``, the newest of the policy queue: the last generation's dream
training started from it), and the collections before (``collector_2``... as far as the queue of ``n_queue`` goes)::

    python benchmarks/stochastic_policy.py --env Hopper-v5 --seed 2 --out stochastic_policy.jsonl \\
        --checkpoint benchmarks/results/screen/Hopper-v5/ckpt/sde_4000/Hopper-v5_mi_2

Why: with gSDE on Hopper-v5 (the lever screen's ``sde_4000``) the exploring collections of one run returned a mean of
1,300-1,700 while its deterministic policy evaluated at 1,048. Which way of acting hops further, and whether the last
dream training after the last collection lost ground, is what a user who deploys the policy wants to know.
"""

from typing import Any

import numpy as np
import torch as th
from reference_policy import checkpoint_arguments
from report import append_row
from stable_baselines3.common.vec_env import VecEnv

from sb3_mi import MIAgent
from sb3_mi.settings import evaluate, load_hyperparams


def episodes(
    agent: MIAgent, eval_env: VecEnv, seed: int, n_episodes: int, deterministic: bool
) -> tuple[list[float], list[int]]:
    """
    :param eval_env: An env of ``load_hyperparams(env_id, "mi").make_env(eval_env=True)`` (reseeded: the same episodes
        at every call)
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
    evaluate(agent, eval_env, n_episodes, seed + 10_000, callback=on_step, deterministic=deterministic)
    return returns, lengths


def main(argv: list[str] | None = None) -> None:
    args = checkpoint_arguments(__doc__, argv)
    th.set_num_threads(1)
    agent = MIAgent.load(f"{args.checkpoint}.zip", device="cpu")
    row: dict[str, Any] = dict(
        env=args.env, seed=args.seed, checkpoint=str(args.checkpoint), real_steps=int(agent.num_timesteps)
    )
    row.update(use_sde=agent.use_sde, sde_sample_freq=agent.sde_sample_freq, n_eval_episodes=args.n_eval_episodes)
    eval_env = load_hyperparams(args.env, "mi").make_env(args.seed, eval_env=True)
    final = {key: value.clone() for key, value in agent.policy.state_dict().items()}
    # the queue's newest entry collected the last real data, the one before it the collection before that (n_queue)
    collectors = [(f"collector_{age}", state) for age, state in enumerate(reversed(agent.policy_queue), start=1)]
    for policy, state in [("final", final), *collectors]:
        agent.policy.load_state_dict(state)
        row[policy] = {}
        for name, deterministic in (("deterministic", True), ("stochastic", False)):
            returns, lengths = episodes(agent, eval_env, args.seed, args.n_eval_episodes, deterministic)
            row[policy][name] = dict(
                mean=float(np.mean(returns)), std=float(np.std(returns)), returns=returns, lengths=lengths
            )
            print(
                f"{args.env} seed {args.seed} at {row['real_steps']} real steps, {policy} policy, {name}: "
                f"{np.mean(returns):.1f} +- {np.std(returns):.1f} over {len(returns)} episodes, lengths "
                f"{min(lengths)}-{max(lengths)} (median {np.median(lengths):.0f})"
            )
    eval_env.close()
    if args.out is not None:
        append_row(args.out, row)


if __name__ == "__main__":
    main()
