"""sb3-mi: Model Imitation for model-based RL as a Stable-Baselines3 plugin."""

from sb3_mi.agent import MIAgent
from sb3_mi.callback import ModelImitationCallback
from sb3_mi.dream import DreamEnv, DreamVecEnv
from sb3_mi.version import __version__

__all__ = ["DreamEnv", "DreamVecEnv", "MIAgent", "ModelImitationCallback", "__version__"]
