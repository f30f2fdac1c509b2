# Model Imitation (sb3_mi.MIAgent) hyperparameters in rl-zoo3 format.
#
#   python -m sb3_mi.zoo train --algo mi --env Hopper-v5 -conf sb3_mi.zoo_hyperparams
#
# n_epochs (N), eta, n_transition, n_policy, horizon ("horizon for model update") and ent_coef ("entropy
# regularization") are the paper's appendix table ("Hyperparameters", tab:hyper), one entry per column, on current
# gymnasium ids. Everything not listed takes MIAgent's defaults (sigma_min=0.1 and sigma_max=0.3 are the paper's
# fixed values; lambda_gp=10 its gradient-penalty weight). `n_timesteps` counts REAL env steps: the paper trains
# for at most 140k steps, so the MuJoCo budgets are 100k and the small tasks get less.
# No `normalize:` here: MI normalises states itself (paper, "Implementation Details"), and a VecNormalize in front
# would rescale rewards and observations under the learned model while it is being fit.
# Master copy: sb3_mi/zoo_hyperparams/ (the top-level zoo_hyperparams/ is a symlink to it).

# Used by rl-zoo3 for any env id not listed below (the table's most common values)
default:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_epochs: 1
  eta: 10.0
  n_transition: 100
  n_policy: 20
  horizon: 15
  ent_coef: !!float 1e-5

# Ant-v5 adds the 78 contact forces to the observation by default; the paper's benchmark (and Ant-v4, where the
# rl-zoo3 TRPO/PPO settings were tuned) observe 27 dims without them: switched off here and in trpo.yml/ppo.yml
Ant-v5:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_epochs: 5
  eta: 15.0
  n_transition: 200
  n_policy: 20
  horizon: 20
  ent_coef: !!float 1e-5
  env_kwargs:
    include_cfrc_ext_in_observation: false

# eta: the paper's table says 1. Our l2 term is SLBO's norm ||mu - delta||_2 on normalised deltas, whose scale
# against the PPO term need not match the authors' code: measured here (seed 0) eta=1 let the PPO term undo the fit
# (one-step model error 0.45 -> 1.0 state-stds, eval return 1000 -> 2 between 2k and 4k real steps); eta=10 reached
# 1000 at 4k real steps and stayed there. See CHANGELOG.md.
# clip_terminates with state_clip 0.1 (not in the paper): a dream step that leaves the real data's box widened by 10%
# ends the episode as a termination (reward 0 here). Why: with a model that fits (n_l2_steps, l2_data), the policies
# that still failed drifted with the cart (1-step error 0.01 state-stds, dream and real agree for 50+ steps) until it
# hit the rail at x = +-1, where the model, which has almost no data of it, lets the cart run on past the rail with the
# pole up: the dream promised 1000 where the real env gave 50 (seed 0: 114 / 134 at 5k / 10k real steps). See
# docs/BENCHMARKS.md.
# n_models 5 with disagreement_halt 2 and model_batch_size 13 (not in the paper, which trains one model): five members,
# and a dream step where they disagree more than twice their spread on the real data ends as a termination (MOReL's
# halt; reward 0 here). Why: with one model (sb3-mi 0.2.0, 10 seeds) two seeds fell back, seed 7 from 1000 to 520 at
# 20k real steps as its cart drifted to the rail over ~500 steps, where the single model kept promising the whole
# episode; the members disagree there ~180 steps before the rail. With these settings all 10 seeds held 1000 at 5k,
# 10k, 15k and 20k on 0.3.0 (an AMD machine; on this Intel machine, below, seed 8 of five dipped at 5k).
# model_batch_size 13: 13 rollouts per member and queued policy, 65 an update against the single model's 64, so an
# update costs what it did (1279-1290 s for 20k real steps, as 0.2.0's 1250 s). See docs/BENCHMARKS.md.
# dream_horizon 1000 (sb3-mi 0.4.0; not in the paper, which does not give the dream's episode length; MIAgent's default
# is 200): the dream's episodes are as long as the real env's. Why: the failures left with 200 came after the dream's
# horizon (seed 8 of 0.4.0's rerun fell at ~365 steps at 5k real steps, 0.2.0's seed 7 drifted to the rail over ~500);
# with 1000 the policy trains on the whole episode (dream episodes of 250-920 steps on average from the second
# generation). The same dream steps a generation, so the same cost. Measured here (Intel Xeon, 10 seeds): every seed
# at 1000 at 5k, 10k, 15k and 20k real steps; with 200, seed 8 of 5 rerun at 365 at 5k, and with keep_best_policy
# instead of the horizon seeds 7 and 9 at 161 (5k) and 845 (10k). See docs/BENCHMARKS.md.
InvertedPendulum-v5:
  n_timesteps: !!float 2e4
  policy: 'MlpPolicy'
  n_epochs: 1
  eta: 10.0
  n_transition: 100
  n_policy: 50
  horizon: 15
  ent_coef: !!float 1e-5
  clip_terminates: true
  state_clip: 0.1
  n_models: 5
  disagreement_halt: 2.0
  model_batch_size: 13
  dream_horizon: 1000

