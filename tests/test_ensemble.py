"""The ensemble transition (n_models): K members in one batched module, and K = 1 exactly the single model."""

import hashlib
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY
from torch import nn

from sb3_mi import MIAgent
from sb3_mi.dynamics.ensemble import StackedLinear, stacked_mlp
from sb3_mi.dynamics.transition import mlp

REFERENCE = Path(__file__).parent / "data" / "k1_reference.json"


def cpu_model() -> str:
    """:return: The CPU's model name, as /proc/cpuinfo gives it (what benchmarks/sample_efficiency.py records)"""
    lines = Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return names[0] if names else "unknown"


def digest(tensor: th.Tensor) -> str:
    return hashlib.sha256(tensor.detach().cpu().contiguous().numpy().tobytes()).hexdigest()[:16]


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "InvertedPendulum-v5"])
def test_one_member_reproduces_the_single_model_bit_for_bit(env_id):
    """n_models=1 trains exactly the parameters the single-model code (sb3-mi 0.2.0) trained with the same seed."""
    reference = json.loads(REFERENCE.read_text())
    if reference["torch"] != th.__version__:
        pytest.skip(f"reference written with torch {reference['torch']}; bitwise results differ across versions")
    if cpu_model() not in reference["cpus"]:
        pytest.skip(f"no reference for the CPU {cpu_model()!r}: bitwise results differ across CPUs (see {REFERENCE.name})")
    agent = MIAgent("MlpPolicy", env_id, seed=3, n_models=1, **TINY)
    agent.learn(400)
    params = agent.get_parameters()
    digests = {
        f"{name}/{key}": digest(tensor)
        for name, state in params.items()
        if "optimizer" not in name
        for key, tensor in state.items()
        if key not in ("member_error", "moved")  # buffers 0.2.0 did not have
    }
    assert digests == reference["cpus"][cpu_model()][env_id]


def copy_member(stacked: nn.Sequential, single: nn.Sequential, k: int) -> None:
    """Give ``single`` (an ``mlp``) the weights and spectral-norm vectors of member ``k`` of ``stacked``."""
    with th.no_grad():
        for one, many in zip(single, stacked, strict=True):
            if not isinstance(many, StackedLinear):
                continue
            one.bias.copy_(many.bias[k])
            if hasattr(many, "parametrizations"):
                one.parametrizations.weight.original.copy_(many.parametrizations.weight.original[k])
                one.parametrizations.weight[0]._u.copy_(many.parametrizations.weight[0]._u[k])
                one.parametrizations.weight[0]._v.copy_(many.parametrizations.weight[0]._v[k])
            else:
                one.weight.copy_(many.weight[k])


@pytest.mark.parametrize("spectral_norm", [True, False])
def test_batched_forward_equals_separate_forwards(spectral_norm):
    """One forward of K stacked members equals K forwards of single networks with the same weights, training steps too."""
    th.manual_seed(0)
    stacked = stacked_mlp(3, 5, 4, [16, 16], nn.ReLU, spectral_norm)
    singles = [mlp(5, 4, [16, 16], nn.ReLU, spectral_norm) for _ in range(3)]
    for k, single in enumerate(singles):
        copy_member(stacked, single, k)
    x = th.randn(3, 20, 5)
    for _ in range(3):  # training mode: each forward takes a power-iteration step per member
        out = stacked(x)
        for k, single in enumerate(singles):
            th.testing.assert_close(out[k], single(x[k]), rtol=1e-6, atol=1e-6)
    shared = stacked(x[0])  # (batch, in): the same inputs for every member
    th.testing.assert_close(shared[2], singles[2](x[0]), rtol=1e-6, atol=1e-6)


@pytest.fixture(scope="module")
def ensemble_agent():
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, n_models=3, **TINY)
    return agent.learn(400)


