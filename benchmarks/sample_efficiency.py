"""
Sample efficiency: MI vs TRPO vs PPO with their tuned zoo settings, the same seeds and the same real-step budgets.

For each (algo, seed) the algorithm is built from the packaged yml of this project (``sb3_mi/zoo_hyperparams``:
mi.yml, trpo.yml, ppo.yml; other algorithms: rl-zoo3's own yml), read by the package's public loader
(:func:`sb3_mi.settings.load_hyperparams`: ``n_envs``, ``normalize``, ``env_kwargs``, ``env_wrapper``, ``policy_kwargs``
strings, schedules... mean what they mean in the zoo). It learns up to each budget in turn, is evaluated deterministically on a
separate env, and one JSON line per (algo, seed, budget) is appended to ``--out``. A sweep resumes where it stopped:
rows already in ``--out`` are skipped and a partly done run continues from its checkpoint (model zip, VecNormalize
statistics and, for MI, the real transitions) saved after each budget::

    python benchmarks/sample_efficiency.py --env InvertedPendulum-v5 --algos mi trpo ppo --seeds 0 1 2 \\
        --budgets 5000 10000 20000 50000 100000 --plot docs/InvertedPendulum-v5.png
    python benchmarks/sample_efficiency.py --env InvertedPendulum-v5 --table-only --plot docs/InvertedPendulum-v5.png

``wall_time_s`` is the cumulative training time of the run (evaluations excluded, kept across resumes); a resumed run
is not bit-identical to an uninterrupted one (the RNG states are not checkpointed). ``--tensorboard DIR`` also writes
every run's SB3 logs (for MI, every generation's ``mi/``, ``dream/``, ``time/`` metrics) to ``DIR/<env>/<algo>_seed<seed>_0``,
continued across resumes.
"""

import argparse
import ast
import contextlib
import fcntl
import json
import os
import platform
import resource
import shutil
import subprocess
import time
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

import torch as th
from report import append_row, load_rows, print_report
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecNormalize

import sb3_mi
from sb3_mi.settings import TINY, ZooSettings, evaluate, load_hyperparams

VERSIONED = ("torch", "stable-baselines3", "sb3-contrib", "rl_zoo3", "gymnasium", "mujoco", "numpy")


# Labels of the sweep that are a zoo algorithm with fixed settings: "mi-l2" is the l2-only ablation of MI (the same
# network, data and settings from mi.yml, model_loss="l2"), so its rows stand beside "mi"'s under their own name
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {"mi-l2": ("mi", {"model_loss": "l2"})}


def load_zoo_config(algo: str, env_id: str, overrides: dict[str, Any] | None = None) -> ZooSettings:
    """
    :param algo: Zoo algorithm name; read from this package's ``<algo>.yml`` if it ships one, else from rl-zoo3's
    :param env_id: Gymnasium id (the yml's ``default`` entry is used when the env is not listed)
    :param overrides: Hyperparameters replacing the yml's (same format as the yml: ``policy_kwargs`` may be a string)
    :return: The settings, read by the package's public loader (:func:`sb3_mi.settings.load_hyperparams`) with the
        hyperparameters JSON-normalised (as the rows record them)
    """
    settings = load_hyperparams(env_id, algo, overrides)
    settings.hyperparams = json.loads(json.dumps(settings.hyperparams, sort_keys=True, default=str))
    return settings


def machine_info() -> dict[str, Any]:
    """:return: Platform, CPU model and count, torch threads"""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
        cpu = names[0] if names else cpu
    return dict(platform=platform.platform(), python=platform.python_version(), cpu=cpu, cpu_count=os.cpu_count(),
                torch_threads=th.get_num_threads())  # fmt: skip


