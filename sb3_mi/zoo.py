"""
rl-zoo3 bridge: adds Model Imitation as ``--algo mi`` to the zoo's own ``train`` / ``enjoy`` scripts.

rl-zoo3 has no plugin mechanism, so (as the sbx package documents) this module adds ``MIAgent`` to
``rl_zoo3.ALGOS`` and its optuna sampler to ``HYPERPARAMS_SAMPLER`` when it is imported, then runs the zoo's
scripts with every flag unchanged::

    python -m sb3_mi.zoo train --algo mi --env Hopper-v5 -conf sb3_mi.zoo_hyperparams
    python -m sb3_mi.zoo enjoy --algo mi --env Hopper-v5 -f logs/
    sb3-mi-zoo train --algo trpo --env Hopper-v5     # same entry point, one word changed

What the bridge adds to the zoo, and nothing else:

- ``-conf sb3_mi.zoo_hyperparams`` (or ``-conf sb3_mi``) means the yml shipped in this package for ``--algo``;
  ``-conf sb3_mi.zoo_hyperparams.<name>`` means the packaged ``<name>.yml``. Any other value goes to the zoo as is.
- Without ``-conf``, ``--algo mi`` reads the packaged ``mi.yml`` (the zoo has none), and ``--algo trpo/ppo``
  read the packaged tuned v5 entries when the env is listed there (else the zoo's own file, as before).
- With ``-optimize``, hyperparameters given with ``-params`` are held fixed by the MI sampler instead of being
  overwritten by sampled values.
- The eval env gets the yml's ``env_kwargs`` when ``--eval-env-kwargs`` is not given (rl-zoo3 2.9 passes them
  only when ``--env-kwargs`` is given on the command line, so an entry with ``env_kwargs`` breaks ``EvalCallback``),
  and ``transition_kwargs`` / ``critic_kwargs`` may be python strings like ``policy_kwargs``.
- ``enjoy`` runs without ``requests`` (rl-zoo3 imports it for hub downloads only), and ``-optimize`` stops at once
  when pandas (needed by the zoo's final report) is missing instead of after the sweep.

rl-zoo3 itself falls back to a yml's ``default:`` entry for env ids it does not list, so ``mi.yml`` has one.
(A python-module ``-conf`` holds one ``hyperparams`` dict for every algorithm, hence the per-algo yml mapping above.)
"""

import argparse
import importlib
import importlib.util
import sys
import types
from pathlib import Path
from typing import Any

import optuna
import yaml

try:
    import rl_zoo3
    import rl_zoo3.exp_manager
    import rl_zoo3.train
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
except ImportError as e:  # pragma: no cover
    raise ImportError("sb3_mi.zoo needs rl-zoo3 and optuna: pip install 'sb3-mi[zoo]'") from e
from torch import nn

from sb3_mi import MIAgent
from sb3_mi.settings import HYPERPARAMS_DIR, ZooSettings, load_hyperparams

__all__ = ["HYPERPARAMS_DIR", "ZooSettings", "load_hyperparams", "main", "register"]

CONF_PACKAGE = "sb3_mi.zoo_hyperparams"
CONF_ALIASES = (CONF_PACKAGE, "sb3_mi")

FIXED_PARAMS: set[str] = set()
"""Hyperparameters given with ``-params`` on the command line: ``sample_mi_params`` does not sample them."""

NET_ARCHS = {
    "small": dict(pi=[64, 64], vf=[64, 64]),
    "medium": dict(pi=[256, 256], vf=[256, 256]),
}


def hyperparams_path(name: str) -> Path:
    """
    :param name: Config name: an algorithm of the zoo that this package ships a yml for (``mi``, ``trpo``, ``ppo``)
    :return: The path of the packaged ``<name>.yml``
    """
    path = HYPERPARAMS_DIR / f"{name}.yml"
    if not path.is_file():
        shipped = sorted(p.stem for p in HYPERPARAMS_DIR.glob("*.yml"))
        raise ValueError(f"sb3_mi ships no zoo config '{name}.yml' (available: {shipped})")
    return path


