"""
Can a policy learn in this model? The model of a saved MIAgent is frozen and a policy is trained in its dream alone
(no real steps, no model updates), its deterministic return on the real env measured every ``--every`` dream steps.
It separates the two ways MI can fail at a budget: a model in which no policy does well (the dream's fault), or a
model in which a policy does well but the one MI trained in the loop does not (the fault of training in the loop).

    python benchmarks/dream_policy.py --checkpoint /work/ckpt/pendulum/Pendulum-v1_mi_2 --env Pendulum-v1 \\
        --policies own fresh zoo --project on

The policies: ``own``, the agent's own policy and inner TRPO, continued; ``fresh``, a new policy with the agent's
TRPO settings (the paper's std box and entropy bonus); ``zoo``, a new sb3-contrib TRPO with the zoo-tuned entry of
this project's trpo.yml for the env (its batch of n_envs x n_steps spread over the dream's envs; its VecNormalize,
if any, over the dream); ``sac``, a new SB3 SAC with rl-zoo3's sac.yml entry for the env (its ``default``, SB3's
SAC defaults, for the v5 ids it does not list), an off-policy learner, as MBPO trains in its model (with ``--dream
dream_horizon=5`` its short branches from real states, the Q-function bootstrapping at the cut).
``--project on`` / ``off`` sets the dream's ``project_states`` (default: as saved).
``--hyperparams fresh.gamma=0.9 zoo.use_sde=False`` changes a new policy's keywords (``key=value``: every new one;
``sac.gradient_steps=4``: SAC's updates per step of the dream's envs); ``own.target_kl=0.002`` sets an attribute of the
agent's own inner TRPO (its trust region, ``n_critic_updates``, ``cg_max_steps``, ...) before it goes on (by
its prefix only).
``--dream dream_horizon=1000 dream_initial_fraction=1.0`` changes the dream itself, for every policy: MIAgent keywords
that build it (its starts and length, ``disagreement_penalty``, ``disagreement_halt``, ``clip_terminates``, ...), given
to ``MIAgent.load``. A frozen model screens what the dream asks of a policy in minutes, where a lever run takes hours::

    python benchmarks/dream_policy.py --checkpoint benchmarks/results/screen/Hopper-v5/ckpt/real_4000/Hopper-v5_mi_1 \\
        --env Hopper-v5 --policies zoo --steps 1000000 --every 200000 --dream dream_initial_fraction=1.0 dream_horizon=1000
"""

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from dream_gap import checkpoint_parser, load_checkpoint
from report import append_row, load_rows, plot_row_curves
from sample_efficiency import parse_overrides
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_mi import MIAgent
from sb3_mi.env_fns import get_env_fns
from sb3_mi.settings import evaluate, load_hyperparams
from sb3_mi.trpo import MITRPO

POLICIES = ["own", "fresh", "zoo", "sac"]
"""The policies a frozen dream can train (see the module's docstring)."""


def set_projection(agent: MIAgent, env_id: str, project: str) -> None:
    """Switch the dream's projection on or off (``project``: on, off, saved)."""
    if project == "saved":
        return
    if project == "off":
        agent.dynamics.project_fn = None
        return
    known = get_env_fns(env_id)
    project_fn = known.project_fn if known is not None else None
    if project_fn is None:
        raise ValueError(f"{env_id} registers no project_fn: --project on has nothing to switch on")
    agent.dynamics.project_fn = project_fn


