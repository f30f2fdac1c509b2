"""
What one dream training does to a policy in the real env. The loop of a saved MIAgent runs one more generation's
training from its checkpoint (the model updates, then the TRPO iterations in the dream, as Algorithm 1 does after a
real collection; no new real data), a copy of the policy is kept every ``--every`` TRPO iterations, and each copy,
the policy the training began from first, is evaluated by ``--n-eval-episodes`` deterministic real episodes.
``real_candidates`` chooses among such copies by one episode each; this measures the whole curve, with more episodes::

    python benchmarks/dream_training.py --env Hopper-v5 \\
        --checkpoint benchmarks/results/screen/Hopper-v5/ckpt/sde_4000_cand2_last/Hopper-v5_mi_3 \\
        --every 10 --train-seeds 1 2 --set n_transition=0 n_l2_steps=0 --trpo target_kl=0.002

``--set key=value``: MIAgent keywords replacing the saved ones at the load, before the dream is built
(``n_transition=0 n_l2_steps=0``: the model stays as saved, the training is TRPO's alone; ``n_epochs``, ``n_policy``,
``dream_horizon=1000 dream_initial_fraction=1.0``: SLBO's starts; ``gamma=0.999``: the dream's TRPO's discount,
...). ``--trpo key=value``: attributes of the agent's
inner TRPO (``target_kl``, ``n_critic_updates``, ...). ``--no-epoch-resets``: the dream is reset only at the training's
start, not at each epoch's. ``--dream-starts k``: each copy is also scored in the dream as the training left it, by
the mean return of one deterministic episode from each of k real initial states (a real evaluation's length, or until
the dream terminates): where the dream ranks the copies as the real env does, the model is not what misleads.
``--train-seeds``: each a training of its own, the agent's random generators (torch,
numpy, the dream's start states) seeded with it after the load (the checkpoint's own draws: ``--train-seeds none``).
The training starts from the saved policy and data: a checkpoint that ``real_revert_last`` ended on a check (its
training not yet run) gets the training the run would have run next; any other gets a second training on its last data.
"""

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from dream_gap import checkpoint_parser, dream_from, load_checkpoint
from report import append_row, load_rows, plot_row_curves
from sample_efficiency import parse_overrides
from stable_baselines3.common.callbacks import BaseCallback

from sb3_mi import MIAgent
from sb3_mi.candidates import candidate_marks
from sb3_mi.policies import policy_state
from sb3_mi.settings import evaluate, load_hyperparams


class CopiesAtCollection(BaseCallback):
    """Takes the copies the training kept (``real_candidate_states``) as the next real collection starts, and stops it."""

    def __init__(self) -> None:
        super().__init__()
        self.states: list[dict] = []

    def _on_rollout_start(self) -> None:
        self.states = [dict(state) for state in self.model.real_candidate_states]

    def _on_step(self) -> bool:
        return False  # the training is done: no real steps are needed


def set_attributes(target: Any, items: dict[str, Any], what: str) -> None:
    """Set each of ``items`` on ``target``; a name it does not have is an error (a typo would change nothing)."""
    for key, value in items.items():
        if not hasattr(target, key):
            raise SystemExit(f"{what} has no attribute {key!r}")
        setattr(target, key, value)