def convert_mi_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn the raw optuna parameters of ``sample_mi_params`` into MIAgent keywords
    (also used by the zoo to load a trial with ``--trial-id``).

    :param sampled_params: Raw trial parameters (``one_minus_gamma``, ``net_arch`` name, ...)
    :return: Keyword arguments for ``MIAgent``
    """
    hyperparams = dict(sampled_params)
    for name in ("gamma", "gae_lambda"):
        if f"one_minus_{name}" in hyperparams:
            hyperparams[name] = 1.0 - hyperparams.pop(f"one_minus_{name}")
    if "net_arch" in hyperparams:
        hyperparams["policy_kwargs"] = dict(net_arch=NET_ARCHS[hyperparams.pop("net_arch")], activation_fn=nn.Tanh)
    return hyperparams


def sample_mi_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for MI, registered as ``HYPERPARAMS_SAMPLER["mi"]``. The model-imitation knobs take the values
    of the paper's table (each column's choices), the inner TRPO and the optimisers get log-uniform ranges.
    Keys listed in ``FIXED_PARAMS`` (given with ``-params``) are not sampled.

    :param trial: The optuna trial
    :param n_actions: Action dimension (unused)
    :param n_envs: Number of real envs (unused)
    :param additional_args: Zoo extras such as HER settings (unused)
    :return: Keyword arguments for ``MIAgent``
    """
    space: dict[str, Any] = {
        "n_epochs": lambda name: trial.suggest_categorical(name, [1, 2, 5, 10]),
        "eta": lambda name: trial.suggest_categorical(name, [1.0, 5.0, 10.0, 15.0]),
        "n_transition": lambda name: trial.suggest_categorical(name, [50, 100, 200]),
        "n_policy": lambda name: trial.suggest_categorical(name, [10, 20, 50]),
        "horizon": lambda name: trial.suggest_categorical(name, [10, 15, 20]),
        "ent_coef": lambda name: trial.suggest_categorical(name, [1e-7, 1e-5, 1e-3]),
        "n_queue": lambda name: trial.suggest_int(name, 1, 4),
        "model_learning_rate": lambda name: trial.suggest_float(name, 3e-5, 3e-3, log=True),
        "critic_learning_rate": lambda name: trial.suggest_float(name, 1e-5, 1e-3, log=True),
        "learning_rate": lambda name: trial.suggest_float(name, 1e-4, 3e-3, log=True),
        "target_kl": lambda name: trial.suggest_float(name, 0.003, 0.05, log=True),
        "one_minus_gamma": lambda name: trial.suggest_float(name, 1e-3, 0.03, log=True),
        "one_minus_gae_lambda": lambda name: trial.suggest_float(name, 1e-3, 0.1, log=True),
        "net_arch": lambda name: trial.suggest_categorical(name, list(NET_ARCHS)),
        "n_models": lambda name: trial.suggest_categorical(name, [1, 5, 7]),
        "dream_member": lambda name: trial.suggest_categorical(name, ["random", "mean"]),
        "disagreement_penalty": lambda name: trial.suggest_categorical(name, [0.0, 0.1, 1.0]),
    }
    target = {"one_minus_gamma": "gamma", "one_minus_gae_lambda": "gae_lambda", "net_arch": "policy_kwargs"}
    sampled = {name: suggest(name) for name, suggest in space.items() if target.get(name, name) not in FIXED_PARAMS}
    if "one_minus_gamma" in sampled:
        trial.set_user_attr("gamma", 1.0 - sampled["one_minus_gamma"])
    return convert_mi_params(sampled)


def _patch_experiment_manager() -> None:
    """
    Wrap ``ExperimentManager._preprocess_hyperparams``: evaluate MI's ``transition_kwargs`` / ``critic_kwargs`` strings
    like the zoo does for ``policy_kwargs``, and give the eval env the yml's ``env_kwargs`` as the zoo does for
    ``--env-kwargs``.
    """
    manager = rl_zoo3.exp_manager.ExperimentManager
    original = manager._preprocess_hyperparams
    if getattr(original, "_sb3_mi_patched", False):
        return

    def _preprocess_hyperparams(self: Any, hyperparams: dict[str, Any]) -> Any:
        for key in ("transition_kwargs", "critic_kwargs"):
            if isinstance(hyperparams.get(key), str):
                hyperparams[key] = eval(hyperparams[key], {"nn": nn, "dict": dict})
        result = original(self, hyperparams)
        if self._eval_env_kwargs_args is None:
            self.eval_env_kwargs = self.env_kwargs
        return result

    _preprocess_hyperparams._sb3_mi_patched = True  # type: ignore[attr-defined]
    manager._preprocess_hyperparams = _preprocess_hyperparams  # type: ignore[method-assign]


def register() -> None:
    """Add ``mi`` to rl-zoo3's algorithms, samplers and converters (idempotent; done on import)."""
    rl_zoo3.ALGOS["mi"] = MIAgent
    # The zoo modules hold references to the same dict; rebinding them is what the sbx README shows
    rl_zoo3.train.ALGOS = rl_zoo3.ALGOS
    rl_zoo3.exp_manager.ALGOS = rl_zoo3.ALGOS
    HYPERPARAMS_SAMPLER["mi"] = sample_mi_params
    HYPERPARAMS_CONVERTER["mi"] = convert_mi_params
    _patch_experiment_manager()