def test_members_are_trained_apart(ensemble_agent):
    """Independent initialisations and draws: the members differ after training, and the dream logs their spread."""
    weight = ensemble_agent.transition.net[-1].weight
    assert weight.shape[0] == 3
    assert not th.allclose(weight[0], weight[1]) and not th.allclose(weight[1], weight[2])
    data = ensemble_agent.real_data.last(1)[0]
    errors = ensemble_agent.transition.l2_loss(data.obs, data.actions, data.next_obs)
    assert errors.shape == (3,) and len(set(errors.tolist())) == 3
    assert (ensemble_agent.transition.member_error > 0).all()  # ranked on the newest collection before its fit


def spread_members(agent: MIAgent) -> None:
    """Make member k predict s' = s + 0.1 k (in obs-std units): which member stepped a state is then readable."""
    transition = agent.transition
    with th.no_grad():
        transition.net[-1].weight[:, : transition.obs_dim] = 0.0
        for k in range(transition.n_models):
            transition.net[-1].bias[k, : transition.obs_dim] = 0.1 * k


@pytest.mark.parametrize("dream_member", ["random", "mean", "elite"])
def test_dream_member(dream_member):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, n_models=3, dream_member=dream_member, n_elites=2, **TINY)
    agent.learn(200)
    spread_members(agent)
    agent.transition.member_error.copy_(th.tensor([0.3, 0.1, 0.2]))  # the elites: members 1 and 2
    agent.dynamics.state_clip = None
    agent.dynamics.pop_disagreement()  # forget the training's dream steps
    states = agent.real_data.all_obs()[:300].double()
    next_obs, _, _, _ = agent.dynamics.step(states, th.zeros(len(states), 1), np.random.default_rng(0))
    shift = ((next_obs - states) / agent.transition.obs_normalizer.std)[:, 2]  # thdot: bounded by +-8, far from here
    inside = states[:, 2].abs() < 7.0
    members = th.round(shift[inside] / 0.1)
    if dream_member == "random":
        assert set(members.tolist()) == {0.0, 1.0, 2.0}
    elif dream_member == "elite":
        assert set(members.tolist()) == {1.0, 2.0}
    else:
        th.testing.assert_close(shift[inside], th.full_like(shift[inside], 0.1), rtol=1e-4, atol=1e-4)
    assert agent.dynamics.pop_disagreement() == pytest.approx(0.1, rel=1e-3)  # the std across members of 0, 0.1, 0.2


def test_disagreement_penalty_and_truncation():
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, n_models=3, disagreement_penalty=0.5, **TINY)
    agent.learn(200)
    states = agent.real_data.all_obs()[:50].double()
    actions = th.zeros(len(states), 1)
    members = agent.transition.member_means(states, actions)
    disagreement = agent.dynamics.disagreement(members)
    agent.dynamics.dream_member = "mean"
    next_obs, rewards, _, cut = agent.dynamics.step(states, actions)
    plain = agent.dynamics.reward_fn(states, actions, next_obs).float()
    th.testing.assert_close(rewards, plain - 0.5 * disagreement.float())
    assert not cut.any()
    # the threshold's unit: the members' mean disagreement on real transitions, measured after each model update
    assert agent.dynamics.measure_disagreement(states, actions) == pytest.approx(float(disagreement.mean()))
    agent.dynamics.data_disagreement = 1.0  # thresholds in absolute units here
    agent.dynamics.disagreement_truncate = float(disagreement.median())
    _, _, terminated, cut = agent.dynamics.step(states, actions)
    assert th.equal(cut, (disagreement > disagreement.median()) & ~terminated)


