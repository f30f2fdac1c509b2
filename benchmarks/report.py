"""
The benchmarks' JSON-lines files: appending a row, and tables and learning curves from the rows written by
``benchmarks/sample_efficiency.py``.

Each row is one evaluation of one run: ``env``, ``algo``, ``seed``, ``budget`` (the requested real-step budget),
``real_steps`` (the real env steps actually taken), ``mean_return``, ``std_return``, ... Results are aggregated over
seeds: the mean over seeds of each seed's evaluated mean return, its std over seeds (population, ddof 0), and the min-max band.
Two MI settings in two files stay two lines with ``--names`` (one per file), the first the one the others are tested
against::

    python benchmarks/report.py --env Hopper-v5 g999.jsonl entry.jsonl zoo.jsonl --names "gamma 0.999" entry - --plot c.png
"""

import json
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

Row = dict[str, Any]


def append_row(path: str | Path, row: Row) -> None:
    """Append ``row`` as one JSON line to ``path`` (its folder is created if needed)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as file:
        file.write(json.dumps(row) + "\n")


def load_rows(path: str | Path) -> list[Row]:
    """
    :param path: A JSON-lines file (missing file: no rows)
    :return: Its rows, in file order (blank lines are skipped, a truncated last line is reported and skipped)
    """
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i != len(lines) - 1:
                raise
            print(f"{path}: ignoring a truncated last line (an interrupted write)")
    return rows


def aggregate(rows: list[Row]) -> dict[tuple[str, str], dict[int, dict[str, Any]]]:
    """
    :param rows: Rows of ``load_rows``
    :return: ``{(env, algo): {budget: stats}}`` with stats ``returns`` (one per seed, by seed), ``seeds``, ``mean``,
        ``std``, ``min``, ``max`` over seeds and ``real_steps`` (mean over seeds)
    """
    groups: dict[tuple[str, str], dict[int, dict[int, Row]]] = defaultdict(lambda: defaultdict(dict))
    for row in rows:
        # A repeated (env, algo, seed, budget) keeps its last row
        groups[(row["env"], row["algo"])][int(row["budget"])][int(row["seed"])] = row
    result: dict[tuple[str, str], dict[int, dict[str, Any]]] = {}
    for key, by_budget in groups.items():
        result[key] = {}
        for budget in sorted(by_budget):
            by_seed = by_budget[budget]
            seeds = sorted(by_seed)
            returns = np.array([by_seed[s]["mean_return"] for s in seeds], dtype=float)
            result[key][budget] = dict(
                seeds=seeds,
                returns=returns,
                mean=float(returns.mean()),
                std=float(returns.std()),
                min=float(returns.min()),
                max=float(returns.max()),
                real_steps=float(np.mean([by_seed[s]["real_steps"] for s in seeds])),
                wall_time_s=float(np.mean([by_seed[s].get("wall_time_s", np.nan) for s in seeds])),
            )
    return result


def ordered(algos: Iterable[str], order: list[str] | None = None) -> list[str]:
    """:return: ``algos`` in the order of ``order``, then the others sorted by name (all sorted if ``order`` is None)"""
    rank = {algo: i for i, algo in enumerate(order or [])}
    return sorted(algos, key=lambda algo: (rank.get(algo, len(rank)), algo))


def summary_table(rows: list[Row], order: list[str] | None = None) -> str:
    """
    :param rows: Rows of ``load_rows``
    :param order: The algorithms' lines in this order (default: sorted by name; algorithms not in it follow, sorted)
    :return: A markdown table per env: one line per algorithm, one column per budget, cells
        ``mean ± std (n)`` of the evaluated return over the n seeds, and the mean wall time of a run at the last budget
    """
    stats = aggregate(rows)
    if not stats:
        return "(no results)"
    out = []
    for env in sorted({env for env, _ in stats}):
        algos = ordered((algo for e, algo in stats if e == env), order)
        budgets = sorted({b for e, algo in stats if e == env for b in stats[(e, algo)]})
        header = ["algo", *(f"{b:,}" for b in budgets), "wall time (s)"]
        lines = [f"{env}: mean ± std of the deterministic return over seeds (n seeds), columns = real-step budget", ""]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for algo in algos:
            cells = [algo]
            for budget in budgets:
                s = stats[(env, algo)].get(budget)
                cells.append("" if s is None else f"{s['mean']:.1f} ± {s['std']:.1f} ({len(s['seeds'])})")
            last = stats[(env, algo)][max(stats[(env, algo)])]
            cells.append(f"{last['wall_time_s']:.1f}")
            lines.append("| " + " | ".join(cells) + " |")
        out.append("\n".join(lines))
    return "\n\n".join(out)


def per_seed_table(rows: list[Row]) -> str:
    """:return: A markdown table per (env, algo): one line per seed, one column per budget, the seed's evaluated return"""
    out = []
    for (env, algo), by_budget in sorted(aggregate(rows).items()):
        budgets = sorted(by_budget)
        by_seed = {b: dict(zip(by_budget[b]["seeds"], by_budget[b]["returns"], strict=True)) for b in budgets}
        seeds = sorted({seed for b in budgets for seed in by_seed[b]})
        lines = [f"{env} {algo}: per seed", "", "| seed | " + " | ".join(f"{b:,}" for b in budgets) + " |"]
        lines.append("|" + "---|" * (len(budgets) + 1))
        for seed in seeds:
            cells = [f"{by_seed[b][seed]:.1f}" if seed in by_seed[b] else "" for b in budgets]
            lines.append(f"| {seed} | " + " | ".join(cells) + " |")
        out.append("\n".join(lines))
    return "\n\n".join(out)


