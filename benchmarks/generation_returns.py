"""
The real return of every generation's policy, read from the real data of checkpoints: the policy that collected
generation i is the one MI trained on generations up to i - 1, so these returns are a learning curve at the grain of a
generation (the exploring policy, a few episodes each), where the evaluations of benchmarks/sample_efficiency.py are
a handful of points. With ``--first-episodes k`` each generation's mean is over its first k whole episodes alone: in a
run of one env with ``real_score_episodes=k``, the mean-action episodes the reverts score the policy by. A seed
that falls back and recovers between two budgets shows here::

    python benchmarks/generation_returns.py --env Pendulum-v1 \\
        --checkpoints benchmarks/results/ckpt/Pendulum-v1_mi_0 benchmarks/results/ckpt/Pendulum-v1_mi_1 --plot curves.png

``--checkpoints`` are paths without suffix of the ``.real.pkl`` files benchmarks/sample_efficiency.py writes beside
its checkpoints; with ``--rows`` they are read from the rows an earlier ``--out`` wrote (the checkpoints need not be on
disk any more). An episode counts for the generation it began in if it ended there, by a termination or at the
env's time limit; episodes cut by the end of a generation are left out (a change of acting policy mid-episode, as
``real_candidates`` makes on several envs, does not cut one).
"""

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from report import append_row, load_rows
from stable_baselines3.common.save_util import load_from_pkl

from sb3_mi.data import RealTransitions


def generation_returns(data: RealTransitions, max_episode_steps: int | None) -> list[list[float]]:
    """
    :param data: An MIAgent's real transitions
    :param max_episode_steps: The env's time limit (None: only terminated episodes are complete)
    :return: For each stored generation, the returns of the episodes that began and ended in it
    """
    out = []
    for chunk in data.generations:
        if chunk.episode_starts is None:
            raise ValueError("these real transitions do not mark episode starts (saved by sb3-mi before 0.2.0)")
        starts, ends = chunk.episode_starts.numpy().astype(bool), (chunk.steps_to_end == 1).numpy()
        # real_candidates on several envs: a stretch also ends mid-episode, where the acting policy changed; the episode
        # goes on there (the next step is no episode start and begins where this one ended: the same env)
        goes_on = ~starts[1:] & (chunk.next_obs[:-1] == chunk.obs[1:]).all(dim=-1).numpy()
        ends[:-1] &= ~goes_on
        rewards, terminated = chunk.rewards.double().numpy(), chunk.terminated.numpy()
        returns, begin = [], None
        for t in range(len(chunk)):
            begin = t if starts[t] else begin
            if ends[t]:
                if begin is not None and (terminated[t] or t + 1 - begin == max_episode_steps):
                    returns.append(float(rewards[begin : t + 1].sum()))
                begin = None
        out.append(returns)
    return out


def plot(curves: dict[str, tuple[list[int], list[float]]], env_id: str, path: Path, how: str = "its whole episodes") -> None:
    """Write one line per checkpoint, the mean real return of each generation (``how``) against the real steps at its end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, (steps, means) in curves.items():
        ax.plot(steps, means, marker=".", lw=1, label=name)
    ax.set_xlabel("real env steps at the end of the generation")
    ax.set_ylabel("mean return of the generation's episodes")
    ax.set_title(f"{env_id}: the real return of each generation's policy ({how})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True, help="gymnasium id of the runs (its time limit ends an episode)")
    parser.add_argument("--checkpoints", nargs="+", type=Path, required=True, help="paths of .real.pkl, without suffix")
    parser.add_argument("--out", type=Path, default=None, help="JSON-lines file to append a row per checkpoint to")
    parser.add_argument("--plot", type=Path, default=None, help="PNG of the curves")
    parser.add_argument("--rows", type=Path, default=None, help="JSON-lines file of --out rows to read the checkpoints from")
    parser.add_argument(
        "--first-episodes", type=int, default=None, help="mean of each generation's first k whole episodes (None: all)"
    )
    args = parser.parse_args(argv)
    if args.first_episodes is not None and args.first_episodes < 1:
        parser.error(f"--first-episodes must be at least 1, got {args.first_episodes}")
    if args.rows is not None and args.out is not None:
        parser.error("--out stores the returns read from checkpoints; with --rows they are already stored: drop --out")
    max_steps = gym.spec(args.env).max_episode_steps
    stored = {(row["env"], row["checkpoint"]): row for row in load_rows(args.rows)} if args.rows is not None else {}
    curves = {}
    for ckpt in args.checkpoints:
        if args.rows is not None:  # the last row of each checkpoint
            if (args.env, str(ckpt)) not in stored:
                raise SystemExit(f"{args.rows} holds no row of {args.env} for the checkpoint {ckpt}")
            row = stored[args.env, str(ckpt)]
            steps, returns = row["real_steps"], row["returns"]
        else:
            data = load_from_pkl(ckpt.with_suffix(".real.pkl"))
            returns = generation_returns(data, max_steps)
            steps = np.cumsum([len(chunk) for chunk in data.generations]).tolist()
        kept = [(s, float(np.mean(r[: args.first_episodes]))) for s, r in zip(steps, returns, strict=True) if r]
        name = f"{ckpt.parent.name}/{ckpt.name}"  # the folder tells the variants of one run name apart
        curves[name] = ([s for s, _ in kept], [m for _, m in kept])
        print(f"{name}: " + " ".join(f"{m:.0f}" for _, m in kept))
        if args.out is not None:
            append_row(args.out, {"env": args.env, "checkpoint": str(ckpt), "real_steps": steps, "returns": returns})
    if args.plot is not None:
        k = args.first_episodes
        how = "its whole episodes" if k is None else "its first whole episode" if k == 1 else f"its first {k} whole episodes"
        plot(curves, args.env, args.plot, how)


if __name__ == "__main__":
    main()
