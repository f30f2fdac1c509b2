"""real_candidates (not in the paper): the real env chooses among the copies of the policy its last dream training kept."""

import itertools

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger

from sb3_mi import MIAgent
from sb3_mi.candidates import CandidateScoring, candidate_marks
from sb3_mi.data import RealTransitions
from sb3_mi.real import collect_real


def test_candidate_marks_are_evenly_spaced_and_end_on_the_training():
    assert candidate_marks(40, 2) == [20, 40]
    assert candidate_marks(40, 3) == [13, 27, 40]
    assert candidate_marks(40, 1) == [40]
    assert candidate_marks(2, 5) == [1, 2]  # fewer iterations than candidates: one copy an iteration


def test_geometric_candidate_marks_are_early_and_end_on_the_training():
    assert candidate_marks(100, 2, "geometric") == [10, 100]  # 100 ** (1/2), 100 ** (2/2)
    assert candidate_marks(100, 3, "geometric") == [5, 22, 100]  # 4.64, 21.5, 100
    assert candidate_marks(40, 1, "geometric") == [40]
    assert candidate_marks(2, 5, "geometric") == [1, 2]


@pytest.mark.parametrize("spacing, kept", [("even", [50, 100]), ("geometric", [10, 100])])
def test_a_training_keeps_its_copies_at_the_marks_of_its_spacing(tiny, spacing, kept):
    """A 100-iteration training (the callback calls keep_candidate after each): the copies are the policy as it was
    after the marks' iterations, after the training's start."""
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, real_candidates=2, real_candidate_spacing=spacing, **tiny)
    agent.end_candidates(None)  # a collection's end: the policy is the next training's start
    for iteration in range(1, 101):
        agent.policy.action_net.bias.data.fill_(float(iteration))
        agent.keep_candidate(iteration, 100)
    biases = [float(state["action_net.bias"][0]) for state in agent.real_candidate_states[1:]]
    assert len(agent.real_candidate_states) == 3 and biases == kept


def test_the_best_score_is_chosen_ties_to_the_newer_and_none_scored_keeps_the_newest():
    scoring = CandidateScoring([None, None, None], n_envs=1)  # type: ignore[list-item]  # no candidate acts here
    scoring.episode_returns = {0: [5.0], 1: [5.0], 2: [3.0]}
    assert scoring.choose() == 1 and scoring.current == 1
    assert CandidateScoring([None, None], n_envs=2).choose() == 1  # type: ignore[list-item]


class MeanAction:
    """A candidate whose mean action is one number, for CandidateScoring without a network."""

    def __init__(self, action: float) -> None:
        self.action = action

    def get_distribution(self, obs: th.Tensor) -> "MeanAction":
        self.n = len(obs)
        return self

    def get_actions(self, deterministic: bool = False) -> th.Tensor:
        assert deterministic
        return th.full((self.n, 1), self.action)


def test_with_real_candidate_episodes_each_candidate_is_scored_by_the_mean_of_its_episodes_in_rounds():
    """real_candidate_episodes 2, two candidates, one env, two-step episodes: the episodes go 0, 1, 0, 1, each by its
    candidate's mean action; the choice waits for the fourth and ranks the means (30 against 20), where the first
    round alone (10 against 30) would have chosen the other. Hand-computed returns: 5 + 5, 15 + 15, 25 + 25, 5 + 5."""
    scoring = CandidateScoring([MeanAction(-1.0), MeanAction(1.0)], n_envs=1, episodes=2)  # type: ignore[list-item]
    assert list(scoring.pending) == [0, 1, 0, 1]
    obs, acted, chosen_at = th.zeros(1, 3), [], []
    for step, reward in enumerate((5.0, 5.0, 15.0, 15.0, 25.0, 25.0, 5.0, 5.0, 7.0)):
        actions = th.zeros(1, 1)
        by = scoring.act(obs, actions, np.array([step % 2 == 0]))
        acted.append((int(by[0]), float(actions[0, 0])))
        if scoring.observe(np.array([reward]), np.array([step % 2 == 1])):
            chosen_at.append(step)
    assert [a for a, _ in acted[:8]] == [0, 0, 1, 1, 0, 0, 1, 1]
    assert [x for _, x in acted[:8]] == [-1.0, -1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0]
    assert scoring.episode_returns == {0: [10.0, 50.0], 1: [30.0, 10.0]} and scoring.scores == {0: 30.0, 1: 20.0}
    assert chosen_at == [7] and scoring.chosen == 0
    assert acted[8] == (0, 0.0)  # after the choice the env acts by the agent's policy, now the chosen candidate


