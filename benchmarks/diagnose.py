"""
Why does a run's real return fall, or never rise? One row per generation of an MI run, measured at the end of each
real collection, on the data the current policy has just collected and before the model has trained on it:

- the deterministic evaluation return and the (stochastic) return of the collection's episodes;
- the model's 1-step and k-step open-loop error on that FRESH data and on the data it was fitted on (RMS over state
  dimensions in state-std units, the model fed the real actions);
- the dream gap: from real states of the fresh data, the dream's return against the real env's (MuJoCo only);
- the dream's own return and how many dream steps had to be clipped to the state box (per state dimension) in the
  generation that trained the current policy;
- the critic's W1 estimate and the PPO term's share of the transition's gradient (``|g_ppo| / (|g_ppo| + |g_l2|)``);
- the model's std (median of the normalised-delta std on the fresh data), the policy's std, action saturation;
- the share of dream start states that lie near the data the model was fitted on (nearest fitted state within 0.5
  state-std RMS).

    python benchmarks/diagnose.py --env InvertedPendulum-v5 --seeds 0 1 2 --timesteps 20000 --tensorboard logs/diag

Rows go to ``--out`` (JSON lines), one per (seed, generation); ``--plot`` draws every seed's curves.
"""

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from dream_gap import real_env, returns_from
from gradient_noise import term_gradients
from model_error import k_step_errors
from report import append_row, load_rows
from sample_efficiency import evaluate, load_zoo_config, parse_overrides
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger, TensorBoardOutputFormat

from sb3_mi import MIAgent


class Recorder(KVWriter):
    """A logger output that keeps the last dump (the ``mi/`` and ``dream/`` statistics of the last generation)."""

    def __init__(self) -> None:
        self.last: dict[str, Any] = {}

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        self.last = {k: v for k, v in key_values.items() if isinstance(v, int | float | np.floating)}


def episodes_of(record: dict[str, list[np.ndarray]]) -> list[dict[str, th.Tensor]]:
    """:return: The collection's real episodes (obs, actions, next_obs), split at episode ends, env by env"""
    obs, actions, next_obs = (np.stack(record[k]) for k in ("obs", "actions", "next"))
    ends = np.logical_or(np.stack(record["terminated"]), np.stack(record["truncated"]))
    episodes = []
    for env in range(obs.shape[1]):
        start = 0
        for t in [*np.flatnonzero(ends[:, env]), len(ends) - 1]:
            if t >= start:
                part = slice(start, t + 1)
                episodes.append({"obs": th.as_tensor(obs[part, env]), "actions": th.as_tensor(actions[part, env]),
                                 "next_obs": th.as_tensor(next_obs[part, env])})  # fmt: skip
            start = t + 1
    return episodes


def fitted_episodes(agent: MIAgent) -> list[dict[str, th.Tensor]]:
    """:return: The real data of the last q generations (what the model was fitted on) as consecutive stretches"""
    episodes = []
    for chunk in agent.real_data.last(agent.n_queue):
        t = 0
        while t < len(chunk):
            n = int(chunk.steps_to_end[t])
            episodes.append({"obs": chunk.obs[t : t + n], "actions": chunk.actions[t : t + n],
                             "next_obs": chunk.next_obs[t : t + n]})  # fmt: skip
            t += n
    return episodes


