"""
Does the dream know when the episode ends? A checkpoint's deterministic policy runs real episodes of an env that
terminates (Hopper, Walker2d, Ant, InvertedPendulum: the body falls); from the real states every ``--every`` steps along
each episode, the same policy runs in the dream until the dream terminates (or ``--max-steps``), and the dream's steps
to the end are printed beside the real ones. A dream that ends where the real episode ends tells the policy the truth
about the fall: a policy that still falls then does so because falling pays under its discount, not because the model
hides the fall. The dream is deterministic for a single model (the Gaussian's mean), so one rollout a start suffices
(an ensemble's members are drawn with a fixed generator). Beside it, how far from the real data the real episode
and the dream from its reset go (the nearest real state, in units of the data's std): a dream that stays on the data
while the real episode leaves them smooths away what the real env does. And the model's one-step error on the real
transitions of the last ``--every`` steps before a fall, beside its error on the steps before them (and, with
``--refit-steps``, the same for a fresh model of the same network fitted to the same real data by the L2 term alone)::

    python benchmarks/falls.py --checkpoint benchmarks/results/screen/Hopper-v5/ckpt/entry/Hopper-v5_mi_0 \\
        --env Hopper-v5 --episodes 3 --plot docs/falls_Hopper-v5_entry_0.png

``--checkpoint`` is the path without suffix of an MIAgent zip and its real data (as ``benchmarks/dream_gap.py``).
The real episodes reset with seeds 200, 201, ... (not the sweeps' evaluation episodes).
"""

from pathlib import Path

import numpy as np
import torch as th
from disagreement import fitted_ensemble
from dream_gap import checkpoint_parser, dream_from, load_checkpoint, one_step_error, real_env, real_episode
from report import append_row

from sb3_mi import MIAgent


def dream_steps_to_end(agent: MIAgent, start: np.ndarray, max_steps: int) -> tuple[int | None, np.ndarray]:
    """
    :return: The policy steps from the real state ``start`` until the dream terminates (None: not in ``max_steps``),
        and the dream's states
    """
    _, states, terminated = dream_from(agent, th.as_tensor(start, dtype=th.float32)[None], max_steps, deterministic=True)
    return (len(states) if terminated else None), states


def distance_to_data(agent: MIAgent, states: np.ndarray) -> np.ndarray:
    """
    :return: For each state, the Euclidean distance to the nearest state of the agent's real data, each dimension in
        units of the data's standard deviation (how far off the data a trajectory goes)
    """
    data = agent.real_data.all_obs().double()
    mean, std = data.mean(dim=0), data.std(dim=0).clamp_min(1e-6)
    scaled = (th.as_tensor(states, dtype=th.float64) - mean) / std
    return th.cat([th.cdist(chunk, (data - mean) / std).min(dim=1).values for chunk in scaled.split(256)]).numpy()


def onset_error(errors: th.Tensor, window: int) -> dict[str, float | int]:
    """
    The model's error at the fall's onset: its one-step error on the real transitions of the last ``window`` steps of a
    terminated episode beside the steps before them. A model that is right step by step up to the fall, yet whose
    dream does not fall, loses the fall by compounding; one whose error jumps there has not learned the dynamics of the
    onset (rare in its data).

    :param errors: ``dream_gap.one_step_error`` along the episode, (steps, obs_dim), more than ``window`` steps
    :return: ``onset_error`` and ``before_error`` (mean over steps and dimensions), the dimension with the largest mean
        error over the last steps (``onset_worst_dim``) and that dimension's error there and before
    """
    onset, before = errors[-window:], errors[:-window]
    dim = int(onset.mean(dim=0).argmax())
    return dict(
        onset_error=float(onset.mean()), before_error=float(before.mean()), onset_worst_dim=dim,
        onset_worst_dim_error=float(onset[:, dim].mean()), before_worst_dim_error=float(before[:, dim].mean()),
    )  # fmt: skip