def test_policy_validation_stops_when_most_members_disagree():
    """A hand-built case: the policy's return rises in one member of three only, so the epoch's TRPO iterations stop."""
    agent = MIAgent(
        "MlpPolicy", "Pendulum-v1", seed=0, n_models=3, policy_validation=True, validation_freq=1, **{**TINY, "n_policy": 4}
    )
    agent.learn(200)
    validation = agent.validation
    validation.begin(agent.policy)
    stops = validation.n_stops
    validation.last = th.tensor([-1e9, 1e9, 1e9], dtype=th.float64)  # beaten on member 0 only
    assert validation.stops(agent.policy, 1) and validation.n_stops == stops + 1
    assert validation.last_improved == pytest.approx(1 / 3)
    validation.last = validation.last - 1e9  # beaten everywhere: go on
    assert not validation.stops(agent.policy, 1)
    # in learn: a stop after the first TRPO iteration of each epoch leaves 1 of the n_policy = 4 a generation
    validation.stops = lambda policy, iteration, end: iteration >= 1
    updates = agent.trpo._n_updates
    agent.learn(400, reset_num_timesteps=False)  # two generations
    assert agent.trpo._n_updates - updates == 2


def test_validation_revert_puts_the_policy_back():
    """A failed check with validation_revert restores the parameters of the last passed check, also at an epoch's end."""
    agent = MIAgent(
        "MlpPolicy", "Pendulum-v1", seed=0, policy_validation=True, validation_freq=2, validation_revert=True,
        **{**TINY, "n_policy": 3},
    )  # fmt: skip
    agent.learn(200)
    validation, policy = agent.validation, agent.policy
    validation.begin(policy)
    start = {k: v.clone() for k, v in policy.state_dict().items()}
    with th.no_grad():
        for parameter in policy.parameters():
            parameter.add_(1.0)
    assert not validation.stops(policy, 1)  # not due: nothing checked, nothing restored
    validation.last = validation.last + 1e9  # not beaten: fail, back to the epoch's start
    stops, reverts = validation.n_stops, validation.n_reverts
    assert validation.stops(policy, 2) and (validation.n_stops, validation.n_reverts) == (stops + 1, reverts + 1)
    assert all(th.equal(v, start[k]) for k, v in policy.state_dict().items())
    with th.no_grad():
        policy.log_std.add_(0.5)
    validation.last = validation.last - 1e12  # beaten: passed, the new parameters are the ones kept
    assert not validation.stops(policy, 2)
    kept = {k: v.clone() for k, v in policy.state_dict().items()}
    with th.no_grad():
        policy.log_std.add_(0.5)
    validation.last = validation.last + 1e12
    assert validation.stops(policy, 3, end=True)  # the epoch's end is checked though 3 is not a multiple of 2
    assert validation.n_stops == stops + 1 and validation.n_reverts == reverts + 2  # an end is no stop
    assert all(th.equal(v, kept[k]) for k, v in policy.state_dict().items())
    # in learn: checks at the due iteration and at every epoch's end
    calls, check = [], validation.stops
    validation.stops = lambda policy, iteration, end: calls.append((iteration, end)) or check(policy, iteration, end)
    agent.learn(200, reset_num_timesteps=False)
    assert (2, False) in calls and (3, True) in calls


