"""The real env's check of the dream's policies (MIAgent's real_revert_* and real_score_episodes), end to end."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_mi import MIAgent


def test_real_revert_tolerance_puts_back_the_last_policy_the_real_env_did_not_score_lower(tiny, tmp_path):
    """The real returns of generations 1-5 are scripted -100, -50, -500, -60, -40: with tolerance 0.1 the third and
    fourth generations (below -50 - 5) train the second generation's policy again, the others their own; with
    real_revert_shrink 0.5 their TRPO iterations an epoch go 4, 4, 2, 1, 2."""
    tiny.update(n_policy=4, n_epochs=2)
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, real_revert_tolerance=0.1, real_revert_shrink=0.5, **tiny)
    policy, revert, scripted, reverts = agent.policy, agent.revert_on_real_drop, iter([-100, -50, -500, -60, -40]), []
    dream_steps, iterations = [], []

    def spy() -> bool:
        dream_steps.append(agent.trpo.num_timesteps)
        # the collection of 200 steps is one whole Pendulum episode, the one the Monitor saw
        assert agent.real_returns.shape == (1,) and agent.real_returns[0] == pytest.approx(agent.ep_info_buffer[-1]["r"])
        agent.real_returns = np.array([float(next(scripted))])
        before = {k: v.clone() for k, v in policy.state_dict().items()}
        reference = None if agent.real_reference is None else {k: v.clone() for k, v in agent.real_reference.items()}
        reverted = revert()
        reverts.append(reverted)
        kept = reference if reverted else before
        assert kept is not None and all(th.equal(policy.state_dict()[k], kept[k]) for k in kept)
        assert all(th.equal(agent.real_reference[k], kept[k]) for k in kept)  # type: ignore[index]
        assert len(policy.optimizer.state) == 0 or not reverted
        iterations.append(agent.policy_iterations)
        return reverted

    agent.revert_on_real_drop = spy  # type: ignore[method-assign]
    agent.learn(1000)  # five generations of 200 real steps
    assert reverts == [False, False, True, True, False]
    assert iterations == [4, 4, 2, 1, 2]
    per_iteration = tiny["n_steps"] * tiny["n_dream_envs"]  # dream steps of one TRPO iteration
    # the last generation's steps, and one vector step of the rollout the loop stops in
    steps = [*np.diff(dream_steps).tolist(), agent.trpo.num_timesteps - dream_steps[-1] - tiny["n_dream_envs"]]
    assert steps == [2 * n * per_iteration for n in iterations]
    assert agent.n_real_reverts == 2 and agent.real_reference_return == -40
    assert agent.policy is policy is agent.trpo.policy
    del agent.revert_on_real_drop  # the spy is not saved
    agent.save(tmp_path / "mi.zip")
    loaded = MIAgent.load(tmp_path / "mi.zip")
    assert loaded.n_real_reverts == 2 and loaded.real_reference_return == -40
    assert all(th.equal(loaded.real_reference[k], v) for k, v in agent.real_reference.items())  # type: ignore[union-attr,index]


def test_real_revert_noise_lets_a_drop_within_the_scores_noise_pass(tiny):
    """Reference: returns -100, -120, -80 (score -100, standard error 11.55). The next collection -100, -140 (score
    -120, standard error 20) is under tolerance 0.1's bar (-110), not under the bar one standard error of the
    difference lower (-110 - 23.09): reverted without real_revert_noise, kept with it."""
    from stable_baselines3.common.logger import configure

    for noise, reverted in ((0.0, True), (1.0, False)):
        agent = MIAgent("MlpPolicy", "Pendulum-v1", real_revert_tolerance=0.1, real_revert_noise=noise, **tiny)
        agent.set_logger(configure(None, []))
        for returns in ([-100.0, -120.0, -80.0], [-100.0, -140.0]):
            agent.policy_queue.append({k: v.clone() for k, v in agent.policy.state_dict().items()})
            agent.real_returns = np.array(returns)
            result = agent.revert_on_real_drop()
        assert result is reverted and agent.n_real_reverts == int(reverted)
        assert agent.real_reference_return == (-100.0 if reverted else -120.0)
        assert agent.real_reference_se == pytest.approx(11.547 if reverted else 20.0, abs=1e-3)
        assert agent.logger.name_to_value["real/revert_bar"] == pytest.approx(-110.0 - noise * 23.094, abs=1e-3)


def test_real_revert_after_gain_reverts_nothing_before_a_policy_beats_the_first(tiny):
    """Scores 0 (the first policy), -54, -430, 207, -75, 710. Without real_revert_after_gain the first score sets the
    bar: -54 and -430 go back to the first policy, then -75 to the 207 one. With it, -54 and -430 become the reference
    (no policy has beaten the first yet), 207 beats it and arms the bar, and -75 alone goes back."""
    from stable_baselines3.common.logger import configure

    for after_gain, expected in ((False, [False, True, True, False, True, False]), (True, [False] * 4 + [True, False])):
        agent = MIAgent("MlpPolicy", "Pendulum-v1", real_revert_tolerance=0.1, real_revert_after_gain=after_gain, **tiny)
        agent.set_logger(configure(None, []))
        reverts, armed, references = [], [], []
        for score in (0.0, -54.0, -430.0, 207.0, -75.0, 710.0):
            agent.policy_queue.append({k: v.clone() for k, v in agent.policy.state_dict().items()})
            agent.real_returns = np.array([score])
            reverts.append(agent.revert_on_real_drop())
            armed.append(agent.logger.name_to_value.get("real/revert_armed"))
            references.append(agent.real_reference_return)
        assert reverts == expected and agent.n_real_reverts == sum(expected) and agent.real_reference_return == 710.0
        if after_gain:
            assert armed == [0, 0, 0, 1, 1, 1] and references == [0.0, -54.0, -430.0, 207.0, 207.0, 710.0]
        else:
            assert armed == [None] * 6 and references == [0.0, 0.0, 0.0, 207.0, 207.0, 710.0]


def test_real_revert_last_returns_the_policy_the_last_collection_scored(tiny, tmp_path):
    """Same seed, three generations: with real_revert_last, learn returns the policy the third collection scored (the
    one it collected with, or the reference it reverted to), which is the reference the run without it keeps while its
    dream trains the policy on; a loaded agent's next learn call trains on that collection first, then checks again."""
    agents = {}
    for last in (True, False):
        agents[last] = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, real_revert_tolerance=0.1, real_revert_last=last, **tiny)
        agents[last].learn(600)
    checked, trained = agents[True], agents[False]
    assert checked.generation == trained.generation == 3 and checked.real_check_pending and not trained.real_check_pending
    assert checked.n_real_reverts == trained.n_real_reverts and checked.real_reference_return == trained.real_reference_return
    assert trained.real_reference is not None
    for name, value in checked.policy.state_dict().items():
        assert th.equal(value, trained.real_reference[name]), name
    one_generation = tiny["n_steps"] * tiny["n_dream_envs"] * tiny["n_policy"] * checked.n_epochs
    stop = tiny["n_dream_envs"]  # the vector step of the rollout a learn call stops in
    assert checked.trpo.num_timesteps == 2 * one_generation + stop
    assert trained.trpo.num_timesteps == 3 * one_generation + stop
    checked.save(tmp_path / "mi.zip")
    checked.save_replay_buffer(tmp_path / "real.pkl")
    loaded = MIAgent.load(tmp_path / "mi.zip", env=make_vec_env("Pendulum-v1", seed=1))
    loaded.load_replay_buffer(tmp_path / "real.pkl")
    assert loaded.real_check_pending
    dream_steps = loaded.trpo.num_timesteps
    loaded.learn(200, reset_num_timesteps=False)  # the third collection's generation, then the fourth's check
    assert loaded.num_timesteps == 800 and loaded.generation == 4 and len(loaded.real_data) == 800
    assert loaded.real_check_pending and loaded.trpo.num_timesteps == dream_steps + one_generation + stop