def git_commit(root: Path) -> str | None:
    """
    :param root: A checkout of sb3-mi
    :return: Its short commit, with "-dirty" when the package or the benchmark scripts differ from it (results files
        do not count); None outside a git checkout
    """

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True).stdout.strip()

    try:
        changed = git("status", "--porcelain", "--", "sb3_mi", "benchmarks/*.py")
        return git("rev-parse", "--short", "HEAD") + ("-dirty" if changed else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def package_versions() -> dict[str, str]:
    """:return: Versions of the packages that matter for the results; sb3-mi's from the code that runs (an editable
    install's metadata keeps the version it was installed at) with its git commit (:func:`git_commit`) when it runs
    from a checkout"""
    versions = {"sb3-mi": sb3_mi.__version__}
    for name in VERSIONED:
        with contextlib.suppress(metadata.PackageNotFoundError):
            versions[name] = metadata.version(name)
    commit = git_commit(Path(sb3_mi.__file__).resolve().parent.parent)
    if commit is not None:
        versions["sb3-mi-commit"] = commit
    return versions


def _save(model: BaseAlgorithm, ckpt: Path, meta: dict[str, Any]) -> None:
    """Checkpoint a run after a budget: model zip, VecNormalize stats, MI's real transitions, then the meta json."""
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    model.save(ckpt.with_suffix(".zip"))
    if model.get_vec_normalize_env() is not None:
        model.get_vec_normalize_env().save(str(ckpt.with_suffix(".vecnormalize.pkl")))
    if hasattr(model, "save_replay_buffer") and hasattr(model, "real_data"):  # MIAgent: the real data it learns from
        model.save_replay_buffer(ckpt.with_suffix(".real.pkl"))
    # Written last: a checkpoint counts only once its meta says so
    tmp = ckpt.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta))
    os.replace(tmp, ckpt.with_suffix(".json"))


def keep_budget(ckpt: Path, budget: int) -> Path:
    """
    Copy a run's checkpoint, as saved after ``budget``, to ``<ckpt-dir>/at/<budget>/`` (the next budget's overwrites
    the run's own): ``lever_screen.py --fork`` starts other settings from it.

    :param ckpt: The checkpoint's path without suffix
    :param budget: The budget it was saved after
    :return: The copy's path without suffix
    """
    kept = ckpt.parent / "at" / str(budget) / ckpt.name
    kept.parent.mkdir(parents=True, exist_ok=True)
    for suffix in (".zip", ".vecnormalize.pkl", ".real.pkl", ".json"):  # the meta last, as _save writes it
        if ckpt.with_suffix(suffix).is_file():
            shutil.copyfile(ckpt.with_suffix(suffix), kept.with_suffix(suffix))
    return kept


def load_checkpoint(config: ZooSettings, ckpt: Path, seed: int, real_data: bool = True, **kwargs: Any) -> BaseAlgorithm:
    """
    :param config: The run's settings (its env, VecNormalize included, and its algorithm class)
    :param ckpt: The checkpoint's path without suffix (``<ckpt-dir>/<env>_<algo>_<seed>``)
    :param seed: The run's seed (its env's)
    :param real_data: Also load MI's real transitions (needed to resume, not to evaluate)
    :param kwargs: Keywords replacing saved settings (the algorithm's ``load`` takes them)
    :return: The checkpointed model with its env
    """
    env = config.make_env(seed)
    if isinstance(env, VecNormalize):
        env = VecNormalize.load(str(ckpt.with_suffix(".vecnormalize.pkl")), env.venv)
    model = config.algo_class.load(ckpt.with_suffix(".zip"), env=env, device="cpu", **kwargs)
    if real_data and ckpt.with_suffix(".real.pkl").is_file():
        model.load_replay_buffer(ckpt.with_suffix(".real.pkl"))
    return model


