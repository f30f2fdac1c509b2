"""
The packaged per-env settings (``sb3_mi/zoo_hyperparams``: mi.yml, trpo.yml, ppo.yml, in rl-zoo3's yml format) as a
public API, for scripts that build an agent without rl-zoo3's command line::

    from sb3_mi import MIAgent
    from sb3_mi.settings import load_hyperparams

    settings = load_hyperparams("Hopper-v5")             # MI with the paper's settings for Hopper
    model = settings.build(seed=0)                        # the env as the entry says (n_envs, wrappers, VecNormalize)
    model.learn(settings.n_timesteps)
    agent = MIAgent.from_zoo("Hopper-v5", seed=0)         # the same, in one line

An entry's keys mean what they mean in rl-zoo3: ``n_envs``, ``n_timesteps``, ``normalize`` (a bool or a python string of
VecNormalize keywords), ``env_kwargs``, ``env_wrapper`` and ``callback`` (dotted names, optionally with keywords),
``policy_kwargs`` (a python string), schedules written ``lin_<value>``, ``noise_type`` / ``noise_std`` for off-policy
algorithms; MI's ``transition_kwargs`` / ``critic_kwargs`` may be python strings too. rl-zoo3 itself is not needed
(only for ``algo`` names outside this package: sac, td3, ...).
"""

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from sb3_contrib import TRPO
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, sync_envs_normalization
from torch import nn

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "zoo_hyperparams"
"""Folder of the packaged configs (mi.yml, trpo.yml, ppo.yml)."""

TINY: dict[str, dict[str, Any]] = {
    "mi": dict(
        n_real_steps=200, n_epochs=1, n_transition=2, n_policy=1, n_steps=32, batch_size=32, n_critic_updates=1,
        n_l2_steps=5, n_dream_envs=4, dream_horizon=50, model_batch_size=16, horizon=5, policy_kwargs="dict(net_arch=[16])",
        transition_kwargs="dict(net_arch=[32, 32])", critic_kwargs="dict(net_arch=[32])",
    ),
    "trpo": dict(n_steps=64, batch_size=64, n_critic_updates=1, cg_max_steps=5, policy_kwargs="dict(net_arch=[16])"),
    "ppo": dict(n_steps=64, batch_size=64, n_epochs=1, policy_kwargs="dict(net_arch=[16])"),
    "sac": dict(learning_starts=64, batch_size=32, policy_kwargs="dict(net_arch=[16])"),
}  # fmt: skip
"""Overrides (yml format) that make a run of seconds, per algorithm: for smoke tests and ``--tiny`` runs, not results."""

ENV_KEYS = ("n_envs", "n_timesteps", "normalize", "env_kwargs", "env_wrapper", "callback", "frame_stack")
"""Keys of an entry that describe the env and the run, not the algorithm's constructor."""


def linear_schedule(initial_value: float) -> Any:
    """:return: The schedule ``progress_remaining * initial_value`` (rl-zoo3's ``lin_<value>``)"""
    return lambda progress_remaining: progress_remaining * initial_value


def _object_by_name(name: str) -> Any:
    """:return: The object at the dotted path ``name`` (``package.module.Class``)"""
    module, _, attr = name.rpartition(".")
    if not module:
        raise ValueError(f"{name!r} is not a dotted path (package.module.name)")
    return getattr(importlib.import_module(module), attr)


def _named_with_kwargs(spec: Any) -> list[tuple[Any, dict[str, Any]]]:
    """:return: ``(object, kwargs)`` pairs of rl-zoo3's ``env_wrapper`` / ``callback`` values (a name, a dict, a list)"""
    specs = spec if isinstance(spec, list) else [spec]
    out = []
    for item in specs:
        if isinstance(item, dict):
            ((name, kwargs),) = item.items()
            out.append((_object_by_name(name), dict(kwargs or {})))
        else:
            out.append((_object_by_name(item), {}))
    return out


def _python_value(value: Any) -> Any:
    """:return: A yml string such as ``"dict(net_arch=[64])"`` evaluated as the zoo evaluates it (other values as they are)"""
    return eval(value, {"nn": nn, "dict": dict}) if isinstance(value, str) else value