def test_real_score_episodes_act_by_the_mean_action_and_alone_score_the_policy(tiny):
    """InvertedPendulum-v5, 2 envs, real_score_episodes=1: in each collection, each env's first episode that begins in
    it acts by the policy's mean action (the steps of an episode begun before it explore), the later ones explore, and
    real_returns holds the returns of the mean-action episodes alone (the second collection begins mid-episode)."""
    from sb3_mi.real import collect_real

    env = make_vec_env("InvertedPendulum-v5", n_envs=2, seed=0)
    agent = MIAgent("MlpPolicy", env, seed=0, real_score_episodes=1, real_revert_tolerance=0.1, **tiny)
    _, callback = agent._setup_learn(1000)
    low, high = agent.action_space.low, agent.action_space.high
    for collection in range(2):
        collect_real(agent, callback, 120)
        chunk, returns = agent.real_data.generations[-1], []
        with th.no_grad():
            mean = np.clip(agent.policy.predict(chunk.obs.numpy(), deterministic=True)[0], low, high)
        for block in range(2):  # each env's 60 steps are contiguous
            rows = slice(60 * block, 60 * (block + 1))
            starts = np.flatnonzero(chunk.episode_starts[rows].numpy())
            ends = np.flatnonzero((chunk.steps_to_end[rows] == 1).numpy())  # an end, or the chunk's last step
            first, last = starts[0], ends[ends >= starts[0]][0]
            assert (first == 0) == (collection == 0) and last < 59  # the second collection begins mid-episode
            acts_by_mean = np.isclose(chunk.actions[rows].numpy(), mean[rows]).all(axis=1)
            assert acts_by_mean[first : last + 1].all() and not acts_by_mean[:first].any()
            assert not acts_by_mean[last + 1 :].any()  # the later episodes explore
            returns.append(float(chunk.rewards[rows][first : last + 1].sum()))
        np.testing.assert_allclose(agent.real_returns, returns)
    assert agent.logger.name_to_value["real/mean_action_return"] == pytest.approx(np.mean(returns))
    with pytest.raises(ValueError, match="real_score_episodes"):
        MIAgent("MlpPolicy", "Pendulum-v1", real_score_episodes=-1)


