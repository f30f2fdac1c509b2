"""
Model quality: open-loop k-step error of the MI model against the same network trained by the l2 loss alone, and the
Wasserstein-1 distance between real and synthetic (s, a, s') estimated by an independent critic.

    python benchmarks/model_error.py --env InvertedPendulum-v5 --timesteps 5000 --seed 0 --plot docs/model_error_ip.png

Three models: MI (``model_loss="wgan"``), an l2-only agent trained with the same settings and seed on the data its
own policy collected (``l2``: the ablation as a user would run it), and the same l2-only network trained on exactly the
MI agent's real data, generation by generation with the same window and number of updates (``l2_same_data``: only the
loss differs). Held-out trajectories come from the MI agent's final policy (stochastic, std clipped as in training) in
the real env. The k-step error is the RMS over state dimensions of (s_hat_{t+k} - s_{t+k}) / sigma_n, the model fed
the real actions, averaged over start points with at least k steps left in their episode.
"""

import argparse

import gymnasium as gym
import numpy as np
import torch as th
from report import append_row
from stable_baselines3.common.logger import configure

from sb3_mi import MIAgent
from sb3_mi.dynamics.critic import Critic, gradient_penalty, wasserstein_estimate


def held_out_episodes(agent: MIAgent, env_id: str, n_steps: int, seed: int) -> list[dict[str, th.Tensor]]:
    """:return: Real episodes (obs, actions, next_obs) of the agent's stochastic policy, ``n_steps`` steps in all"""
    env, episodes, steps = gym.make(env_id), [], 0
    obs, _ = env.reset(seed=seed)
    current: dict[str, list] = {"obs": [], "actions": [], "next_obs": []}
    while steps < n_steps:
        action, _ = agent.predict(obs, deterministic=False)
        next_obs, _, terminated, truncated, _ = env.step(action)
        for key, value in zip(current, (obs, action, next_obs), strict=True):
            current[key].append(value)
        steps += 1
        obs = next_obs
        if terminated or truncated or steps == n_steps:
            episodes.append({key: th.as_tensor(np.array(values)) for key, values in current.items()})
            current = {key: [] for key in current}
            obs, _ = env.reset()
    return episodes


@th.no_grad()
def k_step_errors(agent: MIAgent, episodes: list[dict[str, th.Tensor]], max_k: int, scale: th.Tensor) -> list[float]:
    """:return: For k = 1..max_k, the open-loop RMS error after k model steps in units of ``scale`` (NaN if no data)"""
    sums, counts = np.zeros(max_k), np.zeros(max_k)
    for episode in episodes:
        length = len(episode["obs"])
        if length == 0:
            continue
        states = episode["obs"]  # every start point at once, rolled forward together
        for k in range(min(max_k, length)):
            n = length - k
            states = agent.transition.predict_mean(states[:n], episode["actions"][k : k + n])
            error = ((states - episode["next_obs"][k : k + n]) / scale).pow(2).mean(dim=-1).sqrt()
            sums[k] += error.sum().item()
            counts[k] += n
    return [float(s / c) if c else float("nan") for s, c in zip(sums, counts, strict=True)]


def l2_on_the_same_data(mi_agent: MIAgent, env_id: str, seed: int, kwargs: dict) -> MIAgent:
    """
    :return: An l2-only agent whose transition was trained on the MI agent's real data as MI's was: generation by
        generation, each followed by ``n_epochs`` x ``n_transition`` updates on the last q generations
    """
    agent = MIAgent("MlpPolicy", env_id, seed=seed, model_loss="l2", **kwargs)
    agent.set_logger(configure(None, []))
    for generation in mi_agent.real_data.generations:
        agent.real_data.append(generation)
        agent.transition.observe(generation.obs, generation.next_obs)
        agent.push_policy()  # only the queue's length matters to the l2 loss: it sets the window of generations
        for _ in range(agent.n_epochs):
            agent.train_transition(agent.n_transition)
    return agent


def independent_w1(agent: MIAgent, episodes: list[dict[str, th.Tensor]], n_updates: int = 2000) -> float:
    """
    Train a fresh critic by the WGAN-GP objective (no hinge) to separate real triples from the model's triples on the
    same (s, a) (s' from the model's mean), and return its final estimate E_real f - E_model f of W1.
    """
    obs = th.cat([e["obs"] for e in episodes])
    actions = th.cat([e["actions"] for e in episodes])
    real = Critic.features(agent.transition, obs, actions, th.cat([e["next_obs"] for e in episodes]))
    fake = Critic.features(agent.transition, obs, actions, agent.transition.predict_mean(obs, actions))
    critic = Critic(agent.transition, net_arch=(64, 64))
    optimizer = th.optim.Adam(critic.parameters(), lr=1e-3, betas=(0.5, 0.9))
    for _ in range(n_updates):
        idx = th.randint(len(real), (256,))
        loss = -wasserstein_estimate(critic(real[idx]), critic(fake[idx])) + 10.0 * gradient_penalty(
            critic, real[idx], fake[idx]
        )
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with th.no_grad():
        return wasserstein_estimate(critic(real), critic(fake)).item()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--timesteps", type=int, default=5000, help="real steps each agent trains for")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-k", type=int, default=50)
    parser.add_argument("--held-out-steps", type=int, default=3000)
    parser.add_argument("--hyperparams", nargs="*", default=[], help="MIAgent keywords for both agents, key=value")
    parser.add_argument("--out", default="benchmarks/results/model_error.jsonl")
    parser.add_argument("--plot", default=None, help="PNG of error against k")
    args = parser.parse_args()
    th.set_num_threads(1)
    kwargs = {key: eval(value) for key, value in (item.split("=", 1) for item in args.hyperparams)}
    agents = {loss: MIAgent("MlpPolicy", args.env, seed=args.seed, model_loss=loss, **kwargs) for loss in ("wgan", "l2")}
    for agent in agents.values():
        agent.learn(args.timesteps)
    agents["l2_same_data"] = l2_on_the_same_data(agents["wgan"], args.env, args.seed, kwargs)
    episodes = held_out_episodes(agents["wgan"], args.env, args.held_out_steps, seed=10_000 + args.seed)
    scale = agents["wgan"].transition.obs_normalizer.std  # one yardstick for both models
    row = {"env": args.env, "timesteps": args.timesteps, "seed": args.seed, "hyperparams": kwargs, "models": {}}
    for loss, agent in agents.items():
        errors = k_step_errors(agent, episodes, args.max_k, scale)
        row["models"][loss] = {"k_step_error": errors, "w1_independent_critic": independent_w1(agent, episodes)}
        shown = " ".join(f"k={k} {errors[k - 1]:.4f}" for k in (1, 10, 20, 50) if k <= len(errors))
        print(f"{loss:5s} error {shown} W1 {row['models'][loss]['w1_independent_critic']:.4f}")
    append_row(args.out, row)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for loss, label in (("wgan", "MI (WGAN + l2)"), ("l2", "l2 only, own data"), ("l2_same_data", "l2 only, MI's data")):
            ax.plot(range(1, args.max_k + 1), row["models"][loss]["k_step_error"], label=label)
        ax.set(xlabel="open-loop steps k", ylabel="RMS error / state std", title=f"{args.env}, {args.timesteps} real steps")
        ax.set_yscale("log")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