def test_keep_best_policy_ends_each_epoch_on_its_best_check(monkeypatch):
    """keep_best_policy keeps the best policy of the checks (the epoch's start included) and loads it at the end."""
    import sb3_mi.policy_validation

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, keep_best_policy=True, validation_freq=2, **{**TINY, "n_policy": 3})
    agent.learn(200)
    validation, policy = agent.validation, agent.policy
    assert validation is not None and not validation.stop and validation.n_starts == agent.n_dream_envs
    validation.begin(policy)
    start = {k: v.clone() for k, v in policy.state_dict().items()}
    validation.best_return = -2.0  # the epoch's start scored -2
    scores = iter([-5.0, -1.0, -3.0])  # the next checks' returns: worse than the start, better, worse than that
    monkeypatch.setattr(sb3_mi.policy_validation, "member_returns", lambda *_: th.tensor([next(scores)], dtype=th.float64))
    with th.no_grad():
        policy.log_std.add_(1.0)
    assert not validation.stops(policy, 1)  # not due: nothing checked
    assert not validation.stops(policy, 2)  # -5: worse than the start, but never a stop without policy_validation
    assert not validation.stops(policy, 3, end=True) and validation.n_kept == 0  # -1: the best, the epoch ends on it
    better = {k: v.clone() for k, v in policy.state_dict().items()}
    assert not th.equal(better["log_std"], start["log_std"])
    with th.no_grad():
        policy.log_std.add_(1.0)
    assert not validation.stops(policy, 3, end=True) and validation.n_kept == 1  # -3 < -1: back to the best
    assert all(th.equal(v, better[k]) for k, v in policy.state_dict().items())
    # in learn: checks at the due iteration and at every epoch's end
    monkeypatch.undo()
    calls, check = [], validation.stops
    validation.stops = lambda policy, iteration, end: calls.append((iteration, end)) or check(policy, iteration, end)
    agent.learn(200, reset_num_timesteps=False)
    assert (2, False) in calls and (3, True) in calls and np.isfinite(validation.best_return)
    # with policy_validation's stop as well: a failed check cuts the epoch, which ends on its best policy
    agent.policy_validation = True
    agent._setup_dream(agent.dynamics.reward_fn, agent.dynamics.termination_fn)
    validation, policy = agent.validation, agent.policy
    assert validation is not None and validation.stop and validation.keep_best
    validation.begin(policy)
    best = {k: v.clone() for k, v in policy.state_dict().items()}
    with th.no_grad():
        policy.log_std.add_(1.0)
    validation.best_return, validation.last = 0.0, th.zeros(1, dtype=th.float64)  # the start's return: 0
    monkeypatch.setattr(sb3_mi.policy_validation, "member_returns", lambda *_: -th.ones(1, dtype=th.float64))
    stops = validation.n_stops
    assert validation.stops(policy, 2) and validation.n_stops == stops + 1 and validation.n_kept == 1
    assert all(th.equal(v, best[k]) for k, v in policy.state_dict().items())
    with pytest.raises(ValueError, match="set one of them"):
        MIAgent("MlpPolicy", "Pendulum-v1", policy_validation=True, validation_revert=True, keep_best_policy=True)
    with pytest.raises(ValueError, match="validation_starts"):
        MIAgent("MlpPolicy", "Pendulum-v1", keep_best_policy=True, validation_starts=0)


def test_keep_generation_start_is_a_candidate_of_the_generations_later_epochs(monkeypatch):
    """keep_generation_start scores the generation's first policy in each later epoch's model; it wins if it is best."""
    import sb3_mi.policy_validation

    kwargs = dict(keep_best_policy=True, keep_generation_start=True, validation_freq=2)
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, **kwargs, **{**TINY, "n_policy": 3, "n_epochs": 2})
    calls, begin = [], agent.validation.begin
    agent.validation.begin = lambda policy, new_generation=False: calls.append(new_generation) or begin(policy, new_generation)
    agent.learn(400)  # two generations of two epochs: the first epoch of each is a generation's first
    assert calls == [True, False, True, False]
    validation, policy = agent.validation, agent.policy

    def parameters() -> dict[str, th.Tensor]:
        return {k: v.clone() for k, v in policy.state_dict().items()}

    def same(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
        return all(th.equal(a[k], b[k]) for k in a)

    scores = iter([-2.0, -4.0, -1.0, -3.0, 0.0, -1.0])
    monkeypatch.setattr(sb3_mi.policy_validation, "member_returns", lambda *_: th.tensor([next(scores)], dtype=th.float64))
    start = parameters()
    validation.begin(policy, new_generation=True)  # the generation's start scores -2 in its first model
    assert validation.best_return == -2.0 and same(validation.generation_start, start)
    with th.no_grad():
        policy.log_std.add_(1.0)  # TRPO moved the policy
    moved, kept, won = parameters(), validation.n_kept, validation.n_generation_start_best
    validation.begin(policy)  # the next epoch's model: the policy scores -4, the generation's start -1
    assert validation.best_return == -1.0 and validation.n_generation_start_best == won + 1
    assert same(parameters(), moved)  # scoring the start leaves the policy where TRPO put it
    assert not validation.stops(policy, 3, end=True)  # the epoch's last iterate: -3, worse than the start's -1
    assert same(parameters(), start) and validation.n_kept == kept + 1
    validation.begin(policy)  # a policy that scores 0 beats the generation's start at -1: it stays the best
    assert validation.best_return == 0.0 and validation.n_generation_start_best == won + 1
    with pytest.raises(ValueError, match="keep_generation_start"):
        MIAgent("MlpPolicy", "Pendulum-v1", keep_generation_start=True)


def test_policy_validation_survives_save_and_load(tmp_path):
    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, n_models=2, policy_validation=True, **TINY).learn(200)
    agent.save(tmp_path / "mi")
    loaded = MIAgent.load(tmp_path / "mi", env=gym.make("Pendulum-v1"))
    assert loaded.validation is not None and loaded.validation is not agent.validation
    loaded.learn(200, reset_num_timesteps=False)


