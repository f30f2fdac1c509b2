import pytest
import torch as th
from stable_baselines3.common.logger import KVWriter

th.set_num_threads(1)

# Small networks and budgets: the tests check behaviour, the benchmarks check learning.
TINY = dict(
    n_real_steps=200,
    n_transition=3,
    n_policy=2,
    n_steps=32,
    batch_size=32,
    n_dream_envs=4,
    dream_horizon=50,
    model_batch_size=16,
    horizon=5,
    n_critic_updates=1,
    n_l2_steps=5,
    policy_kwargs=dict(net_arch=[16]),
    transition_kwargs=dict(net_arch=[32, 32]),
    critic_kwargs=dict(net_arch=[32]),
)


@pytest.fixture
def tiny() -> dict:
    return {**TINY, "policy_kwargs": dict(net_arch=[16])}


class Recorder(KVWriter):
    """Keeps every dump of the logger (``Logger(None, [recorder])``)."""

    def __init__(self) -> None:
        self.dumps: list[dict] = []

    def write(self, key_values: dict, key_excluded: dict, step: int = 0) -> None:
        self.dumps.append(dict(key_values))


@pytest.fixture
def recorder() -> Recorder:
    return Recorder()