def _is_conf_flag(token: str) -> bool:
    flag = token.split("=", 1)[0]
    return flag == "-conf" or (len(flag) >= 6 and "--conf-file".startswith(flag))


def resolve_train_args(args: list[str]) -> list[str]:
    """
    Resolve the packaged config for ``train`` and record the ``-params`` keys in ``FIXED_PARAMS``.

    :param args: Arguments of ``train`` (without the script name)
    :return: The same arguments with ``-conf`` pointing at a yml file when it named this package's configs
    """
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("-conf", "--conf-file", default=None)
    parser.add_argument("-params", "--hyperparams", nargs="+", default=[])
    parser.add_argument("-optimize", "--optimize-hyperparameters", action="store_true")
    known, _ = parser.parse_known_args(args)
    if known.optimize_hyperparameters and importlib.util.find_spec("pandas") is None:
        # Fail now rather than after the whole sweep: the zoo writes its report with optuna's trials_dataframe()
        raise SystemExit("sb3_mi.zoo: -optimize needs pandas for the zoo's report (pip install pandas)")
    FIXED_PARAMS.clear()
    FIXED_PARAMS.update(item.split(":", 1)[0] for item in known.hyperparams)

    conf = known.conf_file
    if conf is None:
        if not (HYPERPARAMS_DIR / f"{known.algo}.yml").is_file():
            return args
        path = hyperparams_path(known.algo)
        with open(path) as f:
            entries = yaml.safe_load(f)
        if known.algo != "mi" and known.env not in entries:
            return args
        print(f"sb3_mi.zoo: using {path}")
        return [*args, "--conf-file", str(path)]

    if conf in CONF_ALIASES:
        resolved = str(hyperparams_path(known.algo))
    elif conf.startswith(CONF_PACKAGE + "."):
        resolved = str(hyperparams_path(conf[len(CONF_PACKAGE) + 1 :]))
    else:
        return args
    out = list(args)
    for i, token in enumerate(out):
        if _is_conf_flag(token):
            if "=" in token:
                out[i] = f"{token.split('=', 1)[0]}={resolved}"
            else:
                out[i + 1] = resolved
    return out


def _enjoy() -> None:
    """Run ``rl_zoo3.enjoy.enjoy``. rl-zoo3 2.9 imports ``requests`` there (for downloads from the HF hub) without
    declaring it, and huggingface_hub >= 1.0 no longer pulls it in: without it, only the hub download is disabled."""
    try:
        importlib.import_module("rl_zoo3.load_from_hub")
    except ModuleNotFoundError as e:
        if e.name != "requests":
            raise
        error = e

        def download_from_hub(*args: Any, **kwargs: Any) -> None:
            raise ImportError("Downloading agents from the Hugging Face hub needs `pip install requests`") from error

        stub = types.ModuleType("rl_zoo3.load_from_hub")
        stub.download_from_hub = download_from_hub  # type: ignore[attr-defined]
        sys.modules["rl_zoo3.load_from_hub"] = stub
    enjoy = importlib.import_module("rl_zoo3.enjoy")
    enjoy.ALGOS = rl_zoo3.ALGOS  # type: ignore[attr-defined]
    enjoy.enjoy()


def _plot(name: str) -> None:
    """Run one of ``rl_zoo3.plots`` (needs the zoo's ``plots`` extra: seaborn, pandas, ...)."""
    getattr(importlib.import_module("rl_zoo3.plots"), name)()


SCRIPTS = {
    "train": lambda: rl_zoo3.train.train(),
    "enjoy": _enjoy,
    "plot_train": lambda: _plot("plot_train"),
    "plot_from_file": lambda: _plot("plot_from_file"),
    "all_plots": lambda: _plot("all_plots"),
}


def main(argv: list[str] | None = None) -> None:
    """
    Entry point of ``python -m sb3_mi.zoo`` and ``sb3-mi-zoo``: ``<script> [zoo flags...]`` with ``<script>`` one of
    train, enjoy, plot_train, plot_from_file, all_plots; the flags are the zoo's own.

    :param argv: Command line without the program name (default: ``sys.argv[1:]``)
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in SCRIPTS:
        print(f"usage: sb3-mi-zoo {{{','.join(SCRIPTS)}}} [rl-zoo3 flags ...]  (see `sb3-mi-zoo train -h`)")
        sys.exit(0 if argv and argv[0] in ("-h", "--help") else 2)
    script, args = argv[0], argv[1:]
    register()
    if script == "train":
        args = resolve_train_args(args)
    # The zoo's scripts parse sys.argv themselves
    sys.argv = [f"sb3-mi-zoo {script}", *args]
    SCRIPTS[script]()


register()

if __name__ == "__main__":
    main()