def test_real_revert_pin_keeps_the_reference_generation_matched(tiny, tmp_path):
    """Scores -100, -500, -500, -500: the first collection's policy (generation 0) stays the reference through three
    reverts. The model imitation matches the queue's generations [0], [0, 1], then [1, 2] and [2, 3] without
    real_revert_pin; with it [0], [0, 1], [0, 2], [0, 3], the oldest entry the reference's data and frozen policy. With
    l2_data="queue" the L2 fit after each collection draws from the same generations."""
    matched, fitted = {}, {}
    for pin in (False, True):
        agent = MIAgent(
            "MlpPolicy", "Pendulum-v1", seed=0, real_revert_tolerance=0.1, real_revert_pin=pin, l2_data="queue", **tiny
        )
        revert, update, scripted, seen = agent.revert_on_real_drop, agent.imitation.update, iter([-100, -500, -500, -500]), []
        fit_l2, fitted[pin] = agent.imitation.fit_l2, []

        def scripted_revert(revert=revert, scripted=scripted, agent=agent) -> bool:
            agent.real_returns = np.array([float(next(scripted))])
            return revert()

        def spy(data, policies, chunks=None, update=update, seen=seen, agent=agent):
            assert chunks is not None and len(chunks) == len(policies)
            reference = agent.real_reference
            assert reference is not None
            oldest = policies[0].state_dict()
            seen.append(([chunk.index for chunk in chunks], all(th.equal(oldest[k], reference[k]) for k in reference)))
            return update(data, policies, chunks)

        def fit_spy(data, n_steps, chunks=None, fit_l2=fit_l2, fitted=fitted[pin]):
            fitted.append([chunk.index for chunk in chunks or []])
            return fit_l2(data, n_steps, chunks)

        agent.revert_on_real_drop, agent.imitation.update = scripted_revert, spy  # type: ignore[method-assign]
        agent.imitation.fit_l2 = fit_spy  # type: ignore[method-assign]
        agent.learn(800)
        assert agent.n_real_reverts == 3 and agent.real_reference_generation == 0
        matched[pin] = [seen[i] for i in range(0, len(seen), tiny["n_transition"] * agent.n_epochs)]
    assert [indices for indices, _ in matched[False]] == [[0], [0, 1], [1, 2], [2, 3]] == fitted[False]
    assert matched[True] == [([0], True), ([0, 1], True), ([0, 2], True), ([0, 3], True)]
    assert fitted[True] == [[0], [0, 1], [0, 2], [0, 3]]
    assert [reference for _, reference in matched[False]] == [True, True, False, False]
    del agent.revert_on_real_drop, agent.imitation.update, agent.imitation.fit_l2  # the spies are not saved
    agent.save(tmp_path / "mi.zip")
    loaded = MIAgent.load(tmp_path / "mi.zip")
    assert loaded.real_revert_pin and loaded.real_reference_generation == 0
    for bad in (dict(), dict(real_revert_tolerance=0.1, n_queue=1)):
        with pytest.raises(ValueError, match="real_revert_pin"):
            MIAgent("MlpPolicy", "Pendulum-v1", real_revert_pin=True, **bad)