class Diagnosis(BaseCallback):
    """
    Measures a row at the end of every real collection of an MIAgent (see the module docstring).

    :param out: JSON-lines file of the rows
    :param seed: The run's seed (written in each row)
    :param eval_env: Env of the deterministic evaluation
    :param max_k: Longest open-loop horizon of the model error
    :param n_gap_starts: Real start states of the dream gap (0: skip it)
    :param recorder: The logger output holding the last generation's statistics
    :param label: Name of the variant (its overrides), written in each row
    """

    def __init__(
        self, out: Path, seed: int, eval_env: Any, max_k: int, n_gap_starts: int, recorder: Recorder, label: str = "mi"
    ) -> None:
        super().__init__()
        self.label = label
        self.out, self.seed, self.eval_env, self.max_k, self.n_gap_starts = out, seed, eval_env, max_k, n_gap_starts
        self.recorder, self.episode_returns, self.start = recorder, [], time.perf_counter()
        self.clipped_before = None
        self.rng = np.random.default_rng(seed)

    def _on_step(self) -> bool:
        self.episode_returns += [info["episode"]["r"] for info in self.locals["infos"] if "episode" in info]
        return True

    @th.no_grad()
    def _on_rollout_end(self) -> None:
        agent: MIAgent = self.model  # type: ignore[assignment]
        fresh, scale = episodes_of(self.locals["record"]), agent.transition.obs_normalizer.std.clone()
        row: dict[str, Any] = dict(
            env=agent.env_id, seed=self.seed, generation=agent.generation, real_steps=agent.num_timesteps, label=self.label
        )
        row["eval_return"], _ = evaluate(agent, self.eval_env, 5, self.seed + 10_000)
        row["collect_return"] = float(np.mean(self.episode_returns)) if self.episode_returns else None
        self.episode_returns = []
        for key, value in self.recorder.last.items():
            if key.split("/")[0] in ("mi", "dream", "train"):
                row[key] = float(value)
        if agent.generation > 0:  # the model exists: the current policy was trained in it
            fresh_err = k_step_errors(agent, fresh, self.max_k, scale)
            fitted_err = k_step_errors(agent, fitted_episodes(agent), self.max_k, scale)
            row.update(model_err_fresh_1=fresh_err[0], model_err_fresh_k=fresh_err[-1])
            row.update(model_err_fitted_1=fitted_err[0], model_err_fitted_k=fitted_err[-1], k=self.max_k)
            obs = th.cat([e["obs"] for e in fresh])
            actions = th.cat([e["actions"] for e in fresh])
            row["model_std_median"] = float(agent.transition(obs, actions)[1].exp().median())
            clipped = agent.dynamics.n_clipped_dims.clone()
            before = self.clipped_before if self.clipped_before is not None else th.zeros_like(clipped)
            row["clipped_per_dim"] = (clipped - before).tolist()
            row["clipped_steps"] = row.get("dream/clipped_states", 0.0) - getattr(self, "_clipped_total", 0.0)
            self._clipped_total, self.clipped_before = row.get("dream/clipped_states", 0.0), clipped
            with th.enable_grad():
                ppo_grad, l2_grad = term_gradients(agent)
            row["ppo_grad_share"] = float(ppo_grad.norm() / (ppo_grad.norm() + l2_grad.norm()))
            starts = agent.dynamics.draw_start_states(self.rng, 256)
            fitted = th.cat([c.obs for c in agent.real_data.last(agent.n_queue)])
            dist = th.cdist(starts / scale, fitted / scale).min(dim=1).values / np.sqrt(starts.shape[1])
            row["starts_near_fitted"] = float((dist < 0.5).float().mean())
            if self.n_gap_starts:
                env = real_env(agent.env_id)
                if hasattr(env.unwrapped, "set_state"):
                    picks = self.rng.integers(len(obs), size=self.n_gap_starts)
                    pairs = np.array([returns_from(agent, env, obs[i : i + 1], 200, True) for i in picks])
                    row.update(gap_real=float(pairs[:, 0].mean()), gap_dream=float(pairs[:, 1].mean()))
                env.close()
        std = agent.policy.log_std.exp() if hasattr(agent.policy, "log_std") else None
        half = th.as_tensor((agent.action_space.high - agent.action_space.low) / 2)
        row["policy_std"] = float((std / half).mean()) if std is not None else None
        obs_all = th.cat([e["obs"] for e in fresh]).float()
        mean_action = agent.policy.get_distribution(obs_all).distribution.mean
        row["mean_action_saturated"] = float((mean_action.abs() >= th.as_tensor(agent.action_space.high)).float().mean())
        row["wall_s"] = round(time.perf_counter() - self.start, 1)
        append_row(self.out, row)
        print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items() if "/" not in k})


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Per-seed curves against real steps, one panel a quantity, one line style a variant (``label``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("eval_return", "deterministic return (5 episodes)"), ("gap_dream", "dream return, 200 steps from fresh states"),
              ("clipped_steps", "clipped dream steps a generation"), ("model_err_fitted_1", "1-step error, fitted data"),
              ("model_err_fresh_1", "1-step error, fresh data"), ("model_err_fresh_k", "10-step error, fresh data"),
              ("mi/w1_estimate", "critic W1 estimate"), ("ppo_grad_share", "PPO share of the gradient")]  # fmt: skip
    labels = sorted({r.get("label", "mi") for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    colors = {seed: f"C{i}" for i, seed in enumerate(seeds)}
    fig, axes = plt.subplots(2, 4, figsize=(18, 7))
    for ax, (key, title) in zip(axes.flat, panels, strict=True):
        for style, label in zip(("-", "--", ":", "-."), labels, strict=False):
            for seed in seeds:
                points = [(r["real_steps"], r[key]) for r in rows
                          if r["seed"] == seed and r.get("label", "mi") == label and r.get(key) is not None]  # fmt: skip
                if points:
                    ax.plot(*zip(*points, strict=True), style, color=colors[seed], marker=".", label=f"{label}, seed {seed}")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("real steps")
        if key.startswith("model_err") or key == "clipped_steps":
            ax.set_yscale("symlog", linthresh=0.01 if key.startswith("model") else 100)
    axes.flat[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    print(f"wrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--timesteps", type=int, default=20_000, help="real steps of each run")
    parser.add_argument("--hyperparams", nargs="+", default=[], metavar="KEY=VALUE", help="override mi.yml")
    parser.add_argument("--max-k", type=int, default=10, help="longest open-loop horizon of the model error")
    parser.add_argument("--gap-starts", type=int, default=16, help="real start states of the dream gap (0: skip)")
    parser.add_argument("--out", type=Path, default=None, help="default: benchmarks/results/diagnose_<env>.jsonl")
    parser.add_argument("--tensorboard", default=None, help="tensorboard folder of the runs (mi/, dream/, train/)")
    parser.add_argument("--label", default=None, help="name of the variant in the rows (default: the overrides)")
    parser.add_argument("--plot", type=Path, default=None)
    parser.add_argument("--plot-only", action="store_true")
    args = parser.parse_args()
    out = args.out or Path(__file__).resolve().parent / "results" / f"diagnose_{args.env}.jsonl"
    if not args.plot_only:
        th.set_num_threads(1)
        overrides = parse_overrides(args.hyperparams, ["mi"])["mi"]
        for seed in args.seeds:
            config = load_zoo_config("mi", args.env, overrides)
            agent = MIAgent(env=config.make_env(seed), seed=seed, **config.kwargs)
            recorder = Recorder()
            formats: list[KVWriter] = [recorder]
            if args.tensorboard:
                formats.append(TensorBoardOutputFormat(f"{args.tensorboard}/{args.env}_seed{seed}"))
            agent.set_logger(Logger(None, formats))
            label = args.label or " ".join(args.hyperparams) or "mi"
            callback = Diagnosis(out, seed, config.make_env(seed, eval_env=True), args.max_k, args.gap_starts, recorder, label)
            agent.learn(args.timesteps, callback=callback)
    if args.plot:
        plot([r for r in load_rows(out) if "generation" in r], args.plot)


if __name__ == "__main__":
    main()
