"""
Does a generation's dream training make the policy better in the real env? Read from a run's tensorboard logs, each
real collection's scores of the policy a dream training began from and of what that training made of it:

- with ``real_candidates`` (``real/candidate_<j>_return``, ``real/chosen_candidate``): candidate 0 is the start, scored
  again in each collection, the others the copies along the training; the re-score of the chosen policy in the next
  collection measures one episode's noise;
- with ``real_revert_tolerance`` (``real/generation_return``, ``real/reference_return``): the start is the reference
  kept by the collection before (its score read then, not again), the successor the policy that collected.

It prints, per run, how often a successor scored above its start and the median difference, and plots each run's
scores against real steps. The rows ``--out`` writes replot with ``--rows`` once the logs are gone::

    python benchmarks/candidate_scores.py --tb screen/tb/real_4000_cand2_last/HalfCheetah-v5/mi_seed0_0 \\
        screen/tb/real_4000_cand2_last/HalfCheetah-v5/mi_seed1_0 --out rows.jsonl --plot candidates.png
"""

import argparse
import itertools
from pathlib import Path

import numpy as np
from report import append_row, load_rows


def read_scores(run: Path) -> list[dict]:
    """
    :param run: A tensorboard run folder of an MIAgent with ``real_candidates`` or ``real_revert_tolerance``
    :return: One row per scored collection: ``real_steps``, ``start`` (the start's score), ``successors`` (the scores
        of what the training made of it, None where the collection ended first; with candidates in the order of the
        copies), ``chosen`` (the policy the collection went on with: 0 the start, j the j-th successor; with the reverts
        0 for a revert, 1 for a pass) and ``rescored`` (True with candidates: the start was scored again)
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    tags = set(events.Tags()["scalars"])

    def scalars(tag: str) -> dict[int, float]:
        return {event.step: event.value for event in events.Scalars(tag)} if tag in tags else {}

    if chosen := scalars("real/chosen_candidate"):
        candidates = [scalars(f"real/candidate_{j}_return") for j in range(sum(t.startswith("real/candidate_") for t in tags))]
        return [
            {"real_steps": step, "start": candidates[0][step], "successors": [c.get(step) for c in candidates[1:]],
             "chosen": int(chosen[step]), "rescored": True}
            for step in sorted(chosen) if step in candidates[0]
        ]  # fmt: skip
    scores, references, reverts = (scalars(f"real/{k}") for k in ("generation_return", "reference_return", "reverts"))
    if not scores:
        raise ValueError(f"{run} holds no real/chosen_candidate nor real/generation_return: not a run of either option")
    steps = sorted(scores)
    return [
        {"real_steps": step, "start": references[before], "successors": [scores[step]],
         "chosen": int(reverts.get(step, 0) == reverts.get(before, 0)), "rescored": False}
        for before, step in itertools.pairwise(steps)
    ]  # fmt: skip


def summary(rows: list[dict]) -> dict:
    """
    :return: How many collections' successors beat their start, each successor's median difference to the start and,
        where the start is scored again (candidates), the mean difference of the chosen policy's next score to the one
        that chose it and its mean absolute value (one episode's noise, and the best of several noisy scores reading high)
    """
    scored = [[s for s in r["successors"] if s is not None] for r in rows]
    out: dict = {
        "collections": len(rows),
        "beaten": sum(bool(s) and max(s) > r["start"] for s, r in zip(scored, rows, strict=True)),
    }
    for j in range(max(len(r["successors"]) for r in rows)):
        diffs = [r["successors"][j] - r["start"] for r in rows if j < len(r["successors"]) and r["successors"][j] is not None]
        out[f"successor_{j + 1}_median_minus_start"] = float(np.median(diffs)) if diffs else float("nan")
    if all(r["rescored"] for r in rows) and len(rows) > 1:
        rescores = [b["start"] - [a["start"], *a["successors"]][a["chosen"]] for a, b in itertools.pairwise(rows)]
        out["rescore_minus_score_mean"], out["rescore_abs_mean"] = float(np.mean(rescores)), float(np.mean(np.abs(rescores)))
    return out


def plot(runs: dict[str, list[dict]], path: Path) -> None:
    """One panel per run: the start's score and the successors' against real steps, the chosen ones ringed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_cols = 1 if len(runs) < 4 else 2
    n_rows = -(-len(runs) // n_cols)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(9 * n_cols, 3.2 * n_rows), squeeze=False, sharex=True)
    for ax in axes.flat[len(runs) :]:
        ax.set_visible(False)
    for ax, (name, rows) in zip(axes.flat, runs.items(), strict=False):
        steps = [r["real_steps"] for r in rows]
        ax.plot(steps, [r["start"] for r in rows], "k.-", label="the policy the training began from")
        for j in range(max(len(r["successors"]) for r in rows)):
            points = [
                (r["real_steps"], r["successors"][j])
                for r in rows
                if len(r["successors"]) > j and r["successors"][j] is not None
            ]
            ax.plot(*zip(*points, strict=True), "o", ms=4, alpha=0.7, label=f"successor {j + 1} of the training")
        chosen = [(r["real_steps"], [r["start"], *r["successors"]][r["chosen"]]) for r in rows]
        ax.plot(*zip(*chosen, strict=True), "o", ms=9, mfc="none", mec="tab:red", label="went on with")
        ax.set_title(name, fontsize=9)
        ax.set_ylabel("real return (one episode)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper left")
    for ax in axes[-1]:
        ax.set_xlabel("real steps")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--tb", type=Path, nargs="+", help="tensorboard run folders (<out-dir>/tb/<lever>/<env>/mi_seed<s>_0)")
    source.add_argument("--rows", type=Path, help="read the runs from the rows an earlier --out wrote")
    parser.add_argument("--out", type=Path, default=None, help="append one row per run (jsonl)")
    parser.add_argument("--plot", type=Path, default=None, help="write the runs' scores against real steps (png)")
    args = parser.parse_args(argv)
    if args.rows is not None and args.out is not None:
        parser.error("--out writes the rows --rows reads: give one of them")
    if args.rows is not None:
        runs = {row["run"]: row["collections"] for row in load_rows(args.rows)}
    else:
        runs = {"/".join(run.parts[-3:]): read_scores(run) for run in args.tb}
    for name, rows in runs.items():
        print(name, {k: round(v, 1) if isinstance(v, float) else v for k, v in summary(rows).items()})
        if args.out is not None:
            append_row(args.out, {"run": name, "collections": rows})
    if args.plot is not None:
        plot(runs, args.plot)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
