"""
How much signal the two terms of Eq. (tloss) carry: the gradients of the PPO term (-L_PPO on the critic's pseudo-reward)
and of the l2 term (eta L_l2) with respect to the transition's parameters, on several independent batches drawn the way
a model update draws them. A term whose gradient points the same way from batch to batch (cosine near 1) carries
signal; one whose cosine is near 0 is mostly noise, and with Adam its noise also shrinks the step the other term gets.

    python benchmarks/gradient_noise.py --checkpoint benchmarks/results/ckpt/HalfCheetah-v5_mi_0 --env HalfCheetah-v5

``--checkpoint`` is the path without suffix of an MIAgent zip and its real data, as benchmarks/sample_efficiency.py
writes them after each budget.
"""

import itertools
import json

import numpy as np
import torch as th
from dream_gap import checkpoint_parser, load_checkpoint
from report import append_row

from sb3_mi import MIAgent
from sb3_mi.dynamics.ppo import ppo_objective
from sb3_mi.dynamics.rollouts import pack_rows


def term_gradients(agent: MIAgent) -> tuple[th.Tensor, th.Tensor]:
    """:return: The flat gradients of -L_PPO and of eta L_l2 on one freshly drawn batch (the model is not stepped)"""
    imitation, transition = agent.imitation, agent.transition
    real, fake = imitation.sample(agent.real_data, agent.queued_policies())
    assert fake is not None, "the gradient noise of the PPO term needs model_loss='wgan'"
    _, _, advantages_all, _ = imitation.advantages(fake)
    assert fake.deltas is not None
    (obs, actions, deltas, advantages), mask = pack_rows([fake.obs, fake.actions, fake.deltas, advantages_all], fake.valid)
    log_prob = transition.log_prob(obs, actions, deltas)
    ppo_loss = -ppo_objective(log_prob, log_prob.detach(), advantages, imitation.clip_range, mask).sum()
    (real_obs, real_actions, real_next), real_mask = real.member_rows("obs", "actions", "next_obs")
    l2_loss = imitation.eta * transition.l2_loss(real_obs, real_actions, real_next, real_mask).sum()
    params = [p for p in transition.parameters() if p.requires_grad]
    grads = [th.autograd.grad(loss, params, allow_unused=True, materialize_grads=True) for loss in (ppo_loss, l2_loss)]
    ppo_grad, l2_grad = (th.cat([g.flatten() for g in grad]) for grad in grads)
    return ppo_grad, l2_grad


def cosine(a: th.Tensor, b: th.Tensor) -> float:
    """:return: The cosine of the angle between two flat vectors"""
    return float(a @ b / (a.norm() * b.norm() + 1e-12))


def main() -> None:
    parser = checkpoint_parser(__doc__, "benchmarks/results/gradient_noise.jsonl")
    parser.add_argument("--n-batches", type=int, default=6, help="independent batches")
    args = parser.parse_args()
    agent = load_checkpoint(args)
    agent.imitation.train()
    grads = [term_gradients(agent) for _ in range(args.n_batches)]
    pairs = list(itertools.combinations(range(args.n_batches), 2))
    row = {
        "env": args.env,
        "checkpoint": args.checkpoint,
        "real_steps": agent.num_timesteps,
        "eta": agent.eta,
        "model_batch_size": agent.model_batch_size,
        "n_batches": args.n_batches,
        "ppo_grad_norm": float(np.mean([g[0].norm().item() for g in grads])),
        "l2_grad_norm": float(np.mean([g[1].norm().item() for g in grads])),
        "ppo_cosine_between_batches": float(np.mean([cosine(grads[i][0], grads[j][0]) for i, j in pairs])),
        "l2_cosine_between_batches": float(np.mean([cosine(grads[i][1], grads[j][1]) for i, j in pairs])),
        "ppo_l2_cosine_same_batch": [round(cosine(p, q), 3) for p, q in grads],
    }
    print(json.dumps(row, indent=2))
    append_row(args.out, row)


if __name__ == "__main__":
    main()
