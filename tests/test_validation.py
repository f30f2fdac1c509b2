"""Clear errors at construction time for what MIAgent cannot do."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_mi import MIAgent


@pytest.mark.parametrize(
    ("env_id", "match"), [("CartPole-v1", "continuous \\(Box\\) action spaces"), ("Acrobot-v1", "continuous")]
)
def test_discrete_actions_are_refused(env_id, match):
    with pytest.raises(ValueError, match=match):
        MIAgent("MlpPolicy", env_id)


def test_non_flat_observations_are_refused():
    class ImageEnv(gym.Env):
        observation_space = gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)
        action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, False, False, {}

    with pytest.raises(ValueError, match="flat Box observation"):
        MIAgent("MlpPolicy", ImageEnv())


def test_vec_normalize_obs_is_refused():
    env = VecNormalize(make_vec_env("Pendulum-v1"), norm_obs=True)
    with pytest.raises(ValueError, match="norm_obs=False"):
        MIAgent("MlpPolicy", env)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(n_queue=0), "n_queue must be an integer >= 1"),
        (dict(sigma_min=0.5, sigma_max=0.3), "sigma_min <= sigma_max"),
        (dict(horizon=0), "horizon must be"),
        (dict(n_epochs=0), "n_epochs must be"),
        (dict(n_policy=0), "n_policy must be"),
        (dict(model_loss="mse"), "model_loss must be 'wgan'"),
        (dict(eta=-1.0), "eta must be >= 0"),
        (dict(reward_fn=3), "reward_fn must be a callable"),
        (dict(real_revert_tolerance=-0.1), "real_revert_tolerance must be >= 0"),
        (dict(real_revert_tolerance=0.1, policy_reset_every=2), "set one of them"),
        (dict(real_revert_shrink=0.5), "only with real_revert_tolerance"),
        (dict(real_revert_tolerance=0.1, real_revert_shrink=0.0), "real_revert_shrink must be in"),
        (dict(real_revert_tolerance=0.1, real_revert_noise=-1.0), "real_revert_noise must be >= 0"),
        (dict(real_revert_noise=1.0), "only with real_revert_tolerance"),
        (dict(real_revert_last=True), "real_revert_last ends learn on the real check"),
        (dict(real_candidates=-1), "real_candidates must be an integer >= 0"),
        (dict(real_candidates=2, real_revert_tolerance=0.1), "real_revert_tolerance=None or real_candidates=0"),
        (dict(real_candidates=2, real_score_episodes=1), "real_score_episodes=0 or real_candidates=0"),
        (dict(real_candidates=2, policy_reset_every=2), "policy_reset_every=0 or real_candidates=0"),
        (dict(real_candidates_average=True), "set real_candidates"),
        (dict(real_candidates=2, real_candidate_spacing="log"), "'even' or 'geometric'"),
        (dict(real_candidates=2, real_candidate_episodes=0), "real_candidate_episodes must be an integer >= 1"),
        (dict(real_candidate_episodes=3), "set real_candidates"),
        (dict(real_revert_after_gain=True), "set real_revert_tolerance"),
        (dict(gamma_schedule={30_000: 1.5}), "gamma_schedule maps real steps"),
        (dict(gamma_schedule={-1: 0.999}), "gamma_schedule maps real steps"),
    ],
)
def test_inconsistent_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MIAgent("MlpPolicy", "Pendulum-v1", **kwargs)


def test_unknown_env_id_is_refused():
    with pytest.raises(gym.error.Error, match="NoSuchEnv"):
        MIAgent("MlpPolicy", "NoSuchEnv-v0")


@pytest.mark.parametrize(
    "space", [gym.spaces.MultiDiscrete([3, 3]), gym.spaces.Dict({"x": gym.spaces.Box(-1, 1, (2,), np.float32)})]
)
def test_other_spaces_are_refused(space):
    class Env(gym.Env):
        observation_space = space if isinstance(space, gym.spaces.Dict) else gym.spaces.Box(-1, 1, (2,), np.float32)
        action_space = space if not isinstance(space, gym.spaces.Dict) else gym.spaces.Box(-1, 1, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, False, False, {}

    with pytest.raises(ValueError, match=r"Box|MultiInputPolicy"):
        MIAgent("MlpPolicy", Env())


@pytest.mark.parametrize(
    ("fns", "match"),
    [
        (dict(reward_fn=lambda s, a, s2: s2[:, :2]), "reward_fn returned Tensor torch.Size\\(\\[3, 2\\]\\)"),
        (dict(reward_fn=lambda s, a, s2: s2[:, 0].numpy()), "reward_fn returned ndarray"),
        (dict(reward_fn=lambda s, a, s2: s2[:, 0] / 0.0), "non-finite rewards"),
        (dict(termination_fn=lambda s, a, s2: s2[:, 0] > 0.5, reward_fn=None), None),
        (dict(termination_fn=lambda s, a, s2: (s2[:, 0] > 0.5).float()), "termination_fn returned Tensor .* torch.float"),
    ],
)
def test_bad_reward_and_termination_fns_are_refused_at_construction(fns, match):
    if match is None:  # a correct one passes
        MIAgent("MlpPolicy", "Pendulum-v1", **fns)
        return
    with pytest.raises(ValueError, match=match):
        MIAgent("MlpPolicy", "Pendulum-v1", **fns)