def test_ensemble_save_load_gives_identical_dream_steps(ensemble_agent, tmp_path):
    ensemble_agent.save(tmp_path / "mi")
    loaded = MIAgent.load(tmp_path / "mi")
    states = ensemble_agent.real_data.all_obs()[:20].double()
    actions = th.rand(20, 1)
    assert loaded.transition.n_models == 3
    th.testing.assert_close(
        loaded.transition.member_means(states, actions), ensemble_agent.transition.member_means(states, actions)
    )
    th.testing.assert_close(loaded.transition.member_error, ensemble_agent.transition.member_error)
    ensemble_agent.save_replay_buffer(tmp_path / "real")
    loaded.load_replay_buffer(tmp_path / "real")
    steps = [agent.dynamics.step(states, actions, np.random.default_rng(5)) for agent in (ensemble_agent, loaded)]
    for expected, got in zip(*steps, strict=True):
        assert th.equal(expected, got)
    loaded.dynamics.data_disagreement = 1.0
    loaded.reset_dream()  # outside learn(): a loaded agent has no logger, and the members' disagreement is still measured
    assert 0 < loaded.dynamics.data_disagreement < 1


def test_same_seed_same_ensemble():
    params = []
    for _ in range(2):
        agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=4, n_models=2, **TINY).learn(200)
        params.append({k: v.clone() for k, v in agent.transition.state_dict().items()})
    assert all(th.equal(params[0][k], params[1][k]) for k in params[0])


def test_l2_ensemble_and_any_sb3_algorithm_in_its_dream():
    from stable_baselines3 import PPO

    agent = MIAgent("MlpPolicy", "Pendulum-v1", seed=0, n_models=2, model_loss="l2", **TINY).learn(400)
    assert not th.allclose(agent.transition.net[0].weight[0], agent.transition.net[0].weight[1])
    env = agent.make_dream_env()
    PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0).learn(128)


def test_zoo_settings_take_the_ensemble_keys():
    agent = MIAgent.from_zoo("Pendulum-v1", seed=0, n_models=3, dream_member="elite", n_elites=2, policy_validation=True)
    assert agent.transition.n_models == 3 and agent.dynamics.n_elites == 2 and agent.validation is not None
    with pytest.raises(ValueError, match="n_elites"):
        MIAgent("MlpPolicy", "Pendulum-v1", n_models=2, n_elites=3)
    with pytest.raises(ValueError, match="dream_member"):
        MIAgent("MlpPolicy", "Pendulum-v1", n_models=2, dream_member="best")
    with pytest.raises(ValueError, match="set policy_validation=True too"):
        MIAgent("MlpPolicy", "Pendulum-v1", validation_revert=True)


