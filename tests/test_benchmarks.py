"""The benchmark scripts run to completion at a tiny budget (their numbers are measured in benchmarks/, not here)."""

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import sb3_mi

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "n_real_steps=100",
    "n_transition=2",
    "n_policy=1",
    "n_steps=16",
    "n_dream_envs=2",
    "policy_kwargs=dict(net_arch=[16])",
]


def run(script: str, *args: str, cwd: Path) -> str:
    result = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args], cwd=cwd, capture_output=True, text=True, timeout=240
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


def test_speed(tmp_path):
    out = tmp_path / "speed.jsonl"
    run("speed.py", "--env", "Pendulum-v1", "--timesteps", "200", "--out", str(out), "--hyperparams", *TINY, cwd=tmp_path)
    row = json.loads(out.read_text().splitlines()[-1])
    assert row["real_steps"] == 200 and set(row["dream_steps_per_s"]) == {"1", "16", "256"}
    assert set(row["split_s"]) == {"real_collection", "model_imitation", "dream_policy"}


def test_speed_of_the_ensemble(tmp_path):
    out = tmp_path / "speed.jsonl"
    args = ["--env", "Pendulum-v1", "--ensemble", "1", "3", "--per-member-critic", "--out", str(out)]
    run("speed.py", *args, "--hyperparams", *TINY, cwd=tmp_path)
    row = json.loads(out.read_text().splitlines()[-1])
    assert set(row["ensemble"]) == {"1", "3"} and set(row["ensemble"]["3"]["dream_steps_per_s"]) == {"16", "256"}
    assert row["ensemble"]["3"]["model_update_ms"] > 0 and "update_vs_k_single" in row["ensemble"]["3"]
    key = "model_update_ms_per_member_critic"
    assert row["ensemble"]["3"][key] > 0 and key not in row["ensemble"]["1"]


def test_model_error(tmp_path):
    out, png = tmp_path / "model_error.jsonl", tmp_path / "error.png"
    args = ["--env", "Pendulum-v1", "--timesteps", "200", "--held-out-steps", "300", "--max-k", "10"]
    run("model_error.py", *args, "--out", str(out), "--plot", str(png), "--hyperparams", *TINY, cwd=tmp_path)
    row = json.loads(out.read_text())
    assert set(row["models"]) == {"wgan", "l2", "l2_same_data"}
    for loss in row["models"]:
        errors = row["models"][loss]["k_step_error"]
        assert len(errors) == 10 and all(e >= 0 for e in errors)
        assert row["models"][loss]["w1_independent_critic"] >= -0.05
    assert png.stat().st_size > 1000


def tiny_checkpoint(tmp_path: Path, env_id: str = "InvertedPendulum-v5", **kwargs: Any) -> Path:
    """:return: The path (without suffix) of a tiny MIAgent zip (MIAgent keywords ``kwargs``) and its real data"""
    from conftest import TINY as AGENT_TINY

    from sb3_mi import MIAgent

    agent = MIAgent("MlpPolicy", env_id, seed=0, **AGENT_TINY, **kwargs).learn(200)
    agent.save(tmp_path / "ckpt.zip")
    agent.save_replay_buffer(tmp_path / "ckpt.real.pkl")
    return tmp_path / "ckpt"


def test_a_checkpoints_trpo_keywords_reach_the_dreams_trpo(tmp_path):
    """load_checkpoint(gamma=...): the dream's TRPO (and its rollout buffer) discounts by it, the other keywords kept."""
    import argparse

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from dream_gap import load_checkpoint

    args = argparse.Namespace(checkpoint=str(tiny_checkpoint(tmp_path, "Pendulum-v1")), env="Pendulum-v1", seed=0)
    saved = load_checkpoint(args)
    agent = load_checkpoint(args, gamma=0.9, n_transition=0)
    assert agent.trpo.gamma == agent.trpo.rollout_buffer.gamma == 0.9 and saved.trpo.gamma == 0.99
    assert agent.n_transition == 0 and agent.trpo_kwargs == {**saved.trpo_kwargs, "gamma": 0.9}


def test_dream_gap(tmp_path):
    tiny_checkpoint(tmp_path)
    out = tmp_path / "gap.jsonl"
    args = ["--checkpoint", str(tmp_path / "ckpt"), "--env", "InvertedPendulum-v5", "--horizons", "5", "10"]
    stdout = run("dream_gap.py", *args, "--n-starts", "4", "--out", str(out), cwd=tmp_path)
    row = json.loads(out.read_text())
    assert row["real_steps"] == 200 and set(row["horizons"]) == {"5", "10"} and "H=   5" in stdout
    for result in row["horizons"].values():  # InvertedPendulum: 1 a step until the pole falls, in both worlds
        assert 0 < result["real_mean"] <= 10 and 0 < result["dream_mean"] <= 10