def test_with_real_candidates_average_the_start_is_ranked_by_its_re_scores_since_it_was_chosen(tiny):
    """real_candidates_average: the start's scores of the collections it stayed on are averaged with this one's; the score
    that chose a policy is left out, so a new start begins with none."""
    scoring = CandidateScoring([None, None, None], n_envs=1, start_scores=[50.0])  # type: ignore[list-item]
    scoring.episode_returns = {0: [100.0], 1: [90.0], 2: [80.0]}
    assert scoring.ranking() == {0: 75.0, 1: 90.0, 2: 80.0} and scoring.choose() == 1
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, real_candidates=2, real_candidates_average=True, **tiny)
    agent.set_logger(Logger(None, []))

    def collection(scores: dict[int, float]) -> CandidateScoring:
        scoring = CandidateScoring([None, None, None], 1, agent.real_start_scores)  # type: ignore[list-item]
        scoring.episode_returns = {j: [score] for j, score in scores.items()}
        scoring.choose()
        agent.end_candidates(scoring)
        return scoring

    assert collection({0: -500.0, 1: -300.0, 2: -400.0}).chosen == 1 and agent.real_start_scores == []
    assert collection({0: -200.0, 1: -250.0, 2: -260.0}).chosen == 0 and agent.real_start_scores == [-200.0]
    assert agent.logger.name_to_value["real/start_mean_return"] == -200.0
    assert collection({0: -300.0, 1: -240.0, 2: -260.0}).chosen == 1  # -250 against -240: the start's mean loses
    assert agent.logger.name_to_value["real/start_mean_return"] == -250.0 and agent.real_start_scores == []
    assert collection({0: -100.0, 1: -120.0, 2: -150.0}).chosen == 0 and agent.real_start_scores == [-100.0]
    assert collection({1: -120.0, 2: -150.0}).chosen == 1  # the start unscored (a collection cut short): the rest


def test_only_imitable_steps_start_real_segments_and_a_change_of_policy_ends_a_stretch():
    """One env, 6 steps, no episode end: steps 2-4 are the queued policy's. Real segments start there only, and the
    stretch of consecutive transitions ends at step 4 (step 5 is another policy's), so no segment crosses into it."""
    data, n = RealTransitions(), 6
    zeros = np.zeros((n, 1), dtype=bool)
    imitable = np.array([[False], [False], [True], [True], [True], [False]])
    obs = np.arange(n, dtype=np.float32).reshape(n, 1, 1)
    chunk = data.add(0, obs, np.zeros((n, 1, 1)), np.zeros((n, 1)), obs + 1, zeros, zeros, zeros, imitable=imitable)
    assert chunk.steps_to_end.tolist() == [2, 1, 3, 2, 1, 1]
    assert chunk.segment_starts is not None and chunk.segment_starts.tolist() == [2, 3, 4]
    starts, lengths = data.sample_segments(chunk, 200, 5, generator=th.Generator().manual_seed(0))
    assert set(starts.tolist()) == {2, 3, 4} and th.equal(lengths, 5 - starts)
    chunk.trim_front(3)  # the buffer's cap drops the oldest three steps: the starts follow
    assert chunk.segment_starts.tolist() == [0, 1]
    everything = data.add(1, obs, np.zeros((n, 1, 1)), np.zeros((n, 1)), obs + 1, zeros, zeros, zeros, imitable=~zeros)
    assert everything.segment_starts is None  # all the queued policy's: anywhere, as without real_candidates