def test_hinge_loss_per_member_counts_only_the_rows_that_exist():
    from sb3_mi.dynamics.critic import hinge_loss, wasserstein_estimate

    f_real = th.tensor([[0.5, 2.0, 100.0], [-1.0, 0.0, 3.0]])
    f_fake = th.tensor([[-2.0, 0.0], [1.0, -5.0]])
    real_mask = th.tensor([[True, True, False], [True, True, True]])  # member 0 has two real rows
    # member 0: mean(relu(1 - [0.5, 2])) = 0.25, mean(relu(1 + [-2, 0])) = 0.5; member 1: (2 + 1 + 0) / 3, (2 + 0) / 2
    th.testing.assert_close(hinge_loss(f_real, f_fake, 1.0, real_mask, None), th.tensor([0.75, 2.0]))
    th.testing.assert_close(wasserstein_estimate(f_real, f_fake, real_mask, None), th.tensor([1.25 + 1.0, 2 / 3 + 2.0]))


def test_one_critic_per_member():
    agent = MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=0, n_models=3, shared_critic=False, **TINY).learn(400)
    assert agent.critic.net[0].weight.shape[0] == 3
    assert not th.allclose(agent.critic.net[0].weight[0], agent.critic.net[0].weight[1])
    stats = agent.imitation.update(agent.real_data, agent.queued_policies())
    assert all(np.isfinite(value) for value in stats.values()) and stats["gradient_penalty"] > 0
    assert agent.model_rollback.total == 0


def test_disagreement_halts_with_the_pessimistic_reward():
    """MOReL's detector: a step the members disagree about past the threshold ends as a termination, halt reward."""
    agent = MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=0, n_models=3, dream_member="mean", **TINY)
    agent.learn(200)
    states = agent.real_data.all_obs()[:50].double()
    actions = th.zeros(len(states), 1)
    disagreement = agent.dynamics.disagreement(agent.transition.member_means(states, actions))
    threshold = float(disagreement.median())
    loaded_threshold = MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=0, n_models=3, dream_member="mean",
                               disagreement_halt=threshold, **TINY)  # fmt: skip
    loaded_threshold.set_parameters(agent.get_parameters())
    loaded_threshold.real_data = agent.real_data
    dynamics = loaded_threshold.dynamics
    dynamics.start_states, dynamics.halt_reward = agent.real_data.all_obs, lambda: -7.0
    dynamics.data_disagreement = 1.0  # thresholds in absolute units here
    _, rewards, terminated, _ = dynamics.step(states, actions)
    over = disagreement > threshold
    assert over.any() and terminated[over].all() and (rewards[over] == -7.0).all()
    assert dynamics.n_halted == int(over.sum())


@pytest.mark.parametrize("model_loss", ["wgan", "l2"])
def test_members_with_ragged_rows(model_loss):
    """InvertedPendulum's terminations and l2_data='queue' give each member a different number of rows: padded, masked."""
    agent = MIAgent("MlpPolicy", "InvertedPendulum-v5", seed=1, n_models=3, l2_data="queue", model_loss=model_loss, **TINY)
    agent.learn(400)
    real, _ = agent.imitation.sample(agent.real_data, agent.queued_policies())
    (obs,), mask = real.member_rows("obs")
    counts = real.valid.flatten(1).sum(1)
    assert mask is not None and len(set(counts.tolist())) > 1  # short segments at episode ends: ragged
    assert th.equal(mask.sum(1), counts) and obs.shape[1] == int(counts.max())
    for k in range(3):  # each member's own rows first, in order, the padding after
        assert th.equal(obs[k, : counts[k]], real.obs[k][real.valid[k]])
    stats = agent.imitation.update(agent.real_data, agent.queued_policies())
    assert all(np.isfinite(value) for value in stats.values()) and agent.model_rollback.total == 0