def train_once(agent: MIAgent, every: int, train_seed: int | None, epoch_resets: bool) -> tuple[list[int], list[dict], float]:
    """
    :return: The TRPO iterations of the copies (0: the policy the training began from), their states, and the
        training's seconds
    """
    n_iterations = agent.n_epochs * agent.n_policy
    n_copies = max(1, n_iterations // every)
    agent._init_real_candidates(n_copies, False, "even", 1)
    agent.real_candidate_states = [policy_state(agent.policy)]  # the start, as after a real collection
    agent.real_check_pending = True  # the next learn call trains first (no new real collection before it)
    if train_seed is not None:
        agent.set_random_seed(train_seed)
        agent.dream_env.seed(train_seed)  # its next reset draws the start states from this seed
    if not epoch_resets:  # only the generation's first reset of the dream
        reset = agent.reset_dream
        agent.reset_dream = lambda new_generation=False: reset(new_generation) if new_generation else None  # type: ignore[method-assign]
    copies, start = CopiesAtCollection(), time.time()
    agent.learn(agent.n_real_steps, callback=copies, reset_num_timesteps=False)
    return [0, *candidate_marks(n_iterations, n_copies)], copies.states, time.time() - start


def dream_starts(agent: MIAgent, n_starts: int, seed: int) -> th.Tensor:
    """:return: ``n_starts`` of the real episodes' first states, drawn with ``seed`` (n_starts, obs_dim)"""
    states = agent.real_data.initial_obs()
    return states[np.random.default_rng(seed).integers(len(states), size=n_starts)]


def dream_return(agent: MIAgent, starts: th.Tensor, eval_env: Any) -> float:
    """:return: The policy's mean return in the dream as the training left it: one deterministic episode from each start,
    as long as an evaluation's (the env's time limit) or until the dream's termination"""
    horizon = eval_env.get_attr("spec")[0].max_episode_steps
    agent.transition.eval()
    return float(np.mean([sum(dream_from(agent, starts[i : i + 1], horizon, True)[0]) for i in range(len(starts))]))


def main() -> None:
    parser = checkpoint_parser(__doc__, "benchmarks/results/dream_training.jsonl")
    parser.add_argument("--every", type=int, default=10, help="TRPO iterations between two copies")
    parser.add_argument("--n-eval-episodes", type=int, default=5)
    parser.add_argument(
        "--train-seeds", nargs="*", default=["none"], help="one training each (none: the saved draws; no seed: only --plot)"
    )
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help="MIAgent attributes")
    parser.add_argument("--trpo", nargs="+", default=[], metavar="KEY=VALUE", help="attributes of the inner TRPO")
    parser.add_argument(
        "--dream-starts", type=int, default=0, help="also score each copy in the dream: episodes from real initial states"
    )
    parser.add_argument("--no-epoch-resets", action="store_true", help="reset the dream at the training's start only")
    parser.add_argument("--plot", help="PNG of the real return against TRPO iterations of every row of --out for --checkpoint")
    args = parser.parse_args()
    agent_items, trpo_items = parse_overrides(args.set, ["mi"])["mi"], parse_overrides(args.trpo, ["trpo"])["trpo"]
    eval_env = load_hyperparams(args.env, "mi").make_env(eval_env=True)
    for seed in args.train_seeds:
        train_seed = None if seed == "none" else int(seed)
        agent = load_checkpoint(args, **agent_items)  # before the dream is built: dream_horizon and the like take effect
        agent.tensorboard_log, agent.verbose = None, 0  # the run's logs stay the run's
        set_attributes(agent.trpo, trpo_items, "the inner TRPO")
        real_steps = agent.num_timesteps  # the stopped collection takes one step of each real env
        marks, states, seconds = train_once(agent, args.every, train_seed, not args.no_epoch_resets)
        curve, starts = [], dream_starts(agent, args.dream_starts, args.seed)
        for iteration, state in zip(marks, states, strict=True):
            agent._load_policy(state)
            mean, std = evaluate(agent.trpo, eval_env, args.n_eval_episodes, 10_000 + args.seed)
            point = {"iterations": iteration, "real": mean, "real_std": std}
            if len(starts):
                point["dream"] = dream_return(agent, starts, eval_env)
            curve.append(point)
            dream = f", dream {point['dream']:9.2f}" if "dream" in point else ""
            print(f"train seed {seed}: {iteration:4d} TRPO iterations, real {mean:9.2f} ± {std:7.2f}{dream}", flush=True)
        row = {"env": args.env, "checkpoint": args.checkpoint, "real_steps": real_steps, "train_seed": train_seed}
        row.update(set=agent_items, trpo=trpo_items, epoch_resets=not args.no_epoch_resets, train_s=round(seconds, 1))
        append_row(args.out, {**row, "n_eval_episodes": args.n_eval_episodes, "curve": curve})
    if args.plot:
        plot([r for r in load_rows(args.out) if r["checkpoint"] == args.checkpoint], args.plot)


def plot(rows: list[dict[str, Any]], path: str) -> None:
    """Draw each row's curve (real return against TRPO iterations), labelled by its settings and training seed."""
    if not rows:
        raise SystemExit("no rows of this checkpoint to plot (check --out)")
    labels = []
    for row in rows:
        extras = [f"{k}={v}" for k, v in {**row["set"], **row["trpo"]}.items()] + (
            [] if row["epoch_resets"] else ["no resets"]
        )
        labels.append(" ".join([*(extras or ["the loop as saved"]), f"(seed {row['train_seed']})"]))
    first = rows[0]
    title = f"{first['env']}: one dream training from {Path(first['checkpoint']).name} ({first['real_steps']:,} real steps)"
    plot_row_curves(rows, path, "iterations", labels, "TRPO iterations of the dream training", title)


if __name__ == "__main__":
    gym.logger.min_level = 40  # evaluate_policy's Monitor warning is not news here
    main()