def test_each_candidate_acts_one_episode_by_its_mean_action_and_the_best_goes_on(tiny):
    """InvertedPendulum-v5, 2 envs, three candidates (the actions' biases apart): the episodes that begin first take the
    candidates in order, each by its mean action; once all three are scored the best (ties to the newer) is the policy
    (it explores from then on), the steps of the others are not imitated, and it is the next training's start."""
    env = make_vec_env("InvertedPendulum-v5", n_envs=2, seed=0)
    agent = MIAgent("MlpPolicy", env, seed=0, real_candidates=2, **tiny)
    _, callback = agent._setup_learn(1000)
    states = []
    for bias in (-0.4, 0.0, 0.4):
        agent.policy.action_net.bias.data.fill_(bias)
        states.append({k: v.clone() for k, v in agent.policy.state_dict().items()})
    agent.real_candidate_states = [{k: v.clone() for k, v in state.items()} for state in states]  # the newest is the policy
    collect_real(agent, callback, 200)
    chunk, values = agent.real_data.generations[-1], agent.logger.name_to_value
    scores = {j: values[f"real/candidate_{j}_return"] for j in range(3)}
    chosen = max(scores, key=lambda j: (scores[j], j))
    assert values["real/chosen_candidate"] == chosen and values["real/chosen_return"] == scores[chosen]
    for name, value in agent.policy.state_dict().items():
        assert th.equal(value, states[chosen][name]), name
    assert len(agent.real_candidate_states) == 1 and agent.real_candidates_kept == 0  # the next training's start
    for name, value in agent.real_candidate_states[0].items():
        assert th.equal(value, states[chosen][name]), name
    means = []
    for state in states:
        agent.policy.load_state_dict(state)
        means.append(np.clip(agent.policy.predict(chunk.obs.numpy(), deterministic=True)[0], -3.0, 3.0))
    episodes, starts = {}, chunk.episode_starts.numpy()
    for block in range(2):  # each env's 100 steps are contiguous; both begin with a new episode
        first = 100 * block
        ends = np.flatnonzero((chunk.steps_to_end[first : first + 100] == 1).numpy()) + first
        bounds = [first, *(ends + 1)]
        episodes[block] = [(a, b) for a, b in itertools.pairwise(bounds) if starts[a]]
    order = [episodes[0][0], episodes[1][0], *episodes[0][1:2], *episodes[1][1:2]]  # the first steps of both envs
    scored = sorted(order, key=lambda ab: (ab[0] % 100, ab[0]))[:3]  # the candidates' episodes in the order they began
    imitable = set(chunk.segment_starts.tolist()) if chunk.segment_starts is not None else set(range(200))
    for j, (a, b) in enumerate(scored):
        np.testing.assert_allclose(chunk.actions[a:b].numpy(), means[j][a:b], atol=1e-6)
        assert float(chunk.rewards[a:b].sum()) == pytest.approx(scores[j])
        assert set(range(a, b)) <= imitable if j == chosen else not set(range(a, b)) & imitable


def test_with_gsde_the_chosen_policy_explores_by_matrices_of_its_own_std(tiny):
    """gSDE (use_sde): once the choice is made mid-collection, the exploration matrices are sampled again from the chosen
    policy's std, not left as the policy before it sampled them until the next sde_sample_freq step."""
    agent = MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=0, real_candidates=2, use_sde=True, sde_sample_freq=-1, **tiny)
    _, callback = agent._setup_learn(1000)
    states = []
    for log_std in (-2.0, -1.0, 0.0):  # the candidates' stds apart; the newest (the policy) is the last
        agent.policy.log_std.data.fill_(log_std)
        states.append({k: v.clone() for k, v in agent.policy.state_dict().items()})
    agent.real_candidate_states = [{k: v.clone() for k, v in state.items()} for state in states]
    samples, reset_noise = [], agent.policy.reset_noise

    def recorded(n_envs: int = 1) -> None:
        reset_noise(n_envs)
        samples.append((agent.num_timesteps, float(agent.policy.log_std.detach().mean())))

    agent.policy.reset_noise = recorded  # type: ignore[method-assign]
    collect_real(agent, callback, 300)
    chunk, chosen = agent.real_data.generations[-1], int(agent.logger.name_to_value["real/chosen_candidate"])
    third_end = int(np.flatnonzero(chunk.steps_to_end.numpy() == 1)[2]) + 1  # the three candidates' episodes end here
    assert samples[0] == (0, 0.0)  # the collection's start, by the policy (sde_sample_freq -1: never again)
    assert samples[1:] == [(third_end, [-2.0, -1.0, 0.0][chosen])]


