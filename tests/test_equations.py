"""Each equation of the paper against a small hand-computed case."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_mi.data import steps_to_end, whole_episode_returns
from sb3_mi.dream_learning import revert_bar, standard_error
from sb3_mi.dynamics.critic import Critic, gradient_penalty, hinge_loss, wasserstein_estimate
from sb3_mi.dynamics.normalizer import RunningNormalizer
from sb3_mi.dynamics.ppo import LOG_RATIO_BOUND, gae, ppo_objective, transition_loss
from sb3_mi.dynamics.transition import GaussianTransition


def test_hinge_loss_eq_hinge_wgan_kai():
    # E_real[max(0, 1 - f)] + E_fake[max(0, 1 + f)] with f_real = [2, 0.5], f_fake = [-3, 0]
    # real: max(0,-1)=0, max(0,0.5)=0.5 -> mean 0.25 ; fake: max(0,-2)=0, max(0,1)=1 -> mean 0.5
    loss = hinge_loss(th.tensor([2.0, 0.5]), th.tensor([-3.0, 0.0]), delta=1.0)
    assert loss.item() == pytest.approx(0.75)
    # a margin of 2: real 0 + 1.5 -> 0.75 ; fake 0 + 2 -> 1.0
    assert hinge_loss(th.tensor([2.0, 0.5]), th.tensor([-3.0, 0.0]), delta=2.0).item() == pytest.approx(1.75)


def test_truncation_bounds_the_critic_objective():
    # Eq. (trun-wgan): min(delta, f) + min(delta, -f) is at most 2 delta, the hinge loss at least 0
    f_real, f_fake = th.tensor([100.0]), th.tensor([-100.0])
    assert hinge_loss(f_real, f_fake, 1.0).item() == 0.0
    assert (th.clamp(f_real, max=1.0) + th.clamp(-f_fake, max=1.0)).item() == 2.0


def test_gradient_penalty_of_a_linear_critic():
    # f(x) = w.x has gradient w everywhere: penalty = (||w|| - 1)^2 ; w = (3, 4) -> (5 - 1)^2 = 16
    critic = Critic.__new__(Critic)
    nn.Module.__init__(critic)
    critic.net = nn.Linear(2, 1, bias=False)
    with th.no_grad():
        critic.net.weight.copy_(th.tensor([[3.0, 4.0]]))
    penalty = gradient_penalty(critic, th.randn(8, 2), th.randn(8, 2))
    assert penalty.item() == pytest.approx(16.0)


def test_wasserstein_estimate():
    assert wasserstein_estimate(th.tensor([1.0, 3.0]), th.tensor([-1.0, 0.0])).item() == pytest.approx(2.5)


def test_gae_by_hand():
    # one rollout of 3 steps, the last invalid; gamma = 0.5, lambda = 1
    rewards = th.tensor([[1.0, 2.0, 9.0]])
    values = th.tensor([[0.5, 1.0, 7.0]])
    valid = th.tensor([[True, True, False]])
    adv = gae(rewards, values, valid, gamma=0.5, gae_lambda=1.0)
    # step 1 (last valid): delta = 2 - 1 = 1 -> A1 = 1 ; step 0: delta = 1 + 0.5*1 - 0.5 = 1 -> A0 = 1 + 0.5*1 = 1.5
    assert adv.tolist() == [[1.5, 1.0, 0.0]]
    # lambda = 0: A_t is the one-step TD error
    assert gae(rewards, values, valid, gamma=0.5, gae_lambda=0.0).tolist() == [[1.0, 1.0, 0.0]]


def test_ppo_objective_eq_obj_ppo():
    # ratio r = exp(logp - old): [e^0.5, 1, e^-0.5] ; clip 0.2
    log_prob = th.tensor([0.5, 0.0, -0.5])
    old = th.zeros(3)
    adv = th.tensor([1.0, 2.0, -1.0])
    r = [math.exp(0.5), 1.0, math.exp(-0.5)]
    expected = (min(r[0] * 1, 1.2 * 1) + 2.0 + min(r[2] * -1, 0.8 * -1)) / 3
    assert ppo_objective(log_prob, old, adv, 0.2).item() == pytest.approx(expected)


def test_ppo_objective_is_finite_on_extreme_log_probs():
    # A model whose std sits at its floor: one noisy batch gives log-ratios of +-500, exp(500) overflows float32
    log_prob = th.tensor([500.0, -500.0, 300.0], requires_grad=True)
    old = th.zeros(3)
    adv = th.tensor([-1.0, 1.0, -2.0])  # A < 0 with r >> 1: the unclipped branch r * A is the one min() keeps
    objective = ppo_objective(log_prob, old, adv, 0.2)
    objective.backward()
    assert th.isfinite(objective) and th.isfinite(log_prob.grad).all()
    bound = math.exp(LOG_RATIO_BOUND)
    assert objective.item() == pytest.approx((-bound + 0.8 * 1.0 - 2 * bound) / 3, rel=1e-5)
    assert log_prob.grad.abs().max() == 0.0  # past the bound the ratio is constant: no gradient flows


def test_transition_loss_eq_tloss():
    assert transition_loss(th.tensor(0.3), th.tensor(0.2), eta=10.0).item() == pytest.approx(-0.3 + 2.0)


def test_running_normalizer_matches_numpy():
    data = np.random.default_rng(0).normal(3.0, 2.0, size=(1000, 3))
    norm = RunningNormalizer(3)
    for chunk in np.array_split(data, 7):
        norm.update(th.as_tensor(chunk))
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(axis=0), rtol=1e-10)
    np.testing.assert_allclose(norm.std.numpy(), data.std(axis=0), rtol=1e-10)
    assert norm.count.item() == 1000


def test_transition_predicts_normalised_delta():
    env = gym.make("Pendulum-v1")
    model = GaussianTransition(env.observation_space, env.action_space, net_arch=[8]).eval()  # eval: a fixed spectral norm
    model.obs_normalizer.update(th.tensor([[0.0, 0.0, 0.0], [2.0, 4.0, 6.0]]))  # std = (1, 2, 3)
    obs, next_obs = th.tensor([[1.0, 1.0, 1.0]]), th.tensor([[2.0, 3.0, 4.0]])
    assert model.normalized_delta(obs, next_obs).tolist() == [[1.0, 1.0, 1.0]]
    assert model.to_next_obs(obs, th.tensor([[1.0, 1.0, 1.0]])).tolist() == next_obs.tolist()
    # the L2 term of Eq. (tloss) is the l2 distance of mu to that delta
    mean, _ = model(obs, th.zeros(1, 1))
    assert model.l2_loss(obs, th.zeros(1, 1), next_obs).item() == pytest.approx((mean - 1.0).pow(2).sum().sqrt().item())


def test_log_prob_is_gaussian():
    env = gym.make("Pendulum-v1")
    model = GaussianTransition(env.observation_space, env.action_space, net_arch=[8]).eval()  # eval: a fixed spectral norm
    obs, act = th.zeros(1, 3), th.zeros(1, 1)
    mean, log_std = model(obs, act)
    delta = mean + log_std.exp()  # one std away in every dimension
    expected = (-0.5 - log_std - 0.5 * math.log(2 * math.pi)).sum()
    # float32 terms of order 1 that nearly cancel: compare to float32 precision in absolute terms
    assert model.log_prob(obs, act, delta).item() == pytest.approx(expected.item(), abs=1e-6)


def test_steps_to_end():
    assert steps_to_end(np.array([False, False, True, False, True])).tolist() == [3, 2, 1, 2, 1]


def test_whole_episode_returns_leave_out_the_episodes_cut_by_the_collection():
    # env 0: an episode begun before the collection (2 steps), a whole one (1 + 2), one cut at the end (4)
    # env 1: a whole one (5 + 6 + 7), a whole one-step one (8), then one cut at the end (9)
    rewards = np.array([[1.0, 5.0], [1.0, 6.0], [1.0, 7.0], [2.0, 8.0], [4.0, 9.0]])
    ends = np.array([[False, False], [True, False], [False, True], [True, True], [False, False]])
    starts = np.array([[False, True], [False, False], [True, False], [False, True], [True, True]])
    assert whole_episode_returns(rewards, ends, starts).tolist() == [3.0, 18.0, 8.0]
    assert whole_episode_returns(rewards[:2], ends[:2], np.zeros((2, 2), dtype=bool)).size == 0


def test_revert_bar_drops_by_the_tolerance_and_the_standard_errors_of_the_difference():
    # standard errors: [-100, -120, -80]: std 20 (ddof 1) / sqrt(3); [-100, -140]: std 28.28 / sqrt(2) = 20
    assert standard_error(np.array([-100.0, -120.0, -80.0])) == pytest.approx(20 / math.sqrt(3))
    assert standard_error(np.array([-100.0, -140.0])) == pytest.approx(20.0)
    assert standard_error(np.array([5.0])) == 0.0  # one episode: no spread to read
    # -100 - 0.1 * 100 - 2 * sqrt(3^2 + 4^2) = -120; without the noise term -110; a positive reference alike
    assert revert_bar(-100.0, 3.0, 4.0, tolerance=0.1, noise=2.0) == pytest.approx(-120.0)
    assert revert_bar(-100.0, 3.0, 4.0, tolerance=0.1, noise=0.0) == pytest.approx(-110.0)
    assert revert_bar(200.0, 3.0, 4.0, tolerance=0.1, noise=1.0) == pytest.approx(175.0)


@pytest.mark.parametrize("n_models", [1, 3])
def test_inference_net_follows_the_parameters(n_models):
    # the dream's folded copy of the spectrally normalised net must always equal the net itself, for every member
    env = gym.make("Hopper-v5")
    model = GaussianTransition(env.observation_space, env.action_space, net_arch=[16, 16], n_models=n_models)
    model.obs_normalizer.update(th.randn(100, 11, dtype=th.float64))
    obs, action = th.randn(5, 11, dtype=th.float64), th.rand(5, 3)
    optimizer = th.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(3):
        model.train()
        optimizer.zero_grad()
        model(obs, action)[0].sum().backward()
        optimizer.step()
        model.eval()
        expected = model.to_next_obs(obs, model(obs, action)[0]).detach()
        th.testing.assert_close(model.member_means(obs, action), expected, rtol=1e-5, atol=1e-5)
        th.testing.assert_close(model.predict_mean(obs, action), expected.mean(dim=0), rtol=1e-5, atol=1e-5)
    assert not any("inference" in key for key in model.state_dict())
