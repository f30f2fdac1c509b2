"""Running mean and standard deviation of the real states (paper, appendix "Implementation Details")."""

import torch as th
from torch import nn


class RunningNormalizer(nn.Module):
    """
    Running mean and standard deviation of a vector quantity, kept as buffers so that they are saved
    and loaded with the ``state_dict`` of the module that owns them.

    The paper normalises the states to zero mean and unit std, with (mu_n, sigma_n) updated after each
    real collection; the transition predicts the delta (s' - s) / sigma_n.

    :param dim: Size of the vectors
    :param epsilon: Floor of the standard deviation (a constant state dimension must not divide by zero)
    """

    mean: th.Tensor
    var: th.Tensor
    count: th.Tensor

    def __init__(self, dim: int, epsilon: float = 1e-6) -> None:
        super().__init__()
        self.epsilon = epsilon
        self.register_buffer("mean", th.zeros(dim, dtype=th.float64))
        self.register_buffer("var", th.ones(dim, dtype=th.float64))
        self.register_buffer("count", th.zeros((), dtype=th.float64))

    @th.no_grad()
    def update(self, batch: th.Tensor) -> None:
        """
        Merge a batch into the running moments (Chan et al.'s parallel algorithm, exact for any split).

        :param batch: Tensor of shape (n, dim)
        """
        batch = batch.to(self.mean).reshape(-1, self.mean.shape[0])
        n = batch.shape[0]
        if n == 0:
            return
        batch_mean = batch.mean(dim=0)
        batch_var = batch.var(dim=0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta.pow(2) * self.count * n / total
        self.mean.copy_(self.mean + delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    @property
    def std(self) -> th.Tensor:
        """Standard deviation (float64), floored at ``epsilon``."""
        return self.var.sqrt().clamp_min(self.epsilon)

    @property
    def varying(self) -> th.Tensor:
        """1.0 for the dimensions that have moved in the data so far, 0.0 for the constant ones (std under the floor)."""
        return (self.var.sqrt() >= self.epsilon).to(self.var.dtype)

    def normalize(self, x: th.Tensor) -> th.Tensor:
        """:return: (x - mu_n) / sigma_n, in the dtype of ``x``"""
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)
