"""What MIAgent saves and loads, beyond SB3's defaults: an atomic zip, the real data, and which torch objects to keep."""

import io
import json
import os
import pathlib
import zipfile
from collections.abc import Iterable
from typing import Any, TypeVar

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.save_util import load_from_pkl, open_path, save_to_pkl
from stable_baselines3.common.type_aliases import GymEnv

from sb3_mi.data import RealTransitions

SelfMIPersistence = TypeVar("SelfMIPersistence", bound="MIPersistence")


def saved_trpo_kwargs(path: str | pathlib.Path | io.BufferedIOBase) -> dict[str, Any]:
    """
    :param path: A zip saved by MIAgent (".zip" is added if missing) or a file-like object, left where it was
    :return: The ``trpo_kwargs`` saved in it (the keywords the dream's TRPO is built from)
    """
    file = open_path(path, "r", verbose=0, suffix="zip")
    start = file.tell()
    try:
        with zipfile.ZipFile(file) as archive:
            return json.loads(archive.read("data")).get("trpo_kwargs", {})
    finally:
        if file is path:
            file.seek(start)
        else:
            file.close()


class MIPersistence(BaseAlgorithm):
    """
    The save/load hooks of :class:`sb3_mi.MIAgent` (SB3's ``save``, ``_excluded_save_params`` and
    ``_get_torch_save_params``, and the replay-buffer pair for the real transitions). A base class of MIAgent only.
    """

    real_data: RealTransitions
    dynamics: Any
    learned_fns: Any

    def _halt_reward(self) -> Any:
        raise NotImplementedError  # MIAgent's

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        Save the agent like any SB3 algorithm, but to a temporary file first, renamed onto ``path`` once complete, so an
        interruption or an error never leaves a half-written zip (nor spoils an older save at the same path).

        :param path: Path of the zip (".zip" is added if missing) or a file-like object
        :param exclude: Names of parameters to exclude in addition to the default ones
        :param include: Names of parameters that might be excluded but should be included anyway
        """
        if isinstance(path, io.BufferedIOBase):
            return super().save(path, exclude, include)
        final = pathlib.Path(path)
        final = final if final.suffix == ".zip" else final.with_name(final.name + ".zip")
        final.parent.mkdir(parents=True, exist_ok=True)
        partial = final.with_name(f".{final.name}.partial")
        try:
            super().save(partial, exclude, include)
            os.replace(partial, final)
        finally:
            partial.unlink(missing_ok=True)

    @classmethod
    def load(
        cls: type[SelfMIPersistence],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | str | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfMIPersistence:
        """
        SB3's ``load``; a keyword of the dream's TRPO (``gamma``, ``target_kl``, ``n_steps``, ...) also replaces the saved
        value in ``trpo_kwargs``, which that TRPO is built from (SB3 would only set it as an attribute, changing nothing),
        and ``env`` may be a gymnasium id, as in the constructor (SB3's ``load`` takes only an env).

        :param path: Path of the zip (or a file-like object) to load the agent from
        :param env: The new environment to run the loaded agent on, or its gymnasium id (it has priority over any saved one)
        :param device: Device on which the code should run
        :param custom_objects: Objects replacing saved ones that cannot be deserialised (as in SB3)
        :param print_system_info: Whether to print the system info of the saved agent and of this machine
        :param force_reset: Force a ``reset()`` before training
        :param kwargs: MIAgent keywords replacing the saved ones (``gamma=0.999``, ``n_transition=0``, ...)
        :return: The loaded agent
        """
        env = maybe_make_env(env, verbose=0) if isinstance(env, str) else env
        if kwargs:
            saved = saved_trpo_kwargs(path)
            trpo = {key: value for key, value in kwargs.items() if key in saved}
            kwargs = {**kwargs, "trpo_kwargs": {**saved, **trpo}} if trpo else kwargs
        return super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """
        Save the real transitions (they are not in the zip of ``save``, as SB3 leaves replay buffers out).

        :param path: Path to the pickle file
        """
        save_to_pkl(path, self.real_data, self.verbose)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """
        Load real transitions saved by ``save_replay_buffer``; the dream starts its episodes from them.

        :param path: Path to the pickle file
        """
        data = load_from_pkl(path, self.verbose)
        if not isinstance(data, RealTransitions):
            raise ValueError(f"{path} holds a {type(data).__name__}, not the RealTransitions of an MIAgent")
        self.real_data = data
        self.dynamics.start_states, self.dynamics.initial_states = data.all_obs, data.initial_obs
        self.dynamics.halt_reward = self._halt_reward()
        if self.learned_fns is not None:
            self.learned_fns.has_terminations = data.any_terminated()

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "trpo", "dream_env", "dynamics", "imitation", "real_data", "transition", "critic", "learned_fns",
            "_queue_modules", "timings", "model_rollback", "validation",
        ]  # fmt: skip

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer", "transition", "critic", "imitation.value_net"]
        state_dicts += ["imitation.transition_optimizer", "imitation.critic_optimizer", "imitation.value_optimizer"]
        if self.learned_fns is not None:
            state_dicts += ["learned_fns", "learned_fns.optimizer"]
        return state_dicts, []