def test_dream_gap_on_pendulum_from_initial_states_with_a_plot(tmp_path):
    tiny_checkpoint(tmp_path, "Pendulum-v1", project_states=True)
    out, plot = tmp_path / "gap.jsonl", tmp_path / "gap.png"
    args = ["--checkpoint", str(tmp_path / "ckpt"), "--env", "Pendulum-v1", "--horizons", "20", "--initial-states"]
    run("dream_gap.py", *args, "--n-starts", "3", "--out", str(out), "--plot", str(plot), cwd=tmp_path)
    row = json.loads(out.read_text())
    assert row["initial_states"] and row["project_states"] and plot.stat().st_size > 10_000
    result = row["horizons"]["20"]  # Pendulum's reward is at most 0 a step, and at least -16.3
    assert -16.3 * 20 <= result["real_mean"] <= 0 and -16.3 * 20 <= result["dream_mean"] <= 0


def test_dream_policy(tmp_path):
    tiny_checkpoint(tmp_path, "Pendulum-v1")
    out = tmp_path / "policy.jsonl"
    args = ["--checkpoint", str(tmp_path / "ckpt"), "--env", "Pendulum-v1", "--project", "on", "--n-eval-episodes", "1"]
    png = tmp_path / "policy.png"
    args += ["--hyperparams", "own.target_kl=0.005"]  # the own inner TRPO's trust region; the new policies keep theirs
    run("dream_policy.py", *args, "--steps", "64", "--every", "32", "--out", str(out), "--plot", str(png), cwd=tmp_path)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [row["policy"] for row in rows] == ["own", "fresh", "zoo"] and all(row["project_states"] for row in rows)
    assert [row["hyperparams"] for row in rows] == [{"target_kl": 0.005}, {}, {}]
    assert png.stat().st_size > 1000
    assert [len(row["curve"]) for row in rows] == [3, 2, 2]  # own: also its return as saved
    for row in rows:  # Pendulum's reward is at most 0 a step, and at least -16.3 (200 steps an episode)
        assert all(-16.3 * 200 <= point["real"] <= 0 for point in row["curve"])


