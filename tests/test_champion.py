"""real_champion_at (not in the paper): a policy set aside as the champion while a new one learns; learn returns the best."""

import pytest
import torch as th
from stable_baselines3.common.logger import Logger

from sb3_mi import MIAgent
from sb3_mi.candidates import CandidateScoring
from sb3_mi.policies import policy_state


def same(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
    return a.keys() == b.keys() and all(th.equal(a[name], b[name]) for name in a)


def test_the_champion_is_scored_beside_the_candidates_of_a_learn_calls_last_collection_only(tiny):
    """Three candidates and a champion: the last collection scores the champion too, placed before the newest (the policy,
    which the envs not scoring act by). If it scores best, the policy is the champion and the line's best candidate is
    kept aside (ties to the newer); the next learn call puts that line back. Other collections never see the champion."""
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, real_candidates=2, real_revert_last=True, real_champion_at=0, **tiny)
    agent.set_logger(Logger(None, []))
    states = []
    for bias in (-0.4, 0.0, 0.4, 0.8):  # three candidates of the line (the newest is the policy), then the champion
        agent.policy.action_net.bias.data.fill_(bias)
        states.append(policy_state(agent.policy))
    agent.policy.load_state_dict(states[2])
    agent.real_champion = states[3]
    agent.real_candidate_states = states[:3]
    scoring = agent.candidate_scoring(n_envs=1, final=False)
    assert scoring is not None and len(scoring.modules) == 3 and agent.real_champion_index is None
    scoring = agent.candidate_scoring(n_envs=1, final=True)
    assert scoring is not None and len(scoring.modules) == 4 and agent.real_champion_index == 2
    assert scoring.current == 3  # the envs not scoring act by the policy, the line's newest
    assert list(scoring.pending) == [2, 0, 1, 3]  # the champion scored first: a collection cut short has its score
    rounds = CandidateScoring([None] * 3, n_envs=1, episodes=2)  # type: ignore[list-item]
    rounds.put_first(1)
    assert list(rounds.pending) == [1, 0, 2, 1, 0, 2]  # first in every round of real_candidate_episodes
    assert same(scoring.modules[2].state_dict(), states[3]) and same(scoring.modules[3].state_dict(), states[2])
    scoring.episode_returns = {0: [-900.0], 1: [-300.0], 2: [-100.0], 3: [-300.0]}
    assert scoring.choose() == 2
    agent.adopt_candidate(scoring)
    agent.end_candidates(scoring)
    assert same(policy_state(agent.policy), states[3])  # learn returns with the champion
    assert agent.real_line is not None and same(agent.real_line, states[2])  # the line's best: -300 twice, the newer
    values = agent.logger.name_to_value
    assert values["real/champion_return"] == -100.0 and values["real/champion_chosen"] == 1 and agent.n_champion_chosen == 1
    agent.restore_line()
    assert same(policy_state(agent.policy), states[2]) and agent.real_line is None
    assert len(agent.real_candidate_states) == 1 and same(agent.real_candidate_states[0], states[2])
    agent.real_candidate_states = states[:3]  # the champion scored under the line: the line's choice, nothing kept aside
    scoring = agent.candidate_scoring(n_envs=1, final=True)
    assert scoring is not None
    scoring.episode_returns = {0: [-900.0], 1: [-200.0], 2: [-700.0], 3: [-300.0]}
    scoring.choose()
    agent.adopt_candidate(scoring)
    assert same(policy_state(agent.policy), states[1]) and agent.real_line is None


def test_real_champion_at_crowns_once_and_a_new_policy_learns_from_there(tiny, tmp_path, recorder):
    """Pendulum-v1, 800 real steps a generation (four 200-step episodes), the champion at 800 real steps with a discount
    switch there: the first learn call has no champion; the second crowns the policy its first collection checked and a
    new initialisation trains, at the new discount, and its last collection scores the champion (four candidates); the
    third does not crown again. A save keeps the champion and the line kept aside."""
    agent = MIAgent(
        "MlpPolicy", "Pendulum-v1", seed=0, real_candidates=2, real_revert_last=True, gamma=0.999,
        gamma_schedule={800: 0.99}, real_champion_at=800, **{**tiny, "n_real_steps": 800},
    )  # fmt: skip
    agent.set_logger(Logger(None, [recorder]))
    agent.learn(800, reset_num_timesteps=False)
    assert agent.real_champion is None and "real/champion_return" not in recorder.dumps[-1]
    checked = policy_state(agent.policy)
    agent.learn(800, reset_num_timesteps=False)
    assert agent.real_champion is not None and same(agent.real_champion, checked)
    assert agent.trpo_kwargs["gamma"] == 0.99
    values = recorder.dumps[-1]  # the last collection's logs (learn returned on it)
    assert [dump["real/champion_crowned_at"] for dump in recorder.dumps if "real/champion_crowned_at" in dump] == [800]
    assert {f"real/candidate_{j}_return" for j in range(4)} <= set(values) and "real/champion_return" in values
    champion_chosen = values["real/champion_chosen"] == 1
    assert same(policy_state(agent.policy), checked) == champion_chosen
    assert (agent.real_line is not None) == champion_chosen
    agent.save(tmp_path / "mi.zip")
    loaded = MIAgent.load(tmp_path / "mi.zip", env="Pendulum-v1")
    assert loaded.real_champion_at == 800 and loaded.real_champion is not None and same(loaded.real_champion, checked)
    assert (loaded.real_line is None) == (agent.real_line is None)
    agent.policy.action_net.bias.data.fill_(3.0)
    line, restored = agent.real_line or policy_state(agent.policy), []  # the line the third call must train from
    agent.real_line, restore_line = line, agent.restore_line

    def recorded() -> None:
        restore_line()
        restored.append(same(policy_state(agent.policy), line))

    agent.restore_line = recorded  # type: ignore[method-assign]
    agent.learn(800, reset_num_timesteps=False)
    assert restored == [True] and agent.num_timesteps == 2400
    assert same(agent.real_champion, checked)  # crowned once
    assert [dump["real/champion_crowned_at"] for dump in recorder.dumps if "real/champion_crowned_at" in dump] == [800]


def test_real_champion_at_needs_the_candidates_and_the_last_check(tiny):
    with pytest.raises(ValueError, match="real_candidates >= 1 and real_revert_last=True"):
        MIAgent("MlpPolicy", "Pendulum-v1", real_champion_at=1000, real_candidates=2, **tiny)
    with pytest.raises(ValueError, match="real_champion_at"):
        MIAgent("MlpPolicy", "Pendulum-v1", real_champion_at=-1, real_candidates=2, real_revert_last=True, **tiny)
