"""The examples and the sample-efficiency benchmark run to completion as subprocesses, at tiny budgets."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import aggregate, plot_curves, seeds_label, summary_table, welch_table  # noqa: E402
from sample_efficiency import _lock, git_commit, parse_overrides, run_seed  # noqa: E402

EVAL = ("--n-eval-episodes", "2")


def run(script: str, *args: str, cwd: Path, timeout: float = 90) -> str:
    """Run ``python <script> <args>`` in ``cwd``, fail with its output if it fails, and return its stdout."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, str(ROOT / script), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert result.returncode == 0, f"{script} {args} failed:\n{result.stdout[-3000:]}\n{result.stderr[-5000:]}"
    return result.stdout


def test_quickstart(tmp_path):
    stdout = run("examples/quickstart.py", "--timesteps", "400", "--tiny", *EVAL, cwd=tmp_path)
    assert "InvertedPendulum-v5: deterministic return" in stdout and "after 400 real env steps" in stdout
    assert "wall time:" in stdout


def test_compare_with_trpo(tmp_path):
    args = ("--timesteps", "400", "--seeds", "0", "1", "--n-points", "2", "--tiny", *EVAL, "--out-dir", "cmp")
    stdout = run("examples/compare_with_trpo.py", *args, cwd=tmp_path)
    assert (tmp_path / "cmp" / "InvertedPendulum-v5.png").stat().st_size > 10_000
    for algo in ("mi", "trpo", "ppo"):
        assert f"| {algo} | " in stdout
        assert all(f"{algo} seed {seed}:" in stdout for seed in (0, 1))


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_train_other_algo_in_dream(tmp_path, algo):
    args = ("--algo", algo, "--timesteps", "400", "--dream-timesteps", "256", "--tiny", *EVAL)
    stdout = run("examples/train_other_algo_in_dream.py", *args, cwd=tmp_path)
    assert "MI (400 real steps), real-env return:" in stdout
    assert f"{algo.upper()} trained in MI's dream" in stdout and "0 real" in stdout


def test_custom_env(tmp_path):
    stdout = run("examples/custom_env.py", "--timesteps", "400", "--tiny", *EVAL, cwd=tmp_path)
    gap = float(stdout.split("largest gap over 200 random steps:")[1].split()[0])
    assert gap < 1e-5
    assert "PointMassReach-v0: deterministic return" in stdout and "after 400 real env steps" in stdout


