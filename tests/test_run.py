"""MIAgent end to end on real gymnasium envs, with tiny networks and budgets (cf. sb3-contrib's tests/test_run.py)."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_mi import MIAgent


class CountRealSteps(BaseCallback):
    """Counts the steps the user's callbacks are called on and remembers which model they saw."""

    def __init__(self) -> None:
        super().__init__()
        self.steps = 0
        self.rollouts = 0

    def _on_rollout_start(self) -> None:
        self.rollouts += 1

    def _on_step(self) -> bool:
        self.steps += self.training_env.num_envs
        assert isinstance(self.model, MIAgent)
        assert self.locals["new_obs"].shape == (self.training_env.num_envs, *self.model.observation_space.shape)
        return True


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "InvertedPendulum-v5"])
@pytest.mark.parametrize("model_loss", ["wgan", "l2"])
def test_learn_counts_real_steps_only(tiny, env_id, model_loss):
    counter = CountRealSteps()
    agent = MIAgent("MlpPolicy", env_id, model_loss=model_loss, seed=0, **tiny)
    agent.learn(600, callback=counter)
    assert agent.num_timesteps == 600
    assert counter.steps == 600 and counter.rollouts == 3  # one real collection per generation
    assert agent.generation == 3 and len(agent.real_data) == 600
    assert len(agent.policy_queue) == agent.n_queue == 2
    # the inner TRPO counted the dream steps: n_policy iterations of n_steps * n_dream_envs per generation
    assert agent.trpo.num_timesteps >= 3 * tiny["n_policy"] * tiny["n_steps"] * tiny["n_dream_envs"]
    action, _ = agent.predict(agent.observation_space.sample(), deterministic=True)
    assert agent.action_space.contains(action)


def test_multiple_real_envs(tiny):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    agent = MIAgent("MlpPolicy", env, seed=0, **tiny).learn(400)
    assert agent.num_timesteps == 400
    chunk = agent.real_data.generations[0]
    # each env's 100 steps are contiguous, and a segment never crosses from one env to the next
    assert chunk.steps_to_end[99].item() == 1 and chunk.steps_to_end[0].item() == 100


def test_terminal_observation_is_stored(tiny):
    # InvertedPendulum episodes of a random policy end within tens of steps: D_i must hold the true last state
    agent = MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=0, **tiny).learn(200)
    chunk = agent.real_data.generations[0]
    ends = th.nonzero(chunk.terminated).flatten()
    assert len(ends) > 0
    assert (chunk.next_obs[ends, 1].abs() > 0.2).all()  # the pole angle that ended the episode
    assert (chunk.steps_to_end[ends] == 1).all()


def test_policy_std_is_clipped(tiny):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, sigma_min=0.1, sigma_max=0.2, **tiny)
    std = th.exp(agent.policy.log_std)
    assert th.allclose(std, th.tensor(0.2 * 2.0))  # SB3 starts at std 1; Pendulum's action half-range is 2
    agent.learn(200)
    std = th.exp(agent.policy.log_std)
    assert ((std >= 0.1 * 2.0 - 1e-6) & (std <= 0.2 * 2.0 + 1e-6)).all()


def test_user_callbacks_run_on_real_steps(tiny, tmp_path):
    eval_env = gym.make("Pendulum-v1")
    eval_cb = EvalCallback(eval_env, eval_freq=200, n_eval_episodes=1, log_path=str(tmp_path), warn=False)
    ckpt_cb = CheckpointCallback(save_freq=200, save_path=str(tmp_path), name_prefix="mi")
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny).learn(400, callback=[eval_cb, ckpt_cb])
    assert len(np.load(tmp_path / "evaluations.npz")["timesteps"]) == 2
    assert sorted(p.name for p in tmp_path.glob("mi_*_steps.zip")) == ["mi_200_steps.zip", "mi_400_steps.zip"]
    assert agent.num_timesteps == 400
    # a checkpoint taken during MI training loads and training resumes from it
    resumed = MIAgent.load(tmp_path / "mi_200_steps.zip", env=gym.make("Pendulum-v1"))
    # (taken on the last real step of generation 0's collection, before that generation was pushed)
    assert resumed.num_timesteps == 200 and resumed.generation == 0
    resumed.learn(200, reset_num_timesteps=False)
    assert resumed.num_timesteps == 400 and resumed.generation == 1 and len(resumed.real_data) == 200


def test_callback_can_stop_training(tiny):
    class StopAt(BaseCallback):
        def _on_step(self) -> bool:
            return self.model.num_timesteps < 300

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **tiny).learn(2000, callback=StopAt())
    assert agent.num_timesteps == 300