def welch_table(rows: list[Row], reference: str = "mi", minus_reference: bool = False, order: list[str] | None = None) -> str:
    """
    :param rows: Rows of ``load_rows``
    :param reference: The algorithm compared with each other one
    :param minus_reference: Cells are the other algorithm minus ``reference`` (a screen against a baseline), not
        ``reference`` minus the other
    :param order: The algorithms' lines in this order (see ``ordered``)
    :return: A markdown table per env: one line per other algorithm, one column per budget, cells
        ``difference of the means (p)``: ``reference`` minus the other algorithm, and the two-sided p-value of Welch's
        t-test over seeds ("-" where a side has fewer than 2 seeds or both have no spread); "" if ``reference`` has no rows
    """
    from scipy import stats as scipy_stats

    stats = aggregate(rows)
    out = []
    for env in sorted({env for env, algo in stats if algo == reference}):
        others = ordered((algo for e, algo in stats if e == env and algo != reference), order)
        budgets = sorted(stats[(env, reference)])
        what = f"each algorithm minus {reference}" if minus_reference else f"{reference} minus each algorithm"
        lines = [f"{env}: {what}, mean over seeds (Welch's t-test p, two-sided)", ""]
        lines += ["| vs | " + " | ".join(f"{b:,}" for b in budgets) + " |", "|" + "---|" * (len(budgets) + 1)]
        for algo in others:
            cells = []
            for budget in budgets:
                mine, theirs = stats[(env, reference)][budget], stats[(env, algo)].get(budget)
                if theirs is None:
                    cells.append("")
                    continue
                a, b = mine["returns"], theirs["returns"]
                testable = len(a) > 1 and len(b) > 1 and (a.std() > 0 or b.std() > 0)
                p = f"{scipy_stats.ttest_ind(a, b, equal_var=False).pvalue:.3f}" if testable else "-"
                difference = mine["mean"] - theirs["mean"]
                cells.append(f"{-difference if minus_reference else difference:+.1f} ({p})")
            lines.append(f"| {algo} | " + " | ".join(cells) + " |")
        if others:
            out.append("\n".join(lines))
    return "\n\n".join(out)


def seeds_label(by_budget: dict[int, dict[str, Any]]) -> str:
    """
    :param by_budget: One algorithm's statistics of ``aggregate``, by budget
    :return: How many seeds a curve's points average: "3 seeds", or "3 seeds; 1 at 100,000" where a budget holds fewer
    """
    counts = {budget: len(stats["seeds"]) for budget, stats in sorted(by_budget.items())}
    most = max(counts.values())
    fewer = [f"{n} at {budget:,}" for budget, n in counts.items() if n < most]
    return "; ".join([f"{most} seed{'s' * (most > 1)}", *fewer])


