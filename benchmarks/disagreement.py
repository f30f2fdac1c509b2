"""
Would an ensemble have seen it coming? Along one real episode of a checkpoint's policy, the disagreement of an ensemble
of K transitions fitted by the l2 loss to the checkpoint's real data (``dream/disagreement``'s measure: the std across
members of the next state, in state stds, averaged over dims), beside the checkpoint's own model's one-step error, per
step. If the disagreement rises where the real episode goes wrong and the single model's error does too, the
ensemble's ``disagreement_truncate`` or ``disagreement_penalty`` would have stopped the dream's promise there.

    python benchmarks/disagreement.py --checkpoint /tmp/ckpt_ip/InvertedPendulum-v5_mi_7 --env InvertedPendulum-v5 \\
        --eval-seed 10007 --plot docs/disagreement_InvertedPendulum-v5.png
"""

from typing import Any

import torch as th
from dream_gap import checkpoint_parser, load_checkpoint, one_step_error, real_env, real_episode
from report import append_row

from sb3_mi import MIAgent
from sb3_mi.dream import member_disagreement
from sb3_mi.dynamics import Critic, GaussianTransition
from sb3_mi.dynamics.imitation import ModelImitation


def fitted_ensemble(agent: MIAgent, n_models: int, n_steps: int) -> GaussianTransition:
    """:return: K transitions with the agent's architecture and normaliser, fitted by the l2 loss to all its real data"""
    ensemble = GaussianTransition(agent.observation_space, agent.action_space, **agent.transition_kwargs, n_models=n_models)
    ensemble.obs_normalizer.load_state_dict(agent.transition.obs_normalizer.state_dict())
    ensemble.moved.copy_(agent.transition.moved)  # the dimensions that never moved within a real transition stay put
    fit = ModelImitation(ensemble, Critic(ensemble), agent.dynamics.termination_fn, horizon=agent.horizon,
                         batch_size=agent.model_batch_size, eta=agent.eta, model_loss="l2", l2_data="all")  # fmt: skip
    fit.train()
    fit.fit_l2(agent.real_data, n_steps)
    return ensemble.eval()


def main() -> None:
    parser = checkpoint_parser(__doc__, "benchmarks/results/disagreement.jsonl")
    parser.add_argument("--eval-seed", type=int, default=10_000, help="seed of the real episode")
    parser.add_argument("--n-models", type=int, default=5)
    parser.add_argument("--fit-steps", type=int, default=2000, help="l2 steps of the ensemble on the real data")
    parser.add_argument("--max-steps", type=int, default=1000)
    parser.add_argument("--plot", default=None, help="write the per-step curves to this PNG")
    args = parser.parse_args()
    agent = load_checkpoint(args)
    states, actions, _, _ = real_episode(agent, real_env(args.env), args.eval_seed, args.max_steps)
    episode = {
        name: th.as_tensor(array, dtype=th.float64)
        for name, array in (("obs", states[:-1]), ("actions", actions), ("next_obs", states[1:]))
    }
    ensemble = fitted_ensemble(agent, args.n_models, args.fit_steps)
    with th.no_grad():
        along = member_disagreement(ensemble, ensemble.member_means(episode["obs"], episode["actions"]))
        error = one_step_error(agent.transition, episode["obs"], episode["actions"], episode["next_obs"]).mean(-1)
        data_obs, data_actions, _ = agent.real_data.sample_transitions(2000)
        on_data = member_disagreement(ensemble, ensemble.member_means(data_obs, data_actions))
    p99 = float(on_data.quantile(0.99))
    above = th.nonzero(along > p99).flatten()
    row: dict[str, Any] = {
        "env": args.env, "checkpoint": args.checkpoint, "real_steps": agent.num_timesteps, "eval_seed": args.eval_seed,
        "n_models": args.n_models, "fit_steps": args.fit_steps, "episode_length": len(along),
        "disagreement_on_data": {q: round(float(on_data.quantile(q)), 5) for q in (0.5, 0.9, 0.99)},
        "disagreement_on_data_mean": round(float(on_data.mean()), 5),
        "disagreement_first_100": round(float(along[:100].mean()), 5),
        "disagreement_last_20": round(float(along[-20:].mean()), 5),
        "model_error_first_100": round(float(error[:100].mean()), 5),
        "model_error_last_20": round(float(error[-20:].mean()), 5),
        "first_step_above_data_p99": int(above[0]) if len(above) else None,
        "steps_above_data_p99": len(above),
        "per_step": {"state_0": episode["obs"][:, 0].tolist(), "disagreement": along.tolist(), "model_error": error.tolist()},
    }  # fmt: skip
    print({k: v for k, v in row.items() if k != "per_step"})
    append_row(args.out, row)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        axes[0].plot(episode["obs"][:, 0].numpy())
        axes[0].set_ylabel("state dim 0")
        axes[1].plot(along.numpy(), label=f"{args.n_models}-member disagreement")
        axes[1].axhline(p99, color="gray", ls="--", label="99th percentile on the real data")
        axes[1].set_yscale("log")
        axes[1].legend()
        axes[2].plot(error.numpy(), color="C3")
        axes[2].set_ylabel("checkpoint model's\n1-step error")
        axes[2].set_yscale("log")
        axes[2].set_xlabel("step of the real episode")
        fig.suptitle(f"{args.env}, {agent.num_timesteps} real steps, episode seed {args.eval_seed}")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)


if __name__ == "__main__":
    main()