def test_progress_bar_and_tensorboard(tiny, tmp_path):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, tensorboard_log=str(tmp_path), **tiny)
    agent.learn(400, progress_bar=True)
    events = list(tmp_path.rglob("events.out.tfevents.*"))
    assert len(events) == 1
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(events[0].parent))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in ("mi/critic_loss", "mi/w1_estimate", "mi/l2_loss", "mi/ratio_mean", "mi/pseudo_reward", "dream/ep_rew_mean"):
        assert tag in tags, tag
    assert "rollout/ep_rew_mean" in tags and "train/kl_divergence_loss" in tags
    # logs are indexed by REAL steps
    assert [event.step for event in acc.Scalars("mi/generation")] == [200, 400]
    # a second learn call continues the run's logs without writing the first call's last generation again
    agent.learn(200, reset_num_timesteps=False)
    acc.Reload()
    assert [event.step for event in acc.Scalars("mi/generation")] == [200, 400, 600]


def test_learned_reward_for_an_unknown_env(tiny):
    class Drift(gym.Env):
        """A point that drifts by the action; reward -|x|; no registered functions."""

        observation_space = gym.spaces.Box(-10, 10, (1,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.x = self.np_random.uniform(-1, 1, (1,)).astype(np.float32)
            self.t = 0
            return self.x.copy(), {}

        def step(self, action):
            self.x = np.clip(self.x + 0.1 * action, -10, 10).astype(np.float32)
            self.t += 1
            return self.x.copy(), float(-abs(self.x[0])), False, self.t >= 50, {}

    with pytest.warns(UserWarning, match="learned reward and a learned termination"):
        agent = MIAgent("MlpPolicy", Drift(), seed=0, **tiny)
    agent.learn(400)
    assert agent.learned_fns is not None and not agent.learned_fns.has_terminations
    chunk = agent.real_data.generations[-1]
    predicted = agent.learned_fns.reward_fn(chunk.obs, chunk.actions, chunk.next_obs)
    assert predicted.shape == chunk.rewards.shape
    assert not agent.learned_fns.termination_fn(chunk.obs, chunk.actions, chunk.next_obs).any()


def test_user_reward_and_termination_fns(tiny):
    calls = []

    def reward_fn(obs, action, next_obs):
        calls.append(obs.shape[0])
        return -next_obs[:, 2].abs()

    def termination_fn(obs, action, next_obs):
        return th.zeros(obs.shape[0], dtype=th.bool)

    agent = MIAgent("MlpPolicy", "Pendulum-v1", reward_fn=reward_fn, termination_fn=termination_fn, seed=0, **tiny)
    agent.learn(200)
    # called once on a batch of 3 at construction (the output check), then on every batched dream step
    assert agent.learned_fns is None and calls[0] == 3 and set(calls[1:]) == {tiny["n_dream_envs"]}


def test_normalize_policy_obs(tiny, tmp_path):
    from sb3_mi.policies import NormalizedFlattenExtractor

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, normalize_policy_obs=True, **tiny).learn(400)
    extractor = agent.policy.features_extractor
    assert isinstance(extractor, NormalizedFlattenExtractor)
    normalizer = agent.transition.obs_normalizer
    th.testing.assert_close(extractor.mean, normalizer.mean.float())
    th.testing.assert_close(extractor.std, normalizer.std.float())
    obs = th.as_tensor(agent.real_data.all_obs()[:5]).float()
    th.testing.assert_close(extractor(obs), ((obs - normalizer.mean.float()) / normalizer.std.float()).clamp(-10, 10))
    # each queued copy keeps the statistics it acted with: the first collected generation 0 before any data
    first, last = (state["features_extractor.mean"] for state in (agent.policy_queue[0], agent.policy_queue[-1]))
    assert not th.equal(first, last)
    agent.save(tmp_path / "mi.zip")
    loaded = MIAgent.load(tmp_path / "mi.zip")
    th.testing.assert_close(loaded.policy.features_extractor.mean, extractor.mean)
    with pytest.raises(ValueError, match="features_extractor_class"):
        MIAgent("MlpPolicy", "Pendulum-v1", normalize_policy_obs=True, policy_kwargs=dict(features_extractor_class=object))


def test_policy_reset_every_starts_a_new_policy_in_the_due_generations(tiny):
    """policy_reset_every=2: generations 3 and 5 train a new policy in their dreams, the others go on with theirs."""
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, policy_reset_every=2, normalize_policy_obs=True, **tiny)
    policy, reset, resets = agent.policy, agent.reset_policy, []

    def spy() -> bool:
        before = {k: v.clone() for k, v in policy.state_dict().items()}
        due = reset()
        resets.append(due)
        assert all(th.equal(agent.policy_queue[-1][k], before[k]) for k in before)  # the queue has the policy that collected
        after = policy.state_dict()
        for name in ("action_net.weight", "value_net.weight", "mlp_extractor.policy_net.0.weight"):
            assert th.equal(after[name], before[name]) is not due, name  # new where due, untouched elsewhere
        if due:
            th.testing.assert_close(policy.log_std, th.full_like(policy.log_std, np.log(0.3 * 2.0)))  # sigma_max, scaled
            assert len(policy.optimizer.state) == 0
        return due

    agent.reset_policy = spy  # type: ignore[method-assign]
    agent.learn(1000)  # five generations of 200 real steps
    assert resets == [False, False, True, False, True]
    assert agent.policy is policy is agent.trpo.policy
    th.testing.assert_close(policy.features_extractor.mean, agent.transition.obs_normalizer.mean.float())  # synced after
    with pytest.raises(ValueError, match="policy_reset_every"):
        MIAgent("MlpPolicy", "Pendulum-v1", policy_reset_every=-1)