def run_seed(
    env_id: str,
    algo: str,
    seed: int,
    budgets: list[int],
    out: Path,
    n_eval_episodes: int = 10,
    overrides: dict[str, Any] | None = None,
    ckpt_dir: Path | None = None,
    tensorboard: Path | None = None,
    keep_budgets: bool = False,
    fork: tuple[Path, dict[str, Any]] | None = None,
) -> int:
    """
    Learn one (algo, seed) up to each budget in turn and append a row per budget not already in ``out``.

    :param env_id: Gymnasium id
    :param algo: Zoo algorithm name
    :param seed: Seed of the run (its evaluation episodes use ``seed + 10_000``)
    :param budgets: Real-step budgets
    :param out: The JSON-lines file
    :param n_eval_episodes: Evaluation episodes per budget
    :param overrides: Hyperparameters replacing the yml's
    :param ckpt_dir: Folder of the checkpoints (default: ``<out folder>/ckpt``)
    :param tensorboard: Folder of tensorboard logs: the run logs to ``<tensorboard>/<env_id>/<algo>_seed<seed>_0``
        (None: no logs)
    :param keep_budgets: Also keep each budget's checkpoint (:func:`keep_budget`)
    :param fork: ``(checkpoint, keywords)``: a run with no checkpoint of its own starts from another run's checkpoint
        (without suffix, its meta beside it), loaded with the keywords that differ; only budgets past the checkpoint's
        are learned, and each row says where the run came from (``forked_from``)
    :return: The number of rows appended
    """
    versions = package_versions()  # at the start: a checkout moved mid-run does not rename the code of its later rows
    zoo_algo, variant = VARIANTS.get(algo, (algo, {}))
    config = load_zoo_config(zoo_algo, env_id, {**variant, **(overrides or {})})
    name = f"{algo} seed {seed}"
    rows = [r for r in load_rows(out) if (r["env"], r["algo"]) == (env_id, algo)]
    if any(r["hyperparameters"] != config.hyperparams for r in rows):  # any seed: a file's rows are one configuration
        raise SystemExit(
            f"{out} has rows of {env_id} {algo} with other hyperparameters than {name}'s (mi.yml's entry or the overrides"
            " changed since they ran): use another --out (lever_screen.py: another --out-dir)"
        )
    done = {int(r["budget"]): r for r in rows if int(r["seed"]) == seed}
    fork_meta = json.loads(fork[0].with_suffix(".json").read_text()) if fork is not None else None
    budgets = sorted(b for b in set(budgets) if fork_meta is None or b > fork_meta["budget"])  # a fork: past its checkpoint
    todo = [b for b in budgets if b not in done]
    if not todo:
        print(f"{name}: all {len(budgets)} budgets already in {out}, skipped")
        return 0
    ckpt = (ckpt_dir or out.parent / "ckpt") / f"{env_id}_{algo}_{seed}"
    with _lock(ckpt) as locked:
        if not locked:
            print(f"{name}: skipped, another process is running it on {ckpt} (it holds {ckpt.with_suffix('.lock')})")
            return 0
        meta = json.loads(ckpt.with_suffix(".json").read_text()) if ckpt.with_suffix(".json").is_file() else None
        model = None
        if meta is not None and meta["budget"] < todo[0] and meta["hyperparameters"] == config.hyperparams:
            model = load_checkpoint(config, ckpt, seed)
            if model.num_timesteps != meta["real_steps"]:  # the checkpoint does not match its meta
                model = None
        forked_from = meta.get("forked_from") if meta is not None and model is not None else None
        if meta is None and fork is not None:  # no checkpoint of its own yet
            meta = fork_meta
            model, forked_from = load_checkpoint(config, fork[0], seed, **fork[1]), f"{fork[0]}@{meta['budget']}"
            print(f"{name}: forked from {forked_from} with {fork[1]}")
        if model is None:
            model, start_budget, wall = config.build(seed, verbose=0, device="cpu"), 0, 0.0
            print(f"{name}: starting; budgets to do: {todo}" + (f" (done: {sorted(done)})" if done else ""))
        else:
            start_budget, wall = meta["budget"], meta["wall_time_s"]
            print(f"{name}: resuming from its checkpoint at {model.num_timesteps} real steps; budgets to do: {todo}")
        if tensorboard is not None:
            model.tensorboard_log = str(tensorboard / env_id)
        eval_env, appended = config.make_env(seed, eval_env=True), 0
        for budget in (b for b in budgets if start_budget < b <= todo[-1]):
            start = time.perf_counter()
            if budget > model.num_timesteps:
                model.learn(
                    budget - model.num_timesteps, callback=config.callbacks() or None, reset_num_timesteps=False,
                    tb_log_name=f"{algo}_seed{seed}",
                )  # fmt: skip
            wall += time.perf_counter() - start
            if budget not in done:
                start = time.perf_counter()
                mean, std = evaluate(model, eval_env, n_eval_episodes, seed + 10_000)
                row = dict(
                    env=env_id, algo=algo, seed=seed, budget=budget, real_steps=int(model.num_timesteps),
                    mean_return=mean, std_return=std, n_eval_episodes=n_eval_episodes, wall_time_s=round(wall, 2),
                    eval_time_s=round(time.perf_counter() - start, 2), machine=machine_info(), versions=versions,
                    hyperparameters=config.hyperparams, time=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    peak_rss_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),  # of the process so far
                    timings_s={k: round(v, 1) for k, v in getattr(model, "timings", {}).items()},  # MI: of the last learn call
                )  # fmt: skip
                if forked_from is not None:
                    row["forked_from"] = forked_from
                append_row(out, row)
                appended += 1
                print(
                    f"{name} budget {budget:>7}: return {mean:9.2f} ± {std:7.2f}"
                    f" ({model.num_timesteps} real steps, {wall:.0f} s)"
                )
            real_steps = int(model.num_timesteps)
            meta = dict(budget=budget, real_steps=real_steps, wall_time_s=wall, hyperparameters=config.hyperparams)
            if forked_from is not None:
                meta["forked_from"] = forked_from
            _save(model, ckpt, meta)
            if keep_budgets:
                keep_budget(ckpt, budget)
        return appended