@pytest.mark.parametrize("average", [False, True])
def test_real_candidates_in_learn_choose_each_generation_and_return_the_choice(tiny, tmp_path, average, recorder):
    """Pendulum-v1 (200-step episodes), 600 real steps a generation, two copies kept a training: every collection after
    the first scores three candidates and queues the chosen one; with real_revert_last learn returns on the last choice,
    and a save keeps the candidates (and, with real_candidates_average, the start's re-scores; the spacing; with
    real_candidate_episodes 2 the 1,200-step collections score each candidate by two episodes)."""
    spacing, episodes = ("geometric", 2) if average else ("even", 1)
    agent = MIAgent(
        "MlpPolicy", "Pendulum-v1", seed=0, real_candidates=2, real_revert_last=True, real_candidates_average=average,
        real_candidate_spacing=spacing, real_candidate_episodes=episodes, **{**tiny, "n_real_steps": 600 * episodes},
    )  # fmt: skip
    agent.set_logger(Logger(None, [recorder]))
    for budget in (600 * episodes, 1200 * episodes, 1800 * episodes):
        agent.learn(budget - agent.num_timesteps, reset_num_timesteps=False)
        logs = recorder.dumps[-1]  # the last collection's (learn returned on it)
        if budget == 600 * episodes:  # the first collection has nothing to choose from
            assert not any(key.startswith("real/cand") for key in logs)
        else:  # the start and the two copies of the last training, one 200-step episode each
            assert {f"real/candidate_{j}_return" for j in range(3)} <= set(logs) and logs["real/chosen_candidate"] in (0, 1, 2)
            for name, value in agent.policy_queue[-1].items():
                assert th.equal(value, agent.policy.state_dict()[name]), name  # the chosen policy is queued
        assert agent.real_check_pending and len(agent.real_candidate_states) == 1  # learn returned on the choice
    assert agent.generation == 3
    assert all(chunk.segment_starts is not None for chunk in agent.real_data.generations[1:])
    agent.save(tmp_path / "mi.zip")
    loaded = MIAgent.load(tmp_path / "mi.zip")
    assert loaded.real_candidates == 2 and len(loaded.real_candidate_states) == 1
    assert loaded.real_candidates_average == average and loaded.real_start_scores == agent.real_start_scores
    assert loaded.real_candidate_spacing == spacing and loaded.real_candidate_episodes == episodes
    for name, value in loaded.real_candidate_states[0].items():
        assert th.equal(value, agent.real_candidate_states[0][name]), name


def test_candidate_scores_read_a_runs_logs_of_either_option(tmp_path, capsys):
    """benchmarks/candidate_scores.py on scripted tensorboard logs: a run with candidates (its start scored again each
    collection) and one with the reverts (the start a reference's old score); --out rows replot with --rows."""
    import sys
    from pathlib import Path

    from stable_baselines3.common.logger import TensorBoardOutputFormat

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from candidate_scores import main, read_scores, summary

    keys = ("real/candidate_0_return", "real/candidate_1_return", "real/candidate_2_return", "real/chosen_candidate")
    logs = {
        "cand": [  # start, middle, end; chosen (the third collection ended before the end's episode)
            dict(zip(keys, (0.0, -50.0, 100.0, 2), strict=True)),
            dict(zip(keys, (60.0, 80.0, 20.0, 1), strict=True)),
            {keys[0]: 90.0, keys[1]: 10.0, keys[3]: 0},
        ],
        "revert": [
            {"real/generation_return": 5.0, "real/reference_return": 5.0, "real/reverts": 0},
            {"real/generation_return": -20.0, "real/reference_return": 5.0, "real/reverts": 1},
            {"real/generation_return": 30.0, "real/reference_return": 30.0, "real/reverts": 1},
        ],
    }
    for name, dumps in logs.items():
        writer = TensorBoardOutputFormat(str(tmp_path / name))
        for step, values in enumerate(dumps, start=1):
            writer.write(values, dict.fromkeys(values), step=4000 * step)
        writer.close()
    cand, revert = read_scores(tmp_path / "cand"), read_scores(tmp_path / "revert")
    assert cand[2] == {"real_steps": 12000, "start": 90.0, "successors": [10.0, None], "chosen": 0, "rescored": True}
    stats = summary(cand)
    assert stats["beaten"] == 2 and stats["successor_1_median_minus_start"] == -50.0
    assert stats["successor_2_median_minus_start"] == 30.0  # (100 - 0, 20 - 60): the third collection scored no end
    assert stats["rescore_minus_score_mean"] == -15.0 and stats["rescore_abs_mean"] == 25.0  # 60 - 100, 90 - 80
    assert [r["chosen"] for r in revert] == [0, 1] and [r["start"] for r in revert] == [5.0, 5.0]
    assert summary(revert) == {"collections": 2, "beaten": 1, "successor_1_median_minus_start": 0.0}
    rows, png = tmp_path / "rows.jsonl", tmp_path / "p.png"
    main(["--tb", str(tmp_path / "cand"), str(tmp_path / "revert"), "--out", str(rows)])
    main(["--rows", str(rows), "--plot", str(png)])
    assert png.is_file() and capsys.readouterr().out.count("'beaten': 2") == 2
    with pytest.raises(ValueError, match="not a run of either option"):
        read_scores(tmp_path)
