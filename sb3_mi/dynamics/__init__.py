"""The learned dynamics of Model Imitation: state normaliser, Gaussian transition, WGAN critic and their update."""

from sb3_mi.dynamics.critic import Critic
from sb3_mi.dynamics.normalizer import RunningNormalizer
from sb3_mi.dynamics.transition import GaussianTransition

__all__ = ["Critic", "GaussianTransition", "RunningNormalizer"]