@contextlib.contextmanager
def _lock(ckpt: Path) -> Iterator[bool]:
    """
    Lock a run's checkpoint against a second process (two would resume from each other's stale checkpoints).

    :param ckpt: The checkpoint's path without suffix; the lock is ``<ckpt>.lock``, released when its process ends
    :return: Yields whether the lock was free (and is now held)
    """
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    with open(ckpt.with_suffix(".lock"), "w") as file:
        try:
            fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        yield True


def parse_overrides(items: list[str], algos: list[str]) -> dict[str, dict[str, Any]]:
    """
    :param items: ``key=value`` (for every algorithm) or ``algo.key=value`` (for one); values are python literals,
        anything else is kept as a string (``policy_kwargs=dict(net_arch=[64])`` is evaluated by the zoo)
    :param algos: The algorithms of the sweep
    :return: Overrides per algorithm
    """
    overrides: dict[str, dict[str, Any]] = {algo: {} for algo in algos}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--hyperparams takes key=value or algo.key=value, got {item!r}")
        try:
            parsed = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            parsed = value
        prefix, dot, rest = key.partition(".")
        for algo in [prefix] if dot else algos:
            overrides.setdefault(algo, {})[rest if dot else key] = parsed
    return overrides


def main(argv: list[str] | None = None) -> None:
    formatter = type("Formatter", (argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter), {})
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--env", default="InvertedPendulum-v5", help="gymnasium id")
    parser.add_argument("--algos", nargs="+", default=["mi", "trpo", "ppo"], help="zoo algorithms; mi-l2: l2 ablation")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="run seeds (evaluation: seed + 10000)")
    parser.add_argument("--budgets", nargs="+", type=int, default=[5000, 10000, 20000, 50000, 100000], help="real steps")
    parser.add_argument("--out", type=Path, default=None, help="JSON-lines file; None: benchmarks/results/<env>.jsonl")
    parser.add_argument("--ckpt-dir", type=Path, default=None, help="checkpoint folder; None: <out folder>/ckpt")
    parser.add_argument("--n-eval-episodes", type=int, default=10, help="deterministic evaluation episodes per budget")
    parser.add_argument("--hyperparams", nargs="+", default=[], metavar="[ALGO.]KEY=VALUE", help="override the yml")
    parser.add_argument("--tiny", action="store_true", help="tiny networks and updates (smoke tests, not results)")
    parser.add_argument("--plot", type=Path, default=None, help="write the learning curves to this PNG")
    parser.add_argument("--log-x", action="store_true", help="logarithmic x axis in the plot")
    parser.add_argument("--table-only", action="store_true", help="only print the table (and plot) from --out")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--tensorboard", type=Path, default=None, help="folder of the runs' tensorboard logs")
    args = parser.parse_args(argv)
    out = args.out or Path(__file__).resolve().parent / "results" / f"{args.env}.jsonl"
    if not args.table_only:
        th.set_num_threads(args.torch_threads)
        overrides = parse_overrides(args.hyperparams, args.algos)
        for algo in args.algos:
            tiny = TINY.get(VARIANTS.get(algo, (algo, {}))[0], {}) if args.tiny else {}
            overrides[algo] = {**tiny, **overrides[algo]}
            for seed in args.seeds:
                run_seed(
                    args.env, algo, seed, args.budgets, out, args.n_eval_episodes, overrides[algo], args.ckpt_dir,
                    args.tensorboard,
                )  # fmt: skip
    print_report([row for row in load_rows(out) if row["env"] == args.env], args.env, args.plot, args.log_x)


if __name__ == "__main__":
    main()