@dataclass
class ZooSettings:
    """
    One packaged entry, ready to build: the algorithm, its constructor keywords (strings and schedules already turned
    into objects) and how to make its env.

    :param algo: Algorithm name (``mi``, ``trpo``, ``ppo``, or a zoo name)
    :param env_id: Gymnasium id
    :param algo_class: The algorithm class
    :param kwargs: Constructor keywords (``policy`` included)
    :param n_timesteps: The entry's budget (real env steps for MI)
    :param n_envs: Number of envs of the training VecEnv
    :param normalize: VecNormalize keywords, or None for no VecNormalize
    :param env_kwargs: Keywords of ``gym.make``
    :param env_wrappers: Wrapper classes (with their keywords) applied to each env, innermost first
    :param callback_specs: Callback classes (with their keywords) of the entry
    :param hyperparams: The entry as written in the yml (with the overrides applied)
    """

    algo: str
    env_id: str
    algo_class: type[BaseAlgorithm]
    kwargs: dict[str, Any]
    n_timesteps: int
    n_envs: int = 1
    normalize: dict[str, Any] | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    env_wrappers: list[tuple[Any, dict[str, Any]]] = field(default_factory=list)
    callback_specs: list[tuple[Any, dict[str, Any]]] = field(default_factory=list)
    hyperparams: dict[str, Any] = field(default_factory=dict)

    def wrap(self, env: gym.Env) -> gym.Env:
        """:return: ``env`` inside the entry's wrappers"""
        for wrapper, kwargs in self.env_wrappers:
            env = wrapper(env, **kwargs)
        return env

    def make_env(self, seed: int | None = None, eval_env: bool = False, env_fn: Callable[[], gym.Env] | None = None) -> VecEnv:
        """
        :param seed: Seed of the envs
        :param eval_env: An evaluation env: one env, and a VecNormalize that neither updates nor normalises rewards
        :param env_fn: Build each env with this function instead of ``gym.make(env_id, **env_kwargs)`` (e.g. an
            MIAgent's ``make_dream_env``); the wrappers and VecNormalize still apply
        :return: The VecEnv the entry asks for (``n_envs``, ``env_kwargs``, wrappers, VecNormalize)
        """
        n_envs = 1 if eval_env else self.n_envs
        env_kwargs = None if env_fn is not None else self.env_kwargs
        venv = make_vec_env(env_fn or self.env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs, wrapper_class=self.wrap)
        if self.normalize is None:
            return venv
        # as rl-zoo3 does: the rewards are normalised with the algorithm's own discount factor
        kwargs = {**({"gamma": self.kwargs["gamma"]} if "gamma" in self.kwargs else {}), **self.normalize}
        if eval_env:
            return VecNormalize(venv, **{**kwargs, "training": False, "norm_reward": False})
        return VecNormalize(venv, **kwargs)

    def callbacks(self) -> list[BaseCallback]:
        """:return: New instances of the entry's callbacks"""
        return [callback(**kwargs) for callback, kwargs in self.callback_specs]

    def build(self, seed: int | None = None, env: VecEnv | gym.Env | None = None, **overrides: Any) -> BaseAlgorithm:
        """
        :param seed: Seed of the algorithm and of its env
        :param env: The training env (default: ``make_env(seed)``)
        :param overrides: Constructor keywords replacing the entry's
        :return: A new model
        """
        kwargs = {**self.kwargs, **overrides}
        env = env if env is not None else self.make_env(seed)
        if "noise_type" in kwargs:
            kwargs["action_noise"] = _action_noise(kwargs.pop("noise_type"), kwargs.pop("noise_std", 0.1), env)
        return self.algo_class(env=env, seed=seed, **kwargs)


def evaluate(
    model: BaseAlgorithm,
    eval_env: VecEnv,
    n_eval_episodes: int,
    seed: int,
    callback: Callable[[dict[str, Any], dict[str, Any]], None] | None = None,
    deterministic: bool = True,
) -> tuple[float, float]:
    """
    :param model: The trained model
    :param eval_env: An env of ``ZooSettings.make_env(eval_env=True)``; its VecNormalize statistics are synced first
    :param n_eval_episodes: Episodes to run
    :param seed: Seed of the evaluation episodes (the same episodes at every budget)
    :param callback: Called after each step with ``evaluate_policy``'s locals and globals (its ``info``, ``done``...)
    :param deterministic: The policy's mean action (the benchmarks' measure); False: its exploring, sampled actions
    :return: Mean and std of the episode return
    """
    if model.get_env() is not None:
        sync_envs_normalization(model.get_env(), eval_env)  # type: ignore[arg-type]
    eval_env.seed(seed)
    mean, std = evaluate_policy(
        model, eval_env, n_eval_episodes=n_eval_episodes, deterministic=deterministic, callback=callback
    )
    return float(mean), float(std)  # type: ignore[arg-type]