def test_dream_policy_in_another_dream(tmp_path):
    tiny_checkpoint(tmp_path, "Pendulum-v1", n_models=2)  # an ensemble, saved with 50-step dream episodes
    out = tmp_path / "policy.jsonl"
    args = ["--checkpoint", str(tmp_path / "ckpt"), "--env", "Pendulum-v1", "--policies", "fresh", "sac"]
    args += ["--n-eval-episodes", "1", "--hyperparams", "sac.learning_starts=16", "sac.batch_size=8", "sac.gradient_steps=2"]
    args += ["--steps", "64", "--every", "32", "--dream", "dream_horizon=8", "disagreement_penalty=0.5"]
    run("dream_policy.py", *args, "--out", str(out), cwd=tmp_path)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [row["policy"] for row in rows] == ["fresh", "sac"] and rows[1]["hyperparams"]["gradient_steps"] == 2
    for row in rows:
        assert row["dream"] == {"dream_horizon": 8, "disagreement_penalty": 0.5}
        # 32 steps of each of the 4 dream envs a point: only 8-step episodes end there (the saved 50-step ones could not)
        assert all(point["dream"] is not None and point["dream"] <= 0 for point in row["curve"])
    typo = [sys.executable, str(ROOT / "benchmarks" / "dream_policy.py"), *args[:-1], "dream_horizn=8"]
    result = subprocess.run(typo, cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert result.returncode != 0 and "not MIAgent keywords: dream_horizn" in result.stderr
    typo = [sys.executable, str(ROOT / "benchmarks" / "dream_policy.py"), *args[:4], "--policies", "own"]
    result = subprocess.run([*typo, "--hyperparams", "own.target_kll=0.1"], cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode != 0 and "has no attribute 'target_kll'" in result.stderr


def test_dream_training_keeps_copies_along_one_training_and_scores_each(tmp_path):
    tiny_checkpoint(tmp_path, "Pendulum-v1")
    out, png = tmp_path / "training.jsonl", tmp_path / "training.png"
    args = ["--checkpoint", str(tmp_path / "ckpt"), "--env", "Pendulum-v1", "--n-eval-episodes", "1", "--every", "1"]
    args += ["--train-seeds", "1", "2", "--set", "n_epochs=2", "n_transition=0", "--trpo", "target_kl=0.005"]
    stdout = run("dream_training.py", *args, "--dream-starts", "2", "--out", str(out), "--plot", str(png), cwd=tmp_path)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [row["train_seed"] for row in rows] == [1, 2] and png.stat().st_size > 1000
    for row in rows:  # 2 epochs of the tiny n_policy=2: a copy after each of the 4 TRPO iterations, and the start
        assert row["real_steps"] == 200 and row["set"] == {"n_epochs": 2, "n_transition": 0} and row["epoch_resets"]
        assert [point["iterations"] for point in row["curve"]] == [0, 1, 2, 3, 4] and row["trpo"] == {"target_kl": 0.005}
        assert all(-16.3 * 200 <= point["real"] <= 0 for point in row["curve"])  # Pendulum's bounds, 200 steps
        assert all(-16.3 * 200 <= point["dream"] <= 0 for point in row["curve"])  # 2 dream episodes of 200 steps
    assert rows[0]["curve"][0]["real"] == rows[1]["curve"][0]["real"]  # the saved policy, on the same evaluation episodes
    assert rows[0]["curve"][1:] != rows[1]["curve"][1:] and "4 TRPO iterations" in stdout  # two trainings of their own
    typo = [sys.executable, str(ROOT / "benchmarks" / "dream_training.py"), *args[:4], "--trpo", "target_kll=0.1"]
    result = subprocess.run(typo, cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert result.returncode != 0 and "the inner TRPO has no attribute 'target_kll'" in result.stderr
    png.unlink()
    run("dream_training.py", *args[:4], "--train-seeds", "--out", str(out), "--plot", str(png), cwd=tmp_path)  # only the plot
    assert png.stat().st_size > 1000 and len(out.read_text().splitlines()) == 2


def test_gradient_noise(tmp_path):
    out = tmp_path / "noise.jsonl"
    run("gradient_noise.py", "--checkpoint", str(tiny_checkpoint(tmp_path)), "--env", "InvertedPendulum-v5",
        "--n-batches", "3", "--out", str(out), cwd=tmp_path)  # fmt: skip
    row = json.loads(out.read_text())
    assert row["ppo_grad_norm"] > 0 and row["l2_grad_norm"] > 0 and len(row["ppo_l2_cosine_same_batch"]) == 3
    assert -1 <= row["ppo_cosine_between_batches"] <= 1 and row["l2_cosine_between_batches"] > 0.5  # l2: a steady pull


def test_disagreement(tmp_path):
    out, png = tmp_path / "disagreement.jsonl", tmp_path / "disagreement.png"
    run("disagreement.py", "--checkpoint", str(tiny_checkpoint(tmp_path)), "--env", "InvertedPendulum-v5",
        "--n-models", "3", "--fit-steps", "20", "--out", str(out), "--plot", str(png), cwd=tmp_path)  # fmt: skip
    row = json.loads(out.read_text())
    per_step = row["per_step"]
    assert row["episode_length"] == len(per_step["disagreement"]) == len(per_step["model_error"]) > 0
    assert all(d > 0 for d in per_step["disagreement"]) and row["disagreement_on_data"]["0.99"] > 0 and png.is_file()


def test_robustness(tmp_path):
    out = tmp_path / "robustness.jsonl"
    stdout = run("robustness.py", "--envs", "Pendulum-v1", "--tiny", "--timesteps", "400", "--out", str(out), cwd=tmp_path)
    row = json.loads(out.read_text())
    assert row["finished"] and row["real_steps"] == 400 and row["model_rollbacks"] == 0 and row["final_return"] < 0
    assert f"| Pendulum-v1 | 0 | {sb3_mi.__version__}" in stdout and "| yes | 0 / 0 | - |" in stdout
    # run again: skipped, as this version already ran it; a row of an older version does not count
    old = {**row, "versions": {**row["versions"], "sb3-mi": "0.0.1"}, "env": "MountainCarContinuous-v0"}
    out.write_text(out.read_text() + json.dumps(old) + "\n")
    args = ["--envs", "Pendulum-v1", "MountainCarContinuous-v0", "--tiny", "--timesteps", "400", "--out", str(out)]
    stdout = run("robustness.py", *args, cwd=tmp_path)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [(r["env"], r["versions"]["sb3-mi"]) for r in rows] == [
        ("Pendulum-v1", sb3_mi.__version__), ("MountainCarContinuous-v0", "0.0.1"),
        ("MountainCarContinuous-v0", sb3_mi.__version__),
    ]  # fmt: skip


def test_diagnose(tmp_path):
    out, png = tmp_path / "diagnose.jsonl", tmp_path / "diagnose.png"
    hyper = [*TINY, "n_l2_steps=5", "n_dream_envs=4"]
    args = ["--env", "InvertedPendulum-v5", "--timesteps", "300", "--gap-starts", "2", "--out", str(out), "--plot", str(png)]
    run("diagnose.py", *args, "--hyperparams", *hyper, cwd=tmp_path)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["generation"] for r in rows] == [0, 1, 2]
    assert all(k in rows[-1] for k in ("model_err_fresh_1", "model_err_fitted_k", "gap_dream", "ppo_grad_share"))
    assert png.stat().st_size > 1000


def test_a_killed_lever_screen_leaves_no_worker_running(tmp_path):
    """The screen's pool, with exit_with_parent as its initializer: a worker whose command is killed (SIGKILL, no
    clean-up in the command) ends itself within a few polls instead of running on."""
    import os
    import signal
    import time

    command = f"""
import os, sys, time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
sys.path.insert(0, {str(ROOT / "benchmarks")!r})
from lever_screen import exit_with_parent
def job(path):
    open(path, "w").write(str(os.getpid()))
    time.sleep(120)
if __name__ == "__main__":
    pool = ProcessPoolExecutor(1, mp_context=get_context("spawn"), initializer=exit_with_parent, initargs=(os.getpid(), 0.2))
    pool.submit(job, {str(tmp_path / "worker")!r})
    time.sleep(120)
"""
    script = tmp_path / "screen.py"
    script.write_text(command)
    parent = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path)
    try:
        for _ in range(600):  # the worker has started its job
            if (tmp_path / "worker").exists() and (tmp_path / "worker").read_text():
                break
            time.sleep(0.1)
        worker = int((tmp_path / "worker").read_text())
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        for _ in range(100):
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                return
            time.sleep(0.1)
        os.kill(worker, signal.SIGKILL)
        pytest.fail("the worker went on running 10 s after its command was killed")
    finally:
        parent.kill()


def test_lever_screen_runs_each_lever_beside_the_entry_once(tmp_path):
    args = ["--envs", "Pendulum-v1", "--levers", "l2_queue", "--seeds", "0", "--budgets", "200", "400", "--tiny"]
    args += ["--out-dir", str(tmp_path / "screen"), "--gap-args=--horizons 5 --n-starts 3"]
    stdout = run("lever_screen.py", *args, cwd=tmp_path)
    assert "done: Pendulum-v1 entry 0" in stdout and "done: Pendulum-v1 l2_queue 0" in stdout
    for lever in ("entry", "l2_queue"):
        rows = [json.loads(line) for line in (tmp_path / "screen" / "Pendulum-v1" / f"{lever}.jsonl").read_text().splitlines()]
        assert [row["budget"] for row in rows] == [200, 400]
    assert rows[0]["hyperparameters"]["l2_data"] == "queue"
    assert list((tmp_path / "screen" / "tb" / "l2_queue" / "Pendulum-v1" / "mi_seed0_0").glob("events.*"))
    assert "| l2_queue |" in stdout and "each algorithm minus entry" in stdout and "dream gap" in stdout
    run("lever_screen.py", *args, cwd=tmp_path)  # everything is done: nothing runs again, no gap is measured twice
    assert len((tmp_path / "screen" / "dream_gap.jsonl").read_text().splitlines()) == 2
    stdout = run("lever_screen.py", *args, "--report", "--plot", str(tmp_path / "plots"), cwd=tmp_path)
    assert "Pendulum-v1 l2_queue: per seed" in stdout and (tmp_path / "plots" / "Pendulum-v1_screen.png").stat().st_size > 1000
    stdout = run("lever_screen.py", *["entry" if a == "l2_queue" else a for a in args], "--report", cwd=tmp_path)
    assert "| entry |" in stdout and "l2_queue" not in stdout  # the tables, the dream gap's too, hold the levers asked for
    longer = [*args[: args.index("--budgets") + 1], "200", "400", "600", *args[args.index("--tiny") :]]
    stdout = run("lever_screen.py", *longer, "--no-entry", cwd=tmp_path)  # the lever goes on to 600, the entry does not
    assert "done: Pendulum-v1 l2_queue 0" in stdout and "done: Pendulum-v1 entry" not in stdout
    for lever, budgets in (("entry", [200, 400]), ("l2_queue", [200, 400, 600])):
        rows = [json.loads(line) for line in (tmp_path / "screen" / "Pendulum-v1" / f"{lever}.jsonl").read_text().splitlines()]
        assert [row["budget"] for row in rows] == budgets


def test_every_lever_is_made_of_miagent_keywords():
    import inspect

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from lever_screen import LEVERS, lever_overrides

    keywords = set(inspect.signature(sb3_mi.MIAgent.__init__).parameters)
    for lever in LEVERS:  # a misspelt key would fail an hour-long run at its start, or a value a screen's first minute
        overrides = lever_overrides(lever)
        assert set(overrides) <= keywords, lever
        sb3_mi.MIAgent("MlpPolicy", "Pendulum-v1", **overrides)


def test_generation_returns_count_the_episodes_that_began_and_ended_in_a_generation(tmp_path):
    import torch as th

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from generation_returns import generation_returns

    from sb3_mi.data import Generation, RealTransitions, steps_to_end

    def chunk(index: int, starts: list[bool], ends: list[bool], terminated: list[bool]) -> Generation:
        n = len(starts)
        rewards = th.arange(1.0, n + 1) * 10**index  # 1, 2, 3, ... in the first chunk, 10, 20, ... in the second
        obs = th.zeros(n, 3)
        return Generation(index, obs, th.zeros(n, 1), rewards, obs, th.tensor(terminated),
                          th.as_tensor(steps_to_end(np.array(ends))), th.tensor(starts))  # fmt: skip

    data = RealTransitions()
    # steps 0-1 end an episode begun before (left out), 2-4 a whole one at the time limit of 3, 5-6 cut by the chunk
    data.append(chunk(0, [0, 0, 1, 0, 0, 1, 0], [0, 1, 0, 0, 1, 0, 1], [0] * 7))
    # a terminated episode of 2 steps, then one of 3 at the time limit
    data.append(chunk(1, [1, 0, 1, 0, 0], [0, 1, 0, 0, 1], [0, 1, 0, 0, 0]))
    assert generation_returns(data, max_episode_steps=3) == [[3.0 + 4.0 + 5.0], [10.0 + 20.0, 30.0 + 40.0 + 50.0]]
    assert generation_returns(data, max_episode_steps=None) == [[], [30.0]]
    # real_candidates on several envs: the acting policy changes after step 1 of a 3-step episode (its stretch ends
    # there, the state goes on), then a second env's block begins mid-episode (its first state another one)
    obs, next_obs = th.tensor([[0.0], [1.0], [2.0], [7.0], [8.0]]), th.tensor([[1.0], [2.0], [3.0], [8.0], [9.0]])
    ends = th.as_tensor(steps_to_end(np.array([0, 1, 1, 0, 1])))
    changed = Generation(2, obs, th.zeros(5, 1), th.ones(5), next_obs, th.zeros(5, dtype=th.bool), ends,
                         th.tensor([1, 0, 0, 0, 0], dtype=th.bool))  # fmt: skip
    data.append(changed)
    assert generation_returns(data, max_episode_steps=3)[-1] == [3.0]


def test_generation_returns_replot_stored_rows_by_their_first_episodes(tmp_path, capsys):
    """--rows reads a checkpoint's returns from an earlier --out row; --first-episodes 1 averages each generation's
    first whole episode alone (a generation without one is left out)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from generation_returns import main
    from report import append_row

    rows = tmp_path / "rows.jsonl"
    append_row(
        rows,
        {"env": "Pendulum-v1", "checkpoint": "ckpt/a", "real_steps": [200, 400, 600], "returns": [[-5.0, -1.0], [], [-2.0]]},
    )
    stored = ["--env", "Pendulum-v1", "--rows", str(rows), "--checkpoints"]
    main([*stored, "ckpt/a", "--first-episodes", "1", "--plot", str(tmp_path / "p.png")])
    assert "ckpt/a: -5 -2" in capsys.readouterr().out and (tmp_path / "p.png").is_file()
    main([*stored, "ckpt/a"])
    assert "ckpt/a: -3 -2" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no row of Pendulum-v1"):
        main([*stored, "ckpt/b"])
    for extra in (["--first-episodes", "0"], ["--out", str(rows)]):  # argparse's error: exit status 2
        with pytest.raises(SystemExit, match="2"):
            main([*stored, "ckpt/a", *extra])


def test_generation_returns_of_a_checkpoint(tmp_path):
    tiny_checkpoint(tmp_path, "Pendulum-v1")
    out, png = tmp_path / "returns.jsonl", tmp_path / "returns.png"
    args = ["--env", "Pendulum-v1", "--checkpoints", str(tmp_path / "ckpt"), "--out", str(out), "--plot", str(png)]
    stdout = run("generation_returns.py", *args, cwd=tmp_path)
    row = json.loads(out.read_text())
    assert row["real_steps"] == [200] and len(row["returns"][0]) == 1 and "ckpt: " in stdout  # one 200-step episode
    assert -16.3 * 200 <= row["returns"][0][0] <= 0 and png.stat().st_size > 10_000


def test_reference_policy_evaluates_the_kept_policies_beside_the_final_one(tmp_path):
    tiny_checkpoint(tmp_path, real_revert_tolerance=0.1)  # one generation: its collecting policy is the reference
    out = tmp_path / "reference.jsonl"
    args = ["--checkpoint", str(tmp_path / "ckpt"), "--env", "InvertedPendulum-v5", "--n-eval-episodes", "2"]
    stdout = run("reference_policy.py", *args, "--out", str(out), cwd=tmp_path)
    row = json.loads(out.read_text())
    assert row["real_steps"] == 200 and row["reverts"] == 0 and "its reference" in stdout
    assert 0 < row["final_mean"] <= 1000 and 0 < row["reference_mean"] <= 1000 and row["reference_score"] > 0
    from sb3_mi import MIAgent
    from sb3_mi.policies import policy_state

    agent = MIAgent.load(tmp_path / "ckpt.zip")
    agent.real_reference, agent.real_champion = None, policy_state(agent.policy)  # real_champion_at's, the policy itself
    agent.save(tmp_path / "ckpt.zip")
    stdout = run("reference_policy.py", *args, "--out", str(out), cwd=tmp_path)
    row = json.loads(out.read_text().splitlines()[-1])
    assert "its champion" in stdout and "reference_mean" not in row and "line_mean" not in row
    assert row["champion_mean"] == row["final_mean"] and row["champion_chosen"] == 0
    agent.real_champion = None  # as without either option
    agent.save(tmp_path / "ckpt.zip")
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "reference_policy.py"), *args], capture_output=True)
    assert result.returncode != 0 and b"real_revert_tolerance" in result.stderr and b"real_champion_at" in result.stderr


def test_flips_counts_the_steps_the_cheetah_spent_on_its_back(tmp_path):
    import torch as th

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from flips import flipped_share

    from sb3_mi.data import Generation, RealTransitions, steps_to_end

    obs = th.zeros(4, 17)
    obs[:, 1] = th.tensor([0.1, 2.0, -3.0, 1.5])  # the pitch: upright, on its back either way, upright
    obs[:, 8] = th.tensor([1.0, 2.0, 3.0, 6.0])  # the forward velocity
    data = RealTransitions()
    data.append(Generation(0, obs, th.zeros(4, 6), th.zeros(4), obs, th.zeros(4, dtype=th.bool),
                           th.as_tensor(steps_to_end(np.array([0, 0, 0, 1]))), th.tensor([1, 0, 0, 0]).bool()))  # fmt: skip
    assert flipped_share(data) == [(0.5, 3.0)]
    pendulum = RealTransitions()
    pendulum.append(Generation(0, obs[:, :3], th.zeros(4, 1), th.zeros(4), obs[:, :3], th.zeros(4, dtype=th.bool),
                               th.as_tensor(steps_to_end(np.array([0, 0, 0, 1])))))  # fmt: skip
    with pytest.raises(ValueError, match="17 dimensions"):
        flipped_share(pendulum)
    tiny_checkpoint(tmp_path, "HalfCheetah-v5")
    out = tmp_path / "flips.jsonl"
    stdout = run("flips.py", "--checkpoints", str(tmp_path / "ckpt"), "--out", str(out), "--episodes", "1", cwd=tmp_path)
    row = json.loads(out.read_text())
    assert row["real_steps"] == 200 and len(row["flipped"]) == len(row["forward_velocity"]) == 1 and "ckpt (200" in stdout
    assert 0 <= row["policy_flipped"] <= 1 and "its deterministic policy, 1 episodes" in stdout


def test_falls_distance_to_data_is_in_data_stds():
    import torch as th

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from falls import distance_to_data

    class Agent:  # real data (0, 0), (2, 0), (0, 4): mean (2/3, 4/3), std (1.155, 2.309)
        class real_data:
            @staticmethod
            def all_obs() -> th.Tensor:
                return th.tensor([[0.0, 0.0], [2.0, 0.0], [0.0, 4.0]])

    distances = distance_to_data(Agent(), np.array([[0.0, 0.0], [2.0, 2.0], [4.0, 0.0]]))
    std = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 4.0]]).std(axis=0, ddof=1)
    assert np.allclose(distances, [0.0, 2.0 / std[1], 2.0 / std[0]])


def test_one_step_error_is_the_mean_prediction_error_in_state_stds():
    import torch as th

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from dream_gap import one_step_error

    class Transition:  # predicts s + a; the state's stds are (2, 0.5)
        obs_normalizer = type("Normalizer", (), {"std": th.tensor([2.0, 0.5], dtype=th.float64)})

        @staticmethod
        def predict_mean(obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
            return obs + actions

    obs, actions, next_obs = np.zeros((2, 2)), np.array([[1.0, 1.0], [0.0, 0.0]]), np.array([[0.0, 2.0], [1.0, 0.0]])
    errors = one_step_error(Transition(), obs, actions, next_obs)  # |(1, 1) - (0, 2)| and |(0, 0) - (1, 0)|, over the stds
    assert np.allclose(errors.numpy(), [[0.5, 2.0], [0.5, 0.0]])


def test_real_episode_keeps_the_first_state_and_stops_at_max_steps():
    import gymnasium as gym

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from dream_gap import real_episode

    class Agent:  # pushes the cart hard right: InvertedPendulum-v5's pole falls within a few steps
        @staticmethod
        def predict(obs: np.ndarray, deterministic: bool) -> tuple[np.ndarray, None]:
            assert deterministic
            return np.array([3.0], dtype=np.float32), None

    env = gym.make("InvertedPendulum-v5")
    states, actions, rewards, terminated = real_episode(Agent(), env, seed=3)
    first, _ = env.reset(seed=3)
    assert terminated and len(states) == len(actions) + 1 == len(rewards) + 1 < 1000 and np.array_equal(states[0], first)
    assert rewards == [1.0] * (len(rewards) - 1) + [0.0]  # InvertedPendulum-v5 pays 1 a step, 0 on the step it falls
    states, actions, rewards, terminated = real_episode(Agent(), gym.make("Pendulum-v1"), seed=3, max_steps=7)
    assert not terminated and states.shape == (8, 3) and actions.shape == (7, 1) and len(rewards) == 7


def test_falls_onset_error_compares_the_last_steps_with_the_ones_before():
    import torch as th

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from falls import onset_error

    errors = th.tensor([[0.1, 0.2], [0.1, 0.0], [0.3, 0.1], [0.5, 0.1]])  # the last 2 steps: dimension 0 errs most
    result = onset_error(errors, window=2)
    assert (
        result["onset_worst_dim"] == 0 and np.isclose(result["onset_error"], 0.25) and np.isclose(result["before_error"], 0.1)
    )
    assert np.isclose(result["onset_worst_dim_error"], 0.4) and np.isclose(result["before_worst_dim_error"], 0.1)


def test_falls_sets_the_dream_end_beside_the_real_one(tmp_path):
    tiny_checkpoint(tmp_path)
    out = tmp_path / "falls.jsonl"
    args = ["--checkpoint", str(tmp_path / "ckpt"), "--env", "InvertedPendulum-v5", "--episodes", "2", "--every", "2"]
    stdout = run(
        "falls.py",
        *args,
        "--max-steps",
        "50",
        "--refit-steps",
        "5",
        "--out",
        str(out),
        "--plot",
        str(tmp_path / "falls.png"),
        cwd=tmp_path,
    )
    row = json.loads(out.read_text())
    assert row["real_steps"] == 200 and len(row["episodes"]) == 2 and "episode 1:" in stdout
    for episode in row["episodes"]:  # a tiny policy drops the pole within 1000 steps: every start has a real end
        assert episode["terminated"] and episode["starts"] == list(range(0, episode["length"], 2))
        assert episode["real"] == [episode["length"] - t for t in episode["starts"]]
        assert episode["real_off_data"] >= 0 and episode["dream_off_data"] >= 0
        assert all(d is None or 1 <= d <= 50 for d in episode["dream"])
        assert len(episode["one_step_error"]) == episode["length"] and min(episode["one_step_error"]) >= 0
        if episode["length"] > 2:  # the model's one-step error over the last 2 steps beside the steps before
            assert episode["onset_error"] >= 0 and episode["before_error"] >= 0 and 0 <= episode["onset_worst_dim"] < 4
            assert episode["onset_worst_dim_error"] >= episode["onset_error"]
            assert episode["refit_onset_error"] >= 0 and episode["refit_before_error"] >= 0
    assert row["missed"] == sum(d is None for episode in row["episodes"] for d in episode["dream"])
    assert (tmp_path / "falls.png").stat().st_size > 0


def test_reward_terms_add_up_to_the_return(tmp_path):
    ckpt = tiny_checkpoint(tmp_path, "Hopper-v5")
    shutil.copy(ckpt.with_suffix(".zip"), tmp_path / "Hopper-v5_mi_0.zip")  # the seed is the name's last number
    out = tmp_path / "terms.jsonl"
    args = ["--env", "Hopper-v5", "--checkpoints", str(tmp_path / "Hopper-v5_mi_0"), "--episodes", "2", "--out", str(out)]
    stdout = run("reward_terms.py", *args, cwd=tmp_path)
    row = json.loads(out.read_text())
    assert row["real_steps"] == 200 and len(row["episodes"]) == 2 and "Hopper-v5_mi_0 at 200 real steps" in stdout
    for episode in row["episodes"]:  # Hopper-v5 pays its forward velocity plus a healthy reward, minus a control cost
        terms = {key: value for key, value in episode.items() if key.startswith("reward_")}
        assert set(terms) == {"reward_forward", "reward_ctrl", "reward_survive"} and terms["reward_ctrl"] <= 0
        assert np.isclose(sum(terms.values()), episode["episode_return"], atol=1e-3) and np.isfinite(episode["distance"])
        # Hopper-v5 pays 1 a healthy step: every step but the one it falls on, if it falls
        assert terms["reward_survive"] in (episode["length"], episode["length"] - 1)


def test_checkpoint_benchmarks_make_the_real_env_of_the_entry():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from dream_gap import real_env

    # mi.yml's Ant-v5 entry observes 27 dims without the contact forces (gymnasium's default is 105); Hopper as made
    assert real_env("Ant-v5").observation_space.shape == (27,) and real_env("Hopper-v5").observation_space.shape == (11,)


def test_stochastic_policy_samples_gsde_noise_as_the_real_collection_does(tmp_path):
    tiny_checkpoint(tmp_path, use_sde=True, sde_sample_freq=4)
    out = tmp_path / "stochastic.jsonl"
    args = ["--checkpoint", str(tmp_path / "ckpt"), "--env", "InvertedPendulum-v5", "--n-eval-episodes", "2"]
    stdout = run("stochastic_policy.py", *args, "--out", str(out), cwd=tmp_path)
    row = json.loads(out.read_text())
    assert row["real_steps"] == 200 and row["use_sde"] and "collector_1 policy, stochastic" in stdout
    assert "collector_2" not in row  # one collection of 200 steps: one policy in the queue
    for policy in ("final", "collector_1"):
        for name in ("deterministic", "stochastic"):  # InvertedPendulum-v5: 1 a step until the pole falls, 0 on the fall
            result = row[policy][name]
            assert result["returns"] == [n - 1.0 for n in result["lengths"]] and len(result["lengths"]) == 2
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from stochastic_policy import episodes

    from sb3_mi import MIAgent
    from sb3_mi.settings import load_hyperparams

    agent, resets = MIAgent.load(tmp_path / "ckpt.zip"), []
    reset_noise = agent.policy.reset_noise
    agent.policy.reset_noise = lambda n_envs=1: (resets.append(n_envs), reset_noise(n_envs))  # type: ignore[method-assign]
    eval_env = load_hyperparams("InvertedPendulum-v5", "mi").make_env(0, eval_env=True)
    _, lengths = episodes(agent, eval_env, 0, 2, deterministic=False)
    # a matrix before the first step, at every 4th step of an episode and after each episode's end
    assert len(resets) == 1 + sum(n // 4 for n in lengths) - sum(n % 4 == 0 for n in lengths) + len(lengths)


def test_lever_screen_forks_a_lever_from_another_levers_checkpoint(tmp_path):
    screen = tmp_path / "screen"
    args = ["--envs", "Pendulum-v1", "--seeds", "0", "--budgets", "200", "400", "--tiny", "--out-dir", str(screen)]
    args += ["--gap-args=--horizons 5 --n-starts 3"]
    run("lever_screen.py", "--levers", "entry", *args, cwd=tmp_path)
    kept = screen / "Pendulum-v1" / "ckpt" / "entry" / "at"
    assert json.loads((kept / "200" / "Pendulum-v1_mi_0.json").read_text())["budget"] == 200  # each budget's, kept
    stdout = run("lever_screen.py", "--levers", "l2_queue", "--fork", "entry@200", *args, cwd=tmp_path)
    assert "done: Pendulum-v1 l2_queue 0" in stdout and "done: Pendulum-v1 entry" not in stdout
    (row,) = [json.loads(line) for line in (screen / "Pendulum-v1" / "l2_queue.jsonl").read_text().splitlines()]
    assert row["budget"] == 400 and row["real_steps"] == 400 and row["forked_from"].endswith("Pendulum-v1_mi_0@200")
    assert row["hyperparameters"]["l2_data"] == "queue"
    agent = sb3_mi.MIAgent.load(screen / "Pendulum-v1" / "ckpt" / "l2_queue" / "Pendulum-v1_mi_0.zip")
    assert agent.l2_data == "queue" and agent.num_timesteps == 400  # the entry's first 200 steps, then the lever's settings
    refused = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "lever_screen.py"), "--levers", "sde_4000", "--fork", "entry@200", *args],
        cwd=tmp_path, capture_output=True, text=True,
    )  # fmt: skip
    assert refused.returncode != 0 and "use_sde" in refused.stderr and "run the lever whole" in refused.stderr


def test_fork_keywords_are_the_levers_differences():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from lever_screen import fork_keywords

    source = {"gamma": 0.999, "n_real_steps": 4000, "n_timesteps": 100000}
    target = {"gamma_schedule": {"50000": 0.999}, "n_real_steps": 4000, "n_timesteps": 200000}
    keywords = fork_keywords(source, target, {"gamma_schedule": {50000: 0.999}})
    assert keywords == {"gamma": 0.99, "gamma_schedule": {50000: 0.999}}  # a key left out: MIAgent's default