def plot_curves(
    rows: list[Row], path: str | Path, title: str | None = None, log_x: bool = False, per_seed: bool = False
) -> Path:
    """
    Plot the mean evaluated return against real env steps, one line per algorithm, with the min-max band over seeds.

    :param rows: Rows of ``load_rows`` (of one env; rows of several envs are drawn as ``env/algo`` lines)
    :param path: Where to write the PNG (parent folders are created)
    :param title: Figure title (default: the env id)
    :param log_x: Logarithmic x axis
    :param per_seed: Also draw each seed's own curve (thin lines), so a seed that falls back shows
    :return: The path written
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stats = aggregate(rows)
    envs = sorted({env for env, _ in stats})
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for (env, algo), by_budget in sorted(stats.items()):
        budgets = sorted(by_budget)
        x = np.array([by_budget[b]["real_steps"] for b in budgets])
        mean = np.array([by_budget[b]["mean"] for b in budgets])
        label = f"{algo if len(envs) == 1 else f'{env}/{algo}'} ({seeds_label(by_budget)})"
        (line,) = ax.plot(x, mean, marker="o", label=label)
        low = [by_budget[b]["min"] for b in budgets]
        high = [by_budget[b]["max"] for b in budgets]
        ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2)
        if per_seed:
            by_seed = {b: dict(zip(by_budget[b]["seeds"], by_budget[b]["returns"], strict=True)) for b in budgets}
            for seed in sorted({seed for b in budgets for seed in by_seed[b]}):
                points = [(by_budget[b]["real_steps"], by_seed[b][seed]) for b in budgets if seed in by_seed[b]]
                ax.plot(*zip(*points, strict=True), color=line.get_color(), lw=0.7, alpha=0.6)
    if log_x:
        ax.set_xscale("log")
    ax.set_xlabel("real env steps")
    ax.set_ylabel("deterministic evaluation return")
    ax.set_title(title or ", ".join(envs))
    ax.grid(alpha=0.3)
    ax.legend(title="mean over seeds, band = min-max")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def print_report(
    rows: list[Row],
    env_id: str,
    plot: Path | None = None,
    log_x: bool = False,
    per_seed: bool = False,
    reference: str = "mi",
) -> None:
    """
    Print the summary table of one env's rows, ``reference`` (MI) against each other algorithm (Welch's t-test), per
    seed, and, if ``plot`` is given, write their learning curves.
    """
    print(summary_table(rows))
    if welch := welch_table(rows, reference):
        print("\n" + welch)
    if per_seed:
        print("\n" + per_seed_table(rows))
    if plot is not None:
        title = f"{env_id}: sample efficiency" + (" (thin lines: seeds)" if per_seed else "")
        print(f"wrote {plot_curves(rows, plot, title, log_x=log_x, per_seed=per_seed)}")


def mixed_settings(rows: list[Row]) -> list[str]:
    """
    :param rows: One env's rows, possibly from several files
    :return: The algorithms whose rows hold more than one set of ``hyperparameters`` (two MI settings would be
        merged into one line, their seeds pooled): one message each, empty when every algorithm has one setting
    """
    settings: dict[str, set[str]] = defaultdict(set)
    for row in rows:
        settings[row["algo"]].add(json.dumps(row.get("hyperparameters"), sort_keys=True))
    return [
        f"warning: the {algo} rows hold {len(found)} different settings (hyperparameters), pooled here as one {algo}: "
        "give one setting's files at a time, name each file's line with --names, or compare levers with "
        "benchmarks/lever_screen.py --report"
        for algo, found in settings.items()
        if len(found) > 1
    ]


def main() -> None:
    """Print the table (and write the plot) of the rows of one env gathered from several JSON-lines files."""
    import argparse

    parser = argparse.ArgumentParser(description="Table and learning curves of one env from several result files")
    parser.add_argument("files", nargs="+", type=Path, help="JSON-lines files of benchmarks/sample_efficiency.py")
    parser.add_argument("--env", required=True, help="gymnasium id whose rows to gather")
    parser.add_argument("--plot", type=Path, default=None, help="write the learning curves to this PNG")
    parser.add_argument("--log-x", action="store_true", help="logarithmic x axis in the plot")
    parser.add_argument("--per-seed", action="store_true", help="a table per seed, and each seed's curve in the plot")
    parser.add_argument(
        "--names",
        nargs="+",
        default=None,
        metavar="NAME",
        help="one per file: the line its MI rows are drawn and tested as ('-': mi), so two MI settings stay apart; "
        "the first file's is the one the others are tested against",
    )
    args = parser.parse_args()
    names = args.names or ["-"] * len(args.files)
    if len(names) != len(args.files):
        raise SystemExit(f"--names takes one name per file: {len(names)} names for {len(args.files)} files")
    names = ["mi" if name == "-" else name for name in names]
    rows = [
        dict(row, algo=name) if row["algo"] == "mi" else row
        for path, name in zip(args.files, names, strict=True)
        for row in load_rows(path)
        if row["env"] == args.env
    ]
    if not rows:
        raise SystemExit(f"no rows of {args.env} in {', '.join(map(str, args.files))}")
    for warning in mixed_settings(rows):
        print(warning)
    print_report(rows, args.env, args.plot, args.log_x, args.per_seed, reference=names[0])


def plot_row_curves(rows: list[dict[str, Any]], path: str, x_key: str, labels: list[str], xlabel: str, title: str) -> None:
    """
    Draw each row's ``curve`` (its points' real return against ``x_key``) as one line, and where its points have a
    ``dream`` return too (``dream_training.py --dream-starts``) that as a dashed line of the same colour: the
    checkpoint-reading benchmarks' figure (``dream_policy.py``, ``dream_training.py``).

    :param labels: Each row's legend label
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_lines = sum(1 + all("dream" in p for p in row["curve"]) for row in rows)
    fig, ax = plt.subplots(figsize=(8, 4.5 + 0.17 * n_lines))
    for row, label in zip(rows, labels, strict=True):
        x, real = zip(*((p[x_key], p["real"]) for p in row["curve"]), strict=True)
        (line,) = ax.plot(x, real, marker="o", label=label)
        if all("dream" in p for p in row["curve"]):
            ax.plot(x, [p["dream"] for p in row["curve"]], ls="--", color=line.get_color(), label=f"{label}: dream")
    ax.set(xlabel=xlabel, ylabel="return of the mean action (dream: dashed)", title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14))  # below the axes: the curves stay visible
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
