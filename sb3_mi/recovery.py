"""The recovery rule: an update that produces non-finite values is undone, and training goes on."""

import copy
from typing import Any

import torch as th
from torch import nn


class Rollback:
    """
    Keeps the last finite state of some modules and their optimizers. After each update, :meth:`check` either takes
    the new state as the last finite one, or, if the update produced non-finite statistics or parameters, puts the
    last finite state back (the update's batch is dropped) and counts a rollback. ``max_rollbacks`` rollbacks in a row
    mean the fault is not one bad batch: :attr:`exhausted` then says so, and the caller stops.

    :param objects: The modules and optimizers whose ``state_dict`` is kept
    :param max_rollbacks: Consecutive rollbacks after which :attr:`exhausted` is True
    """

    def __init__(self, *objects: nn.Module | th.optim.Optimizer, max_rollbacks: int = 10) -> None:
        self.objects, self.max_rollbacks = objects, max_rollbacks
        self.total = 0  # rollbacks since construction
        self.consecutive = 0
        self.faults: list[str] = []  # what each rollback was for, oldest first (the last 100)
        self._state: list[dict[str, Any]] | None = None

    def save(self) -> None:
        """Take the current state as the last finite one (a non-finite state is not taken: the older one stays)."""
        if self.finite():
            self._keep()

    def _keep(self) -> None:
        self._state = [copy.deepcopy(obj.state_dict()) for obj in self.objects]

    def finite(self) -> bool:
        """:return: Whether every parameter and floating-point buffer of the modules is finite"""
        for obj in self.objects:
            if isinstance(obj, nn.Module):
                tensors = [*obj.parameters(), *(b for b in obj.buffers() if b.is_floating_point())]
                if not all(bool(th.isfinite(t).all()) for t in tensors):
                    return False
        return True

    @property
    def exhausted(self) -> bool:
        """Whether the last ``max_rollbacks`` updates were all rolled back: the fault is not one bad batch"""
        return self.consecutive >= self.max_rollbacks

    def check(self, stats_finite: bool = True, fault: str = "") -> bool:
        """
        :param stats_finite: Whether the update's statistics were all finite
        :param fault: What was non-finite, if anything (kept in ``faults`` when the update is rolled back)
        :return: True if the update is kept (its state is now the last finite one), False if it was rolled back
        """
        if stats_finite and self.finite():
            self.consecutive = 0
            self._keep()  # finite: checked just above, not a second time
            return True
        if self._state is not None:  # None: no finite state seen yet, nothing to go back to
            for obj, state in zip(self.objects, self._state, strict=True):
                obj.load_state_dict(copy.deepcopy(state))  # a copy: optimizers keep the tensors they are given
        self.total += 1
        self.consecutive += 1
        self.faults = [*self.faults[-99:], fault or "non-finite parameters"]
        return False