def test_queueing_a_gsde_policy_keeps_its_noise_and_the_random_stream(tiny):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, use_sde=True, sde_sample_freq=4, **tiny)
    agent.policy.reset_noise()
    matrix = agent.policy.action_dist.exploration_mat.detach().clone()
    agent.push_policy()
    rng = th.random.get_rng_state()
    queued = agent.queued_policies()[-1]
    assert th.equal(th.random.get_rng_state(), rng)  # the copy drew nothing from the run's generator
    assert th.equal(agent.policy.action_dist.exploration_mat, matrix)  # nor resampled the live policy's noise
    assert queued is not agent.policy and not queued.training
    for (name, theirs), ours in zip(queued.state_dict().items(), agent.policy.state_dict().values(), strict=True):
        assert th.equal(theirs, ours), name


def test_gsde_in_the_dream_the_real_env_and_the_synthetic_rollouts(tiny, tmp_path):
    from stable_baselines3.common.distributions import StateDependentNoiseDistribution

    from sb3_mi.dynamics.rollouts import synthetic_rollouts
    from sb3_mi.real import collect_real

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, use_sde=True, sde_sample_freq=4, **tiny)
    assert agent.trpo.use_sde and isinstance(agent.policy.action_dist, StateDependentNoiseDistribution)
    agent.learn(400)
    assert agent.trpo.num_timesteps > 0 and th.isfinite(agent.policy.log_std).all()
    std = th.exp(agent.policy.log_std)  # the box bounds the entries of gSDE's std matrix
    assert ((std >= 0.1 * 2.0 - 1e-6) & (std <= 0.3 * 2.0 + 1e-6)).all()
    # the real collection draws a new matrix every 4 steps, as SB3's collect_rollouts does
    calls = []
    reset_noise = agent.policy.reset_noise
    agent.policy.reset_noise = lambda n_envs=1: calls.append(n_envs) or reset_noise(n_envs)  # type: ignore[method-assign]
    collect_real(agent, agent._init_callback(None), 16)
    agent.policy.reset_noise = reset_noise  # type: ignore[method-assign]
    assert calls == [1, 1, 1, 1]
    chunk = agent.real_data.generations[-1]
    # synthetic rollouts: one matrix per rollout, so two rollouts from the same start state act differently
    start = chunk.obs[:1].expand(1, 6, -1).clone()
    low, high = (th.as_tensor(bound) for bound in (agent.action_space.low, agent.action_space.high))
    segments = synthetic_rollouts(
        agent.transition, agent.policy, start, th.full((1, 6), 3), 3, agent.imitation.termination_fn, low, high
    )
    first_actions = segments.actions[0, :, 0, 0]
    assert len(th.unique(first_actions)) == 6
    assert agent.policy.action_dist.exploration_matrices.shape[0] == 6
    agent.save(tmp_path / "sde.zip")
    loaded = MIAgent.load(tmp_path / "sde.zip")
    assert loaded.use_sde and loaded.sde_sample_freq == 4 and loaded.trpo.use_sde
    th.testing.assert_close(loaded.policy.log_std, agent.policy.log_std)
    obs = chunk.obs[:3].float().numpy()
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], agent.predict(obs, deterministic=True)[0])