# n_real_steps 4000, use_sde with sde_sample_freq 64, real_candidates 2 and real_revert_last (sb3-mi 0.4.0; none in the
# paper, which does not say how many real steps a generation takes; MIAgent's defaults are 1000, False, 0 and False):
# 4,000 real steps a generation (SLBO collects 10,000 a stage), gSDE exploration (one noise matrix per 64 steps), and the
# real env choosing how far to follow each dream training: the next collection scores the policy the training began
# from and its copies after half and after all of the training's TRPO iterations by one mean-action episode each and
# goes on with the best; the last collection of the budget only chooses. Why: once Hopper's policy hops, a dream
# training breaks it in the real env (from a hopping 100k policy, 2,292 -> 900-1,400 real after 40-100 TRPO iterations,
# docs/BENCHMARKS.md nineteenth part), and without the choice the run ends on such a training. Measured (code 8c82843, AMD
# EPYC, 6 seeds): 249 / 343 / 453 / 1,261 / 2,049 at 10k / 20k / 30k / 50k / 100k real steps, against the zoo's PPO 816
# / 992 / 751 at 20k / 50k / 100k (Welch p 0.11 under it at 20k, 0.53 at 50k, 0.02 above it at 100k) and TRPO 250 / 869
# / 1,768 (p 0.02, 0.42, 0.75); the table's settings alone at 1,000 real steps a generation 414 at 20k and 439 at 30k (2
# seeds, never run further: ~3 hours a 100k run, against ~80 minutes here). See docs/BENCHMARKS.md.
# For a budget of 50k real steps or fewer, add gamma 0.999 (the dream's discount; the zoo's PPO for Hopper uses it):
# the hopper learns to stand for 1,000 steps by 10k-20k and stays a stand. Measured (code 0a8dc48 and before, AMD EPYC):
# 963 at 20k on 10 seeds (nine stand; this entry 343, the zoo's PPO 758, p 0.15) and 1,042 at 50k on 8 (PPO 688, p
# 0.059; this entry 1,147, p 0.75), but 1,059 at 100k on 2 seeds against this entry's 2,112 (p 0.012): the entry is
# for its n_timesteps, 100k. docs/BENCHMARKS.md, twenty-eighth part.
Hopper-v5:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_epochs: 10
  eta: 10.0
  n_transition: 100
  n_policy: 10
  horizon: 10
  ent_coef: !!float 1e-3
  n_real_steps: 4000
  use_sde: true
  sde_sample_freq: 64
  real_candidates: 2
  real_revert_last: true

# Walker2d-v5 is not a column of the paper's table: this entry is Hopper's column unchanged (N 10, eta 10, n_transition
# 100, n_policy 10, horizon 10, entropy 1e-3), the closest task in the table (a planar walker with the same reward terms
# and the same healthy-state termination, 17-dim observation and 6-dim action against Hopper's 11 and 3). Measured
# (sb3-mi 0.4.0, eighteenth session) only at 4,000 real steps a generation (`n_real_steps=4000`), 3 seeds: 299 / 248 /
# 316 / 339 at 10k / 20k / 30k / 50k real steps, against the zoo's PPO 303 / 302 / 370 and TRPO 282 / 272 / 318 at 10k /
# 20k / 50k (a tie: Welch p 0.26 or more); the entry as written (1,000 a generation) not yet. See docs/BENCHMARKS.md.
Walker2d-v5:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_epochs: 10
  eta: 10.0
  n_transition: 100
  n_policy: 10
  horizon: 10
  ent_coef: !!float 1e-3

# The paper's "Cartpole" column. Its benchmark (Langlois et al. 2019) uses a cart-pole with a continuous force on
# the cart and a dense reward; gymnasium's CartPole-v1 has discrete actions, and InvertedPendulum-v5 (the MuJoCo
# cart-pole) already has its own column. InvertedDoublePendulum-v5 is the remaining gymnasium cart-pole: same cart,
# continuous 1-d force, dense reward, termination when the pole falls (it has two poles, so it is harder than the
# benchmark's task, hence a larger budget than InvertedPendulum).
InvertedDoublePendulum-v5:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  n_epochs: 1
  eta: 5.0
  n_transition: 100
  n_policy: 50
  horizon: 15
  ent_coef: !!float 1e-5

Swimmer-v5:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_epochs: 2
  eta: 10.0
  n_transition: 50
  n_policy: 20
  horizon: 15
  ent_coef: !!float 1e-7

