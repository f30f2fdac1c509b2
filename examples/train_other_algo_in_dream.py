"""
Reuse MI's learned model: train MI briefly on Pendulum-v1, then train another SB3 algorithm (PPO, or SAC with
``--algo sac``) entirely inside ``agent.make_dream_env()``, and evaluate that policy in the REAL env.

The dream env is a plain gymnasium env over the learned transition model (start states drawn from the real data, the
true Pendulum reward recomputed from (s, a, s')), so any SB3 algorithm trains in it without a single real step.
PPO/SAC use their tuned settings for the real env (this project's ppo.yml, rl-zoo3's sac.yml).

    python examples/train_other_algo_in_dream.py --timesteps 5000 --dream-timesteps 50000
    python examples/train_other_algo_in_dream.py --algo sac --dream-timesteps 20000
"""

import argparse
import time

import torch as th

from sb3_mi import MIAgent
from sb3_mi.settings import TINY, evaluate, load_hyperparams


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum-v1", help="gymnasium id")
    parser.add_argument("--timesteps", type=int, default=5000, help="real env steps of MI")
    parser.add_argument("--algo", choices=["ppo", "sac"], default="ppo", help="algorithm trained in the dream")
    parser.add_argument("--dream-timesteps", type=int, default=50_000, help="dream steps of the other algorithm")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-eval-episodes", type=int, default=10, help="deterministic evaluation episodes")
    parser.add_argument("--tiny", action="store_true", help="tiny networks and updates (smoke test)")
    args = parser.parse_args()
    th.set_num_threads(1)

    # 1. Model Imitation on the real env: a model and a TRPO policy
    mi_config = load_hyperparams(args.env, "mi", TINY["mi"] if args.tiny else None)
    agent = MIAgent(env=mi_config.make_env(args.seed), seed=args.seed, **mi_config.kwargs)
    agent.learn(total_timesteps=args.timesteps, progress_bar=True)
    mi_eval_env = mi_config.make_env(args.seed, eval_env=True)
    mi_return = evaluate(agent, mi_eval_env, args.n_eval_episodes, seed=args.seed + 10_000)

    # 2. Another algorithm, trained only in the learned model (its tuned settings; n_envs dream envs share the model)
    config = load_hyperparams(args.env, args.algo, TINY[args.algo] if args.tiny else None)
    dream_env = config.make_env(args.seed, env_fn=agent.make_dream_env)
    model = config.build(seed=args.seed, env=dream_env)
    start = time.perf_counter()
    model.learn(total_timesteps=args.dream_timesteps, progress_bar=True)
    wall = time.perf_counter() - start
    dream_returns = [info["r"] for info in model.ep_info_buffer]

    # 3. Both policies in the real env
    eval_env = config.make_env(args.seed, eval_env=True)
    other_return = evaluate(model, eval_env, args.n_eval_episodes, seed=args.seed + 10_000)
    for env in (agent.get_env(), mi_eval_env, dream_env, eval_env):
        env.close()
    print(f"MI ({agent.num_timesteps} real steps), real-env return: {mi_return[0]:.1f} ± {mi_return[1]:.1f}")
    if dream_returns:
        print(f"{args.algo.upper()} in the dream: mean episode return {sum(dream_returns) / len(dream_returns):.1f} (dream)")
    print(f"{args.algo.upper()} trained in MI's dream ({model.num_timesteps} dream steps, 0 real, {wall:.1f} s), "
          f"real-env return: {other_return[0]:.1f} ± {other_return[1]:.1f} over {args.n_eval_episodes} episodes")  # fmt: skip


if __name__ == "__main__":
    main()
