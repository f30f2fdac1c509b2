"""The rl-zoo3 bridge: `python -m sb3_mi.zoo train/enjoy` as subprocesses, tuning, and the packaged configs."""

import argparse
import os
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
import yaml

from sb3_mi import MIAgent, zoo
from sb3_mi.zoo import HYPERPARAMS_DIR, resolve_train_args

ROOT = Path(__file__).resolve().parents[1]
MI_YML = HYPERPARAMS_DIR / "mi.yml"

# Tiny MI: one generation of 200 real steps, a few model and TRPO updates, small networks
TINY_MI = [
    "n_real_steps:200",
    "n_transition:2",
    "n_policy:1",
    "n_steps:32",
    "batch_size:32",
    "n_critic_updates:1",
    "n_dream_envs:4",
    "dream_horizon:50",
    "model_batch_size:16",
    "horizon:5",
    "policy_kwargs:dict(net_arch=[16])",
    "transition_kwargs:dict(net_arch=[32,32])",
    "critic_kwargs:dict(net_arch=[32])",
]

# The paper's appendix table (tab:hyper): N, eta, n_transition, n_policy, horizon, entropy regularization
PAPER_TABLE = {
    "Ant-v5": (5, 15, 200, 20, 20, 1e-5),
    "InvertedPendulum-v5": (1, 1, 100, 50, 15, 1e-5),
    "Hopper-v5": (10, 10, 100, 10, 10, 1e-3),
    "InvertedDoublePendulum-v5": (1, 5, 100, 50, 15, 1e-5),  # the paper's "Cartpole" column
    "Swimmer-v5": (2, 10, 50, 20, 15, 1e-7),
    "HalfCheetah-v5": (2, 10, 200, 20, 20, 1e-7),
    "Pendulum-v1": (5, 15, 100, 10, 20, 1e-5),
    "Reacher-v5": (1, 5, 100, 50, 15, 1e-5),
}
TABLE_KEYS = ("n_epochs", "eta", "n_transition", "n_policy", "horizon", "ent_coef")
# Entries for envs the paper has no column for, and the column each one takes (said beside the entry in mi.yml)
CHOSEN_COLUMNS = {"Walker2d-v5": "Hopper-v5"}
# Where mi.yml departs from the table on purpose, with the measurement written beside the entry
MEASURED_DEPARTURES = {("InvertedPendulum-v5", "eta"): 10.0}


def run_zoo(*args: str, cwd: Path, timeout: float = 170) -> subprocess.CompletedProcess:
    """Run ``python -m sb3_mi.zoo <args>`` and fail with its output if it fails."""
    pythonpath = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "PYTHONPATH": pythonpath, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "sb3_mi.zoo", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert result.returncode == 0, f"{args} failed:\n{result.stdout[-3000:]}\n{result.stderr[-5000:]}"
    return result


def load_yml(name: str) -> dict:
    with open(HYPERPARAMS_DIR / f"{name}.yml") as f:
        return yaml.safe_load(f)


def check_run_folder(folder: Path, algo: str, env_id: str) -> Path:
    """The files the zoo writes for any algorithm: model zip, monitor csv, saved config."""
    run = folder / algo / f"{env_id}_1"
    assert (run / f"{env_id}.zip").is_file()
    monitors = list(run.glob("*.monitor.csv"))
    assert monitors and all(len(m.read_text().splitlines()) >= 2 for m in monitors)
    assert (run / env_id / "config.yml").is_file() and (run / env_id / "args.yml").is_file()
    return run


def test_train_enjoy_trpo(tmp_path: Path) -> None:
    out = run_zoo(
        "train", "--algo", "trpo", "--env", "Pendulum-v1", "-n", "1024", "-f", str(tmp_path / "logs"), "--seed", "1",
        "--eval-freq", "512", "--eval-episodes", "1", "-params", "n_steps:256",
        cwd=tmp_path,
    )  # fmt: skip
    assert "sb3_mi/zoo_hyperparams/trpo.yml" in out.stdout  # the tuned v5 comparison file, without -conf
    run = check_run_folder(tmp_path / "logs", "trpo", "Pendulum-v1")
    assert (run / "evaluations.npz").is_file()
    out = run_zoo("enjoy", "--algo", "trpo", "--env", "Pendulum-v1", "-f", str(tmp_path / "logs"), "--no-render", "-n", "250",
                  cwd=tmp_path)  # fmt: skip
    assert "Episode Reward" in out.stdout