# n_real_steps 4000, real_revert_tolerance 0.1, real_score_episodes 1 and real_revert_last (sb3-mi 0.4.0; none in the
# paper, which does not say how many real steps a generation takes; MIAgent's defaults are 1000, None, 0 and False):
# 4,000 real steps a generation, and the real env vetoes the dream's trainings: each collection's first episode acts by
# the policy's mean action and scores it; a score more than 10% under the last policy kept puts the policy back to
# that one before the dream trains it; the last collection of the budget only checks. Why: a running cheetah's dream
# training flips it onto its back in about one generation of three, and the table's settings alone ended there
# (docs/BENCHMARKS.md, twenty-fourth part: 576 at 100k on 2 seeds, 142 minutes a run). Measured (code 68380de, dcfb2f1
# and 9b21a04, the same computation to the digit; AMD EPYC, 8 seeds): 57 / 435 / 1,033 / 1,285 / 1,815 at 10k / 20k /
# 30k / 50k / 100k real steps, against the zoo's PPO 33 / 288 / 1,542 / 2,669 at 10k / 20k / 50k / 100k (8 seeds;
# Welch p 0.42 at 20k, 0.54 at 50k, 0.13 under it at 100k) and TRPO -58 / 9 / 1,147 / 1,610 (p 0.052, 0.73, 0.68);
# above the entry without them at 100k (p 0.02); 33-55 minutes a 100k run on one core. See docs/BENCHMARKS.md.
# For a budget of 20k real steps or fewer, add gamma 0.999 (the dream's discount; 200-step dream episodes then count
# nearly every step, as the 1,000-step evaluation does). Measured (code 40b390a and 04e6996, AMD EPYC, 8 seeds): 673 at
# 20k against the zoo's PPO 288 (p 0.038) and TRPO 9 (p 0.004; this entry 435, p 0.25), but 1,319 at 50k on 6 seeds
# (this entry 1,259 on the same seeds) and 1,913 at 100k on 4 (this entry 2,433 on the same seeds), and switching to
# 0.99 at 20k (gamma_schedule {20000: 0.99}) 1,176 at 100k: the entry is for its n_timesteps, 100k. docs/BENCHMARKS.md,
# thirty-first part.
HalfCheetah-v5:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_epochs: 2
  eta: 10.0
  n_transition: 200
  n_policy: 20
  horizon: 20
  ent_coef: !!float 1e-7
  n_real_steps: 4000
  real_revert_tolerance: 0.1
  real_score_episodes: 1
  real_revert_last: true

# dream_initial_fraction (not in the paper): half the dream episodes start from real initial states (hanging down), so
# the policy keeps practising the swing-up. Measured here, seeds 0-2, mean return at 2k / 5k / 10k real steps:
# -304 / -371 / -579 without it, -406 / -193 / -270 with it (docs/BENCHMARKS.md).
# keep_best_policy with validation_freq 2 and validation_starts 64, and project_states (sb3-mi 0.4.0; not in the paper):
# each epoch of TRPO iterations in the dream ends on the best policy of its checks (the deterministic policy's 200-step
# return from 64 real start states in the dream, every 2 iterations), and dream states are put back on the unit
# circle, without which the dream scores this policy's swing-ups far below the real env (-797 against -389) and the
# selection is blind. Measured here, seeds 0, 1, 2, 4 at 2k / 5k / 10k real steps: mean -293 / -174 / -193 (seeds 2
# and 4 at 20k: -163, -202), where the 0.3.0 entry gave seeds 0, 1, 2 -203 / -221 / -469 at 10k. On 8 seeds to 20k
# (0-6, 8) it misses issue 9's bar: mean -206 at 10k, -253 at 20k, seed 6 -654 at 20k. See docs/BENCHMARKS.md.
# n_models 5, dream_member random and model_batch_size 13 (sb3-mi 0.4.0; not in the paper, which trains one model):
# five members, one drawn per dream env per step (ME-TRPO), each with 13 rollouts per queued policy (65 an update, the
# single model's 64), and the selection above scores every check in all five. Measured here (issue 9's bar), 10 seeds
# to 20k real steps: mean -145.7 at 10k, -142.7 at 20k, worst seed at 20k seed 1 (-180.1), where the
# single model gave -206 and -253 on 8 seeds, seed 6 at -654; 2,069-2,489 s a seed to 20k (single: 1,802-1,947 s).
# See docs/BENCHMARKS.md.
Pendulum-v1:
  n_timesteps: !!float 2e4
  policy: 'MlpPolicy'
  n_epochs: 5
  eta: 15.0
  n_transition: 100
  n_policy: 10
  horizon: 20
  ent_coef: !!float 1e-5
  dream_initial_fraction: 0.5
  project_states: true
  keep_best_policy: true
  validation_freq: 2
  validation_starts: 64
  n_models: 5
  dream_member: 'random'
  model_batch_size: 13

# dream_horizon 50 (not in the paper, which does not give the dream's episode length; MIAgent's default is 200):
# Reacher's real episodes are 50 steps, and a 200-step dream trains the policy on states no real episode reaches.
# Measured here (seed 0, 2k real steps, sb3-mi 0.4.0): 31,517 of 204,816 dream steps clipped at the data's box with
# 200 steps, 2,584 with 50. See docs/BENCHMARKS.md ("Reacher-v5").
Reacher-v5:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  n_epochs: 1
  eta: 5.0
  n_transition: 100
  n_policy: 50
  horizon: 15
  ent_coef: !!float 1e-5
  dream_horizon: 50
