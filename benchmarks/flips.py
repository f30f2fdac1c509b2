"""
HalfCheetah-v5 on its back: for each generation of a checkpoint's real data, the share of steps the cheetah spent
flipped (its pitch, observation 1, the root's rotation about y, beyond pi/2 either way) and its mean forward velocity
(observation 8). A policy that flips the cheetah early goes on learning from a back-down body: it may still run on its
back (about 1,000 a 1,000-step episode) or not move at all, where the upright seeds reach 2,000-3,000. Read from the
``.real.pkl`` files ``benchmarks/sample_efficiency.py`` and ``benchmarks/lever_screen.py`` write beside their
checkpoints::

    python benchmarks/flips.py --checkpoints benchmarks/results/screen/HalfCheetah-v5/ckpt/entry/HalfCheetah-v5_mi_0
"""

import argparse
from pathlib import Path

import numpy as np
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoints", nargs="+", type=Path, required=True, help="paths of .real.pkl, without suffix")
    parser.add_argument("--out", type=Path, default=None, help="JSON-lines file to append a row per checkpoint to")
    args = parser.parse_args()
    for checkpoint in args.checkpoints:
        data = load_from_pkl(checkpoint.with_name(checkpoint.name + ".real.pkl"))
        shares = flipped_share(data)
        steps = int(sum(len(chunk) for chunk in data.generations))
        cells = " ".join(f"{share:.2f}/{velocity:+.2f}" for share, velocity in shares)
        print(f"{checkpoint} ({steps} real steps), per generation flipped share / forward velocity: {cells}")
        if args.out is not None:
            row = {"env": "HalfCheetah-v5", "checkpoint": str(checkpoint), "real_steps": steps}
            append_row(args.out, {**row, "flipped": [s for s, _ in shares], "forward_velocity": [v for _, v in shares]})


if __name__ == "__main__":
    main()
