"""
HalfCheetah-v5 on its back: for each generation of a checkpoint's real data, the share of steps the cheetah spent
flipped (its pitch, observation 1, the root's rotation about y, beyond pi/2 either way) and its mean forward velocity
(observation 8). A policy that flips the cheetah early goes on learning from a back-down body: it may still run on its
back (about 1,000 a 1,000-step episode) or not move at all, where the upright seeds reach 2,000-3,000. Read from the
``.real.pkl`` files ``benchmarks/sample_efficiency.py`` and ``benchmarks/lever_screen.py`` write beside their
checkpoints; with ``--episodes N``, the checkpoint's own deterministic policy also runs N episodes (reset with seeds
10000, 10001, ..., whatever the run's seed: not the sweeps' evaluation episodes), and its share on its back and return
are printed beside::

    python benchmarks/flips.py --episodes 2 \\
        --checkpoints benchmarks/results/screen/HalfCheetah-v5/ckpt/entry/HalfCheetah-v5_mi_0
"""

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from dream_gap import real_episode
from report import append_row
from stable_baselines3.common.save_util import load_from_pkl

from sb3_mi.data import RealTransitions

PITCH, FORWARD_VELOCITY = 1, 8  # HalfCheetah-v5's observation: qpos[1:] (rootz, rooty, 6 joints), then qvel


def flipped_share(data: RealTransitions) -> list[tuple[float, float]]:
    """
    :param data: An MIAgent's real transitions on HalfCheetah-v5
    :return: For each stored generation, the share of its steps with ``|pitch| > pi / 2`` and the mean forward velocity
    """
    out = []
    for chunk in data.generations:
        obs = chunk.obs.double().numpy()
        if obs.shape[1] != 17:
            raise ValueError(f"HalfCheetah-v5's observations have 17 dimensions, these have {obs.shape[1]}")
        out.append((float(np.mean(np.abs(obs[:, PITCH]) > np.pi / 2)), float(obs[:, FORWARD_VELOCITY].mean())))
    return out


def policy_flips(checkpoint: Path, episodes: int) -> tuple[float, float]:
    """
    :param checkpoint: Path (without suffix) of an MIAgent zip trained on HalfCheetah-v5
    :param episodes: Deterministic episodes to run, on seeds 10000, 10001, ...
    :return: The share of their steps with ``|pitch| > pi / 2`` and their mean return
    """
    from sb3_mi import MIAgent

    agent, env = MIAgent.load(checkpoint.with_name(checkpoint.name + ".zip"), device="cpu"), gym.make("HalfCheetah-v5")
    flipped, steps, returns = 0, 0, []
    for episode in range(episodes):
        states, _, rewards, _ = real_episode(agent, env, 10000 + episode)
        flipped, steps = flipped + int(np.sum(np.abs(states[1:, PITCH]) > np.pi / 2)), steps + len(rewards)
        returns.append(sum(rewards))
    env.close()
    return flipped / steps, float(np.mean(returns))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoints", nargs="+", type=Path, required=True, help="paths of .real.pkl, without suffix")
    parser.add_argument("--out", type=Path, default=None, help="JSON-lines file to append a row per checkpoint to")
    parser.add_argument("--episodes", type=int, default=0, help="deterministic episodes of each checkpoint's policy")
    args = parser.parse_args()
    for checkpoint in args.checkpoints:
        data = load_from_pkl(checkpoint.with_name(checkpoint.name + ".real.pkl"))
        shares = flipped_share(data)
        steps = len(data)
        cells = " ".join(f"{share:.2f}/{velocity:+.2f}" for share, velocity in shares)
        print(f"{checkpoint} ({steps} real steps), per generation flipped share / forward velocity: {cells}")
        row = {"env": "HalfCheetah-v5", "checkpoint": str(checkpoint), "real_steps": steps}
        row.update(flipped=[s for s, _ in shares], forward_velocity=[v for _, v in shares])
        if args.episodes:
            row["policy_flipped"], row["policy_return"] = policy_flips(checkpoint, args.episodes)
            share, mean = row["policy_flipped"], row["policy_return"]
            print(f"  its deterministic policy, {args.episodes} episodes:", end=" ")
            print(f"{share:.2f} of the steps on its back, return {mean:.1f}")
        if args.out is not None:
            append_row(args.out, row)


if __name__ == "__main__":
    main()