def test_sample_efficiency_resumes(tmp_path):
    out = tmp_path / "results" / "InvertedPendulum-v5.jsonl"
    common = ("--env", "InvertedPendulum-v5", "--seeds", "0", "--tiny", *EVAL, "--out", str(out), "--tensorboard", "tb")
    run("benchmarks/sample_efficiency.py", *common, "--budgets", "200", "400", cwd=tmp_path)
    first = out.read_text().splitlines()
    rows = [json.loads(line) for line in first]
    assert sorted((r["algo"], r["budget"]) for r in rows) == [(a, b) for a in ("mi", "ppo", "trpo") for b in (200, 400)]
    for row in rows:
        assert row["real_steps"] >= row["budget"] and row["machine"]["torch_threads"] == 1
        assert {"mean_return", "std_return", "wall_time_s", "versions", "hyperparameters", "peak_rss_mb"} <= set(row)
        assert row["peak_rss_mb"] > 0
        if row["algo"] == "mi":  # where an MI run's time went
            assert set(row["timings_s"]) == {"real_collection", "model_imitation"}
    assert {r["hyperparameters"].get("normalize") for r in rows if r["algo"] != "mi"} == {True}  # tuned zoo settings
    assert (tmp_path / "results" / "ckpt" / "InvertedPendulum-v5_mi_0.real.pkl").is_file()

    # Same sweep plus one budget: the done rows are skipped, each run continues from its checkpoint
    stdout = run("benchmarks/sample_efficiency.py", *common, "--budgets", "200", "400", "600", "--plot", "c.png", cwd=tmp_path)
    second = out.read_text().splitlines()
    assert second[: len(first)] == first and len(second) == len(first) + 3
    new = [json.loads(line) for line in second[len(first) :]]
    assert sorted(r["algo"] for r in new) == ["mi", "ppo", "trpo"] and {r["budget"] for r in new} == {600}
    for algo in ("mi", "trpo", "ppo"):
        assert f"{algo} seed 0: resuming from its checkpoint" in stdout
        done = {r["budget"]: r for r in rows if r["algo"] == algo}
        new_row = next(r for r in new if r["algo"] == algo)
        assert new_row["wall_time_s"] >= done[400]["wall_time_s"]  # cumulative over the resumed run
    mi_row = next(r for r in new if r["algo"] == "mi")
    assert mi_row["real_steps"] == 600
    # One tensorboard run a (algo, seed), continued across budgets and the resume; MI's logs are per generation
    runs = sorted(p.name for p in (tmp_path / "tb" / "InvertedPendulum-v5").iterdir())
    assert runs == ["mi_seed0_0", "ppo_seed0_0", "trpo_seed0_0"]
    events = EventAccumulator(str(tmp_path / "tb" / "InvertedPendulum-v5" / "mi_seed0_0")).Reload()
    assert [event.step for event in events.Scalars("mi/generation")] == [200, 400, 600]
    assert "dream/clipped_states" in events.Tags()["scalars"]
    assert (tmp_path / "c.png").is_file()

    # Nothing left to do: nothing appended; --table-only prints the table from the file
    stdout = run("benchmarks/sample_efficiency.py", *common, "--budgets", "200", "400", "600", cwd=tmp_path)
    assert "skipped" in stdout and out.read_text().splitlines() == second
    stdout = run("benchmarks/sample_efficiency.py", *common, "--table-only", cwd=tmp_path)
    assert "| mi | " in stdout and "600" in stdout
    # Another seed with other settings would mix two configurations in one file's table: refused before it runs
    script = str(ROOT / "benchmarks" / "sample_efficiency.py")
    other = [
        *common[:2],
        "--seeds",
        "1",
        *common[4:],
        "--algos",
        "mi",
        "--budgets",
        "200",
        "--hyperparams",
        "mi.n_transition=3",
    ]
    result = subprocess.run([sys.executable, script, *other], cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert result.returncode != 0 and "with other hyperparameters" in result.stderr and out.read_text().splitlines() == second


def test_sample_efficiency_locks_its_checkpoint(tmp_path, capsys):
    ckpt = tmp_path / "ckpt" / "InvertedPendulum-v5_mi_0"
    with _lock(ckpt) as first:
        with _lock(ckpt) as second:
            assert first and not second
        # A second sweep of the same run skips it instead of resuming from a checkpoint the first is about to replace
        out = tmp_path / "rows.jsonl"
        assert run_seed("InvertedPendulum-v5", "mi", 0, [200], out, 2, None, tmp_path / "ckpt") == 0
        assert "skipped, another process is running it" in capsys.readouterr().out and not out.exists()
    with _lock(ckpt) as again:
        assert again


def test_report_aggregates_over_seeds(tmp_path):
    rows = [
        dict(env="E-v0", algo=algo, seed=seed, budget=budget, real_steps=budget + seed, mean_return=value, wall_time_s=1.0)
        for algo, offset in (("mi", 0.0), ("trpo", 10.0))
        for seed in (0, 1, 2)
        for budget, value in ((100, offset + seed), (200, offset + 2 * seed))
    ]
    table = summary_table(rows)
    assert "| mi | 1.0 ± 0.8 (3) | 2.0 ± 1.6 (3) |" in table and "| trpo | 11.0 ± 0.8 (3) |" in table
    assert plot_curves(rows, tmp_path / "p" / "curves.png", "t", log_x=True).stat().st_size > 10_000
    # a curve's label says where a budget holds fewer seeds than the others (one seed taken further)
    assert seeds_label(aggregate(rows)[("E-v0", "mi")]) == "3 seeds"
    longer = [*rows, dict(rows[0], seed=0, budget=100_000, real_steps=100_000)]
    assert seeds_label(aggregate(longer)[("E-v0", "mi")]) == "3 seeds; 1 at 100,000"
    # Welch's t-test of mi against trpo (equal variances and n: 4 dof): at 100, (0, 1, 2) against (10, 11, 12),
    # t = -10 / sqrt(1/3 + 1/3) = -12.25, p = 0.00026; at 200, (0, 2, 4) against (10, 12, 14), t = -6.12, p = 0.0036
    welch = welch_table(rows)
    assert "| trpo | -10.0 (0.000) | -10.0 (0.004) |" in welch, welch
    assert welch_table([r for r in rows if r["algo"] == "trpo"]) == ""
    # the command line gathers one env's rows from several files (one per algorithm or variant)
    for algo in ("mi", "trpo"):
        (tmp_path / f"{algo}.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows if r["algo"] == algo))
    stdout = run("benchmarks/report.py", "mi.jsonl", "trpo.jsonl", "--env", "E-v0", "--plot", "c.png", cwd=tmp_path)
    assert "| mi | 1.0 ± 0.8 (3) |" in stdout and "| trpo | 11.0 ± 0.8 (3) |" in stdout and (tmp_path / "c.png").is_file()
    assert "Welch" in stdout and "| trpo | -10.0 (0.000) |" in stdout and "warning" not in stdout
    # two MI settings in two files would pool their seeds as one "mi": the command says so
    other = [dict(r, seed=r["seed"] + 3, hyperparameters={"n_real_steps": 4000}) for r in rows if r["algo"] == "mi"]
    (tmp_path / "mi_4000.jsonl").write_text("".join(json.dumps(r) + "\n" for r in other))
    stdout = run("benchmarks/report.py", "mi.jsonl", "mi_4000.jsonl", "--env", "E-v0", cwd=tmp_path)
    assert "warning: the mi rows hold 2 different settings" in stdout and "(6) |" in stdout
    # ... unless each file names its line: two MI lines, the first the one the others are tested against
    files = ("mi.jsonl", "mi_4000.jsonl", "trpo.jsonl")
    stdout = run("benchmarks/report.py", *files, "--env", "E-v0", "--names", "entry", "4000", "-", cwd=tmp_path)
    assert "warning" not in stdout and "| entry | 1.0 ± 0.8 (3) |" in stdout and "| 4000 | 1.0 ± 0.8 (3) |" in stdout
    assert "entry minus each algorithm" in stdout and "| 4000 | +0.0 (1.000) |" in stdout
    assert "| trpo | -10.0 (0.000) |" in stdout


def test_parse_overrides():
    overrides = parse_overrides(["gamma=0.9", "mi.policy_kwargs=dict(net_arch=[8])", "ppo.use_sde=True"], ["mi", "ppo"])
    assert overrides == {"mi": {"gamma": 0.9, "policy_kwargs": "dict(net_arch=[8])"}, "ppo": {"gamma": 0.9, "use_sde": True}}


def test_examples_run_from_the_built_wheel_outside_the_checkout(tmp_path):
    """The wheel holds everything the examples need: built with pip, unpacked apart, run from a folder with no checkout."""
    wheels, site, work = tmp_path / "wheels", tmp_path / "site", tmp_path / "work"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "-w", str(wheels), str(ROOT)], check=True, capture_output=True, timeout=600)
    (wheel,) = wheels.glob("sb3_mi-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], check=True, capture_output=True)
    work.mkdir()
    for example in (ROOT / "examples").glob("*.py"):
        (work / example.name).write_text(example.read_text())
    env = {**os.environ, "PYTHONPATH": str(site), "OMP_NUM_THREADS": "1"}  # before site-packages: the wheel's sb3_mi
    where = subprocess.run([sys.executable, "-c", "import sb3_mi; print(sb3_mi.__file__)"], cwd=work, env=env,
                           capture_output=True, text=True, check=True)  # fmt: skip
    assert where.stdout.startswith(str(site))
    runs = {"quickstart.py": ["--timesteps", "400"], "custom_env.py": ["--timesteps", "400"],
            "train_other_algo_in_dream.py": ["--timesteps", "400", "--dream-timesteps", "256"],
            "compare_with_trpo.py": ["--timesteps", "400", "--seeds", "0", "--n-points", "1"]}  # fmt: skip
    assert set(runs) == {p.name for p in work.glob("*.py")}
    for name, args in runs.items():
        result = subprocess.run([sys.executable, name, *args, "--tiny", *EVAL], cwd=work, env=env, capture_output=True,
                                text=True, timeout=180)  # fmt: skip
        assert result.returncode == 0, f"{name}:\n{result.stderr[-3000:]}"
        assert "after 400 real" in result.stdout or "real-env return" in result.stdout, name


def test_git_commit_marks_changed_code_not_results(tmp_path):
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(tmp_path), *args], capture_output=True, text=True, check=True).stdout.strip()

    assert git_commit(tmp_path) is None  # not a checkout
    git("init", "-q")
    (tmp_path / "sb3_mi").mkdir()
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    (tmp_path / "sb3_mi" / "agent.py").write_text("x = 1\n")
    (tmp_path / "benchmarks" / "speed.py").write_text("y = 1\n")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    head = git("rev-parse", "--short", "HEAD")
    assert git_commit(tmp_path) == head
    (tmp_path / "benchmarks" / "results" / "run.jsonl").write_text("{}\n")  # a benchmark appending its rows
    assert git_commit(tmp_path) == head
    (tmp_path / "benchmarks" / "speed.py").write_text("y = 2\n")
    assert git_commit(tmp_path) == f"{head}-dirty"
    git("checkout", "-q", "--", "benchmarks/speed.py")
    (tmp_path / "sb3_mi" / "new.py").write_text("z = 1\n")  # untracked code counts too
    assert git_commit(tmp_path) == f"{head}-dirty"
