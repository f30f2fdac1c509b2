"""What MIAgent saves and loads, beyond SB3's defaults: an atomic zip, the real data, and which torch objects to keep."""

import io
import os
import pathlib
from collections.abc import Iterable
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl

from sb3_mi.data import RealTransitions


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