def test_train_enjoy_mi(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    out = run_zoo(
        "train", "--algo", "mi", "--env", "Pendulum-v1", "-n", "400", "-f", str(logs), "--seed", "1",
        "--eval-freq", "200", "--eval-episodes", "2", "-tb", str(tmp_path / "tb"), "-conf", "sb3_mi.zoo_hyperparams",
        "--save-freq", "200", "-P", "-params", *TINY_MI,
        cwd=tmp_path,
    )  # fmt: skip
    assert "| mi/" in out.stdout and "generation" in out.stdout  # MI's metrics in the zoo's logger output
    run = check_run_folder(logs, "mi", "Pendulum-v1")
    assert (run / "evaluations.npz").is_file() and (run / "best_model.zip").is_file()
    assert (run / "rl_model_200_steps.zip").is_file() and (run / "rl_model_400_steps.zip").is_file()  # real steps
    config = yaml.load((run / "Pendulum-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert config["eta"] == 15.0 and config["n_transition"] == 2  # the table's Pendulum entry, then -params
    assert list((tmp_path / "tb" / "Pendulum-v1").glob("MI_1/events.out.tfevents.*"))
    model = MIAgent.load(run / "Pendulum-v1.zip")
    assert model.num_timesteps == 400
    out = run_zoo("enjoy", "--algo", "mi", "--env", "Pendulum-v1", "-f", str(logs), "--no-render", "-n", "250", cwd=tmp_path)
    assert "Episode Reward" in out.stdout
    # the zoo's own plot scripts read MI's logs like any other algorithm's
    plots = [sys.executable, "-m", "rl_zoo3.plots.all_plots", "--algo", "mi", "--env", "Pendulum-v1", "-f", str(logs)]
    out = subprocess.run([*plots, "--no-display", "-o", str(tmp_path / "all")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Pendulum-v1" in out.stdout and (tmp_path / "all.pkl").is_file()


def test_optimize_mi(tmp_path: Path) -> None:
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    run_zoo(
        "train", "--algo", "mi", "--env", "Pendulum-v1", "-n", "200", "-f", str(tmp_path / "logs"), "--seed", "1",
        "-optimize", "--n-trials", "2", "--storage", storage, "--study-name", "mi-test", "--eval-episodes", "1",
        "--no-optim-plots", "-params", "n_epochs:1", *TINY_MI,
        cwd=tmp_path,
    )  # fmt: skip
    trials = optuna.load_study(study_name="mi-test", storage=storage).trials
    assert len(trials) == 2 and all(t.state == optuna.trial.TrialState.COMPLETE for t in trials)
    # The knobs given with -params were held fixed, the others sampled
    assert {"eta", "ent_coef", "model_learning_rate"} <= set(trials[0].params)
    assert not {"n_epochs", "n_transition", "n_policy", "horizon", "net_arch"} & set(trials[0].params)
    assert list((tmp_path / "logs" / "mi").glob("report_Pendulum-v1_2-trials-*.csv"))


def test_two_tuning_workers_share_one_study(tmp_path: Path) -> None:
    storage = str(tmp_path / "sweep" / "journal.log")  # optuna's journal file: what several processes may share
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}

    def worker(seed: int) -> subprocess.Popen:
        command = [
            sys.executable, "-m", "sb3_mi.zoo", "train", "--algo", "mi", "--env", "Pendulum-v1", "-n", "200",
            "-f", str(tmp_path / f"logs{seed}"), "--seed", str(seed), "-optimize", "--n-trials", "1",
            "--storage", storage, "--study-name", "shared", "--eval-episodes", "1", "--no-optim-plots",
            "-params", "n_epochs:1", *TINY_MI,
        ]  # fmt: skip
        return subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    workers = [worker(1), worker(2)]  # started separately, running at the same time
    for process in workers:
        output, _ = process.communicate(timeout=170)
        assert process.returncode == 0, output[-5000:]
    backend = optuna.storages.journal.JournalFileBackend(storage)
    study = optuna.load_study(study_name="shared", storage=optuna.storages.JournalStorage(backend))
    assert len(study.trials) == 2 and all(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)


def make_experiment(algo: str, env_id: str, folder: Path, conf: Path) -> zoo.rl_zoo3.exp_manager.ExperimentManager:
    """The zoo's ExperimentManager as `train` builds it, without learning."""
    args = argparse.Namespace(algo=algo, env=env_id)
    return zoo.rl_zoo3.exp_manager.ExperimentManager(
        args, algo, env_id, str(folder), n_timesteps=-1, eval_freq=-1, seed=0, verbose=0, config=str(conf), device="cpu"
    )


@pytest.mark.parametrize("env_id", [*PAPER_TABLE, *CHOSEN_COLUMNS, "MountainCarContinuous-v0"])
def test_every_mi_entry_builds_an_agent(env_id: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo may write MUJOCO_LOG.TXT in the working directory
    entries = load_yml("mi")
    assert set(entries) == {*PAPER_TABLE, *CHOSEN_COLUMNS, "default"}
    entry = entries.get(env_id, entries["default"])
    model, saved = make_experiment("mi", env_id, tmp_path, MI_YML).setup_experiment()
    assert isinstance(model, MIAgent) and saved["policy"] == "MlpPolicy"
    assert model.env_id == env_id  # so the dream uses the env's registered reward and termination functions
    if env_id == "Ant-v5":
        assert model.observation_space.shape == (27,)  # contact forces off, as in the v4 TRPO/PPO entries
    for key in set(entry) - {"n_timesteps", "policy", "env_kwargs"}:  # the table's keys and every departure beside them
        assert getattr(model, key) == entry[key], key
    column = CHOSEN_COLUMNS.get(env_id, env_id)  # the paper's column this entry takes
    if column in PAPER_TABLE:
        row = zip(TABLE_KEYS, PAPER_TABLE[column], strict=True)
        paper = {key: MEASURED_DEPARTURES.get((env_id, key), value) for key, value in row}
        assert {key: entry[key] for key in TABLE_KEYS} == paper
        assert entry["n_timesteps"] <= 1e5
    model.env.close()


@pytest.mark.parametrize("algo", ["trpo", "ppo"])
def test_comparison_entries_build(algo: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    entries = load_yml(algo)
    assert {*PAPER_TABLE, *CHOSEN_COLUMNS} <= set(entries)
    for env_id in [*PAPER_TABLE, *CHOSEN_COLUMNS]:
        experiment = make_experiment(algo, env_id, tmp_path / env_id, HYPERPARAMS_DIR / f"{algo}.yml")
        model, _ = experiment.setup_experiment()
        assert type(model) is zoo.rl_zoo3.ALGOS[algo]
        # Ant-v5 keeps the 27-dim observation of the v4 entries (and of mi.yml) in the train and the eval envs
        if env_id == "Ant-v5":
            assert model.observation_space.shape == (27,)
            assert experiment.create_envs(1, eval_env=True).observation_space.shape == (27,)
        model.env.close()


def test_resolve_conf_and_fixed_params() -> None:
    mi, trpo = str(HYPERPARAMS_DIR / "mi.yml"), str(HYPERPARAMS_DIR / "trpo.yml")
    assert resolve_train_args(["--algo", "mi", "-conf", "sb3_mi.zoo_hyperparams"])[-1] == mi
    assert resolve_train_args(["--algo", "trpo", "--conf-file", "sb3_mi"])[-1] == trpo
    assert resolve_train_args(["--algo=mi", "--conf-file=sb3_mi"]) == ["--algo=mi", f"--conf-file={mi}"]
    assert resolve_train_args(["--algo", "ppo", "-conf", "sb3_mi.zoo_hyperparams.trpo"])[-1] == trpo
    assert resolve_train_args(["--algo", "mi", "--env", "Hopper-v5"])[-2:] == ["--conf-file", mi]  # no -conf: packaged
    # Envs the packaged comparison files do not list keep the zoo's own config; other configs pass through
    assert resolve_train_args(["--algo", "trpo", "--env", "CartPole-v1"]) == ["--algo", "trpo", "--env", "CartPole-v1"]
    assert resolve_train_args(["--algo", "mi", "-conf", "my.yml"]) == ["--algo", "mi", "-conf", "my.yml"]
    with pytest.raises(ValueError, match="ships no zoo config"):
        resolve_train_args(["--algo", "sac", "-conf", "sb3_mi"])
    resolve_train_args(["--algo", "mi", "-params", "eta:1.0", "policy_kwargs:dict(net_arch=[8])"])
    assert {"eta", "policy_kwargs"} == zoo.FIXED_PARAMS
    resolve_train_args(["--algo", "mi"])
    assert not zoo.FIXED_PARAMS


def test_registered_with_the_zoo() -> None:
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

    assert zoo.rl_zoo3.ALGOS["mi"] is MIAgent and zoo.rl_zoo3.train.ALGOS["mi"] is MIAgent
    assert HYPERPARAMS_SAMPLER["mi"] is zoo.sample_mi_params and HYPERPARAMS_CONVERTER["mi"] is zoo.convert_mi_params
    fixed = {
        "n_epochs": 2, "eta": 5.0, "n_transition": 50, "n_policy": 10, "horizon": 20, "ent_coef": 1e-7, "n_queue": 2,
        "model_learning_rate": 1e-3, "critic_learning_rate": 1e-4, "learning_rate": 1e-3, "target_kl": 0.01,
        "one_minus_gamma": 0.01, "one_minus_gae_lambda": 0.05, "net_arch": "small",
        "n_models": 5, "dream_member": "random", "disagreement_penalty": 0.1,
    }  # fmt: skip
    params = zoo.sample_mi_params(optuna.trial.FixedTrial(fixed), 1, 1, {})
    assert params["gamma"] == pytest.approx(0.99) and params["gae_lambda"] == pytest.approx(0.95)
    assert params["n_models"] == 5 and params["dream_member"] == "random" and params["disagreement_penalty"] == 0.1
    MIAgent("MlpPolicy", "Pendulum-v1", **params)  # every sampled key is a constructor argument
    assert params["policy_kwargs"]["net_arch"] == dict(pi=[64, 64], vf=[64, 64])


def test_top_level_configs_are_the_packaged_ones() -> None:
    for name in ("mi", "trpo", "ppo"):
        assert (ROOT / "zoo_hyperparams" / f"{name}.yml").read_text() == (HYPERPARAMS_DIR / f"{name}.yml").read_text()