def plot_falls(row: dict, path: str, max_steps: int) -> str:
    """
    Draw, per real episode of ``row``, the model's one-step error against the steps to the real end (top), and for each
    start the dream's steps to its end against the real ones (bottom; a dream that does not end is drawn at
    ``max_steps``, crossed).

    :return: ``path``
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 7))
    for i, episode in enumerate(row["episodes"]):
        error = np.array(episode["one_step_error"])
        top.plot(np.arange(len(error)) - len(error), error, color=f"C{i}", label=f"episode {i} ({episode['length']} steps)")
        ends = [(r, d) for r, d in zip(episode["real"], episode["dream"], strict=True) if r is not None]
        bottom.scatter([r for r, d in ends if d is not None], [d for r, d in ends if d is not None], color=f"C{i}")
        bottom.scatter(
            [r for r, d in ends if d is None], [max_steps] * sum(d is None for _, d in ends), color=f"C{i}", marker="x"
        )
    top.set(
        yscale="log", xlabel="steps before the real episode's end", ylabel="one-step model error\n(state stds, mean over dims)"
    )
    top.legend()
    longest = max(episode["length"] for episode in row["episodes"])
    bottom.plot([0, longest], [0, longest], color="gray", ls="--", label="the dream ends where the real episode does")
    bottom.set(xlabel="real steps to the end, from the start", ylabel=f"dream steps to the end (x: none in {max_steps})")
    bottom.legend()
    checkpoint = Path(row["checkpoint"])
    fig.suptitle(f"{row['env']}, {checkpoint.parent.name}/{checkpoint.name}, {row['real_steps']} real steps")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> None:
    parser = checkpoint_parser(__doc__, "benchmarks/results/falls.jsonl")
    parser.add_argument("--episodes", type=int, default=3, help="deterministic real episodes")
    parser.add_argument("--every", type=int, default=25, help="steps between the dream's starts along a real episode")
    parser.add_argument("--max-steps", type=int, default=1000, help="longest dream rollout")
    parser.add_argument("--refit-steps", type=int, default=0, help="also a fresh model fitted by the L2 term alone, steps")
    parser.add_argument("--plot", default=None, help="write the one-step error and the ends of both worlds to this PNG")
    args = parser.parse_args()
    agent = load_checkpoint(args)
    agent.transition.eval()
    env = real_env(args.env)
    refit = fitted_ensemble(agent, 1, args.refit_steps) if args.refit_steps else None
    row = {"env": args.env, "checkpoint": args.checkpoint, "real_steps": agent.num_timesteps, "episodes": []}
    for episode in range(args.episodes):
        states, actions, rewards, terminated = real_episode(agent, env, 200 + episode)
        length = len(rewards)
        end = "terminated" if terminated else "truncated"
        print(f"episode {episode}: {length} real steps, return {sum(rewards):.1f}, {end}")
        starts = list(range(0, length, args.every))  # the first is the reset
        ends = [dream_steps_to_end(agent, states[t], args.max_steps) for t in starts]
        dream = [end for end, _ in ends]
        off_real, off_dream = distance_to_data(agent, states).max(), distance_to_data(agent, ends[0][1]).max()
        print(f"  farthest from the real data (in data stds), from the reset: real {off_real:.2f}, dream {off_dream:.2f}")
        real = [length - t if terminated else None for t in starts]
        for t, r, d in zip(starts, real, dream, strict=True):
            print(f"  from real step {t:4d}: real ends in {r if r is not None else '-':>4} steps, dream in {d or '-':>4}")
        episode_row = {"length": length, "return": sum(rewards), "terminated": terminated}
        episode_row.update(real_off_data=float(off_real), dream_off_data=float(off_dream))
        model_errors = one_step_error(agent.transition, states[:-1], actions, states[1:])
        episode_row["one_step_error"] = [round(float(e), 5) for e in model_errors.mean(dim=1)]
        if terminated and length > args.every:
            episode_row.update(onset_error(model_errors, args.every))
            onset, before, dim = (episode_row[k] for k in ("onset_error", "before_error", "onset_worst_dim"))
            print(f"  one-step model error (state stds, mean over dims): the last {args.every} steps {onset:.3f}, before"
                  f" {before:.3f}; the worst dimension in the last steps {dim} ({episode_row['onset_worst_dim_error']:.3f}"
                  f" against {episode_row['before_worst_dim_error']:.3f} before)")  # fmt: skip
            if refit is not None:  # is the error the model imitation's, or any fit's of this network to these data?
                refit_onset = onset_error(one_step_error(refit, states[:-1], actions, states[1:]), args.every)
                episode_row.update(
                    refit_onset_error=refit_onset["onset_error"], refit_before_error=refit_onset["before_error"]
                )
                print(f"  a fresh model fitted by the L2 term alone ({args.refit_steps} steps): the last {args.every} steps"
                      f" {refit_onset['onset_error']:.3f}, before {refit_onset['before_error']:.3f}")  # fmt: skip
        row["episodes"].append({**episode_row, "starts": starts, "real": real, "dream": dream})
    pairs = [pair for ep in row["episodes"] for pair in zip(ep["real"], ep["dream"], strict=True)]
    errors = [d - r for r, d in pairs if r is not None and d is not None]
    row["missed"] = sum(r is not None and d is None for r, d in pairs)
    print(f"starts whose real episode ends, whose dream runs {args.max_steps} steps: {row['missed']} of {len(pairs)}")
    if errors:
        row["dream_minus_real_median"], row["dream_minus_real_max"] = float(np.median(errors)), float(np.max(errors))
        print(f"dream's end minus the real one, where both end: median {np.median(errors):+.0f} steps, max {max(errors):+d}")
    append_row(args.out, row)
    if args.plot:
        print("wrote", plot_falls(row, args.plot, args.max_steps))


if __name__ == "__main__":
    main()