def make_policy(agent: MIAgent, kind: str, env_id: str, seed: int, overrides: dict[str, Any]) -> tuple[BaseAlgorithm, VecEnv]:
    """
    :param kind: own, fresh, zoo or sac (see the module's docstring)
    :param overrides: Keywords of a new policy (fresh, zoo: TRPO's; sac: SAC's) replacing its settings; own: attributes
        of the agent's inner TRPO set before it goes on
    :return: The model to train in the agent's dream, and the env to evaluate it on (a VecNormalize for a zoo entry
        that normalises)
    """
    if kind == "own":
        for key, value in overrides.items():
            if not hasattr(agent.trpo, key):
                raise SystemExit(f"own.{key}: the agent's inner TRPO has no attribute {key!r} (see MITRPO / sb3-contrib TRPO)")
            setattr(agent.trpo, key, value)
        return agent.trpo, load_hyperparams(env_id, "mi").make_env(eval_env=True)
    dream = agent.dream_env
    if kind == "fresh":
        kwargs = {"learning_rate": agent.learning_rate, "ent_coef": agent.ent_coef, "sigma_min": agent.sigma_min}
        kwargs.update(sigma_max=agent.sigma_max, **agent.trpo_kwargs)
        model: BaseAlgorithm = MITRPO(agent.policy_class, dream, seed=seed, device="cpu", **{**kwargs, **overrides})
        return model, load_hyperparams(env_id, "mi").make_env(eval_env=True)
    settings = load_hyperparams(env_id, "trpo" if kind == "zoo" else "sac")
    train_env: VecEnv = dream
    if settings.normalize is not None:
        train_env = VecNormalize(dream, gamma=settings.kwargs.get("gamma", 0.99), **settings.normalize)
    defaults: dict[str, Any] = {"device": "cpu"}
    if kind == "zoo":  # the entry's batch, spread over the dream's envs
        defaults["n_steps"] = max(1, settings.n_envs * settings.kwargs.get("n_steps", 2048) // dream.num_envs)
    model = settings.build(seed, env=train_env, **{**defaults, **overrides})
    return model, settings.make_env(eval_env=True)


def main() -> None:
    parser = checkpoint_parser(__doc__, "benchmarks/results/dream_policy.jsonl")
    parser.add_argument("--policies", nargs="*", default=["own", "fresh", "zoo"], choices=POLICIES, help="none: only --plot")
    parser.add_argument("--project", default="saved", choices=["saved", "on", "off"], help="the dream's project_states")
    parser.add_argument("--steps", type=int, default=300_000, help="dream steps of training per policy")
    parser.add_argument("--every", type=int, default=50_000, help="dream steps between real evaluations")
    parser.add_argument("--n-eval-episodes", type=int, default=10)
    parser.add_argument("--hyperparams", nargs="+", default=[], metavar="[POLICY.]KEY=VALUE", help="a policy's keywords")
    parser.add_argument("--dream", nargs="+", default=[], metavar="KEY=VALUE", help="MIAgent keywords of the dream")
    parser.add_argument("--plot", help="PNG of the real return against dream steps of every row of --out for --checkpoint")
    args = parser.parse_args()
    overrides = parse_overrides(args.hyperparams, ["fresh", "zoo", "sac"])  # own: only by its prefix
    parsed = parse_overrides(args.dream, ["mi"])
    if set(parsed) != {"mi"}:  # a "policy." prefix belongs to --hyperparams
        raise SystemExit(f"--dream takes key=value (MIAgent keywords, for every policy), got {' '.join(args.dream)}")
    dream_kwargs = parsed["mi"]
    for kind in args.policies:
        agent = load_checkpoint(args, **dream_kwargs)  # every policy starts from the checkpoint (own: its policy as saved)
        set_projection(agent, args.env, args.project)
        agent.dream_env.seed(args.seed)  # the start states' draws follow --seed (a new model reseeds them alike)
        agent.reset_dream()
        model, eval_env = make_policy(agent, kind, args.env, args.seed, overrides.get(kind, {}))
        if kind != "own":  # a new model starts from new dream episodes (reset_dream started the agent's own)
            start_obs = agent.dream_env.reset()
            train_env = model.get_env()
            model._last_obs = train_env.normalize_obs(start_obs) if isinstance(train_env, VecNormalize) else start_obs  # type: ignore[assignment]
            model._last_episode_starts = np.ones(agent.dream_env.num_envs, dtype=bool)
        row = {"env": args.env, "checkpoint": args.checkpoint, "real_steps": agent.num_timesteps, "policy": kind}
        row.update(
            project_states=agent.dynamics.project_fn is not None, seed=args.seed, hyperparams=overrides.get(kind, {}), curve=[]
        )
        if dream_kwargs:
            row["dream"] = dream_kwargs
        start, done, eval_seed = time.time(), 0, 10_000 + args.seed
        if kind == "own":
            row["curve"].append({"dream_steps": 0, "real": evaluate(model, eval_env, args.n_eval_episodes, eval_seed)[0]})
        while done < args.steps:
            agent.dream_env.episode_returns.clear()
            model.learn(args.every, reset_num_timesteps=False)
            done += args.every
            dream_returns = list(agent.dream_env.episode_returns)
            real, _ = evaluate(model, eval_env, args.n_eval_episodes, eval_seed)
            point = {"dream_steps": done, "real": real, "dream": float(np.mean(dream_returns)) if dream_returns else None}
            row["curve"].append({**point, "seconds": round(time.time() - start, 1)})
            print(f"{kind:5s} {done:8d} dream steps: real {real:9.2f}  dream (training episodes) {point['dream']}", flush=True)
        append_row(args.out, row)
    if args.plot:
        plot([r for r in load_rows(args.out) if r["checkpoint"] == args.checkpoint], args.plot)


def plot(rows: list[dict[str, Any]], path: str) -> None:
    """Draw each row's curve (real return against dream steps), labelled by its policy, keywords and dream."""
    if not rows:
        raise SystemExit("no rows of this checkpoint to plot: run some --policies first (or check --out)")
    labels = [
        " ".join([row["policy"], *(f"{k}={v}" for k, v in {**row.get("hyperparams", {}), **row.get("dream", {})}.items())])
        for row in rows
    ]
    first, name = rows[0], Path(rows[0]["checkpoint"]).name
    title = f"{first['env']}: policies in the frozen dream of {name} ({first['real_steps']:,} real steps)"
    plot_row_curves(rows, path, "dream_steps", labels, "dream steps in the frozen model", title)


if __name__ == "__main__":
    gym.logger.min_level = 40  # evaluate_policy's Monitor warning is not news here
    main()