def _action_noise(noise_type: str, noise_std: float, env: Any) -> Any:
    """:return: rl-zoo3's ``normal`` / ``ornstein-uhlenbeck`` action noise for the env's action size"""
    n_actions = env.action_space.shape[0]
    mean, sigma = np.zeros(n_actions), noise_std * np.ones(n_actions)
    if noise_type == "normal":
        return NormalActionNoise(mean=mean, sigma=sigma)
    if noise_type == "ornstein-uhlenbeck":
        return OrnsteinUhlenbeckActionNoise(mean=mean, sigma=sigma)
    raise ValueError(f"Unknown noise_type {noise_type!r}: rl-zoo3 knows 'normal' and 'ornstein-uhlenbeck'")


def _algo_class(algo: str) -> type[BaseAlgorithm]:
    """:return: The class of ``algo``: MIAgent, TRPO, PPO, or rl-zoo3's registry for other names"""
    if algo == "mi":
        from sb3_mi.agent import MIAgent

        return MIAgent
    known: dict[str, type[BaseAlgorithm]] = {"trpo": TRPO, "ppo": PPO}
    if algo in known:
        return known[algo]
    try:
        from rl_zoo3 import ALGOS
    except ImportError as error:
        raise ValueError(f"Unknown algo {algo!r}: sb3-mi builds mi, trpo and ppo; others need rl-zoo3") from error
    if algo not in ALGOS:
        raise ValueError(f"Unknown algo {algo!r} (rl-zoo3 knows {sorted(ALGOS)})")
    return ALGOS[algo]


def read_entry(env_id: str, algo: str = "mi", path: str | Path | None = None) -> dict[str, Any]:
    """
    :param env_id: Gymnasium id (a yml's ``default`` entry is used for an id it does not list, as rl-zoo3 does)
    :param algo: Algorithm name: its packaged ``<algo>.yml`` is read, else rl-zoo3's own yml
    :param path: Read this yml instead
    :return: The entry as written
    """
    if path is None:
        path = HYPERPARAMS_DIR / f"{algo}.yml"
        if not path.is_file():
            try:
                import rl_zoo3
            except ImportError as error:
                raise ValueError(f"sb3-mi ships no {algo}.yml (it has mi, trpo, ppo): install rl-zoo3 for others") from error
            path = Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
    with open(path) as file:
        entries = yaml.safe_load(file)
    if env_id in entries:
        return dict(entries[env_id])
    if "default" in entries:
        return dict(entries["default"])
    raise ValueError(f"{path} has no entry for {env_id!r} and no default entry (it lists {sorted(entries)})")


def load_hyperparams(
    env_id: str, algo: str = "mi", overrides: dict[str, Any] | None = None, path: str | Path | None = None
) -> ZooSettings:
    """
    The packaged settings of ``algo`` on ``env_id``, preprocessed as rl-zoo3 preprocesses them.

    :param env_id: Gymnasium id
    :param algo: ``mi`` (the paper's table, ``mi.yml``), ``trpo`` / ``ppo`` (the zoo's tuned entries on v5 ids), or
        another rl-zoo3 algorithm (its own yml)
    :param overrides: Keys replacing the entry's (same format as the yml)
    :param path: Read this yml instead of the packaged one
    :return: The settings
    """
    hyperparams = {**read_entry(env_id, algo, path), **(overrides or {})}
    kwargs = {key: value for key, value in hyperparams.items() if key not in ENV_KEYS}
    for key in ("policy_kwargs", "transition_kwargs", "critic_kwargs"):
        if key in kwargs:
            kwargs[key] = _python_value(kwargs[key])
    for key, value in list(kwargs.items()):
        if isinstance(value, str) and value.startswith("lin_"):
            kwargs[key] = linear_schedule(float(str(value)[len("lin_") :]))
    if hyperparams.get("frame_stack"):
        raise ValueError("frame_stack is for image envs, which sb3-mi's loader does not build")
    normalize = _python_value(hyperparams.get("normalize", False))
    return ZooSettings(
        algo=algo,
        env_id=env_id,
        algo_class=_algo_class(algo),
        kwargs=kwargs,
        n_timesteps=int(hyperparams.get("n_timesteps", 100_000)),
        n_envs=int(hyperparams.get("n_envs", 1)),
        normalize=(normalize if isinstance(normalize, dict) else {}) if normalize else None,
        env_kwargs=dict(hyperparams.get("env_kwargs") or {}),
        env_wrappers=_named_with_kwargs(hyperparams["env_wrapper"]) if hyperparams.get("env_wrapper") else [],
        callback_specs=_named_with_kwargs(hyperparams["callback"]) if hyperparams.get("callback") else [],
        hyperparams=hyperparams,
    )
