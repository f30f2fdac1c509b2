"""
The lever screen of the locomotion issue: each lever alone against mi.yml's entry, the same envs, seeds and real-step
budgets, the runs side by side (``--workers``, one a core), then the dream gap of every run's last checkpoint (does the
lever make the dream tell the truth?), and a table per env of each lever against the entry (Welch's t-test)::

    python benchmarks/lever_screen.py --envs HalfCheetah-v5 Hopper-v5 --seeds 0 1 2 --budgets 10000 20000 30000
    python benchmarks/lever_screen.py --envs HalfCheetah-v5 Hopper-v5 --report --plot docs

A lever is a set of MIAgent keywords (``key=value``, as ``--hyperparams`` takes them) laid over the env's mi.yml
entry; ``--levers`` picks some, ``LEVERS`` lists them with where each comes from. When an entry changes, the levers
over it change with it: Hopper-v5's entry took ``sde_4000_cand2_last``'s keys in the thirty-third session and
HalfCheetah-v5's ``real_4000_score_last``'s in the thirty-ninth, so those envs' rows of ``entry`` and the other levers
before then are over the old entries (each row holds its hyperparameters,
and a run whose hyperparameters differ from its file's rows is refused: give it another ``--out-dir``). Rows go to
``<out-dir>/<env>/<lever>.jsonl`` (the rows of ``benchmarks/sample_efficiency.py``), checkpoints to
``<out-dir>/<env>/ckpt/<lever>/``, each run's per-generation tensorboard logs to ``<out-dir>/tb/<lever>/<env>/``, dream
gaps to ``<out-dir>/dream_gap.jsonl``. Every run resumes where it stopped
(``sample_efficiency.run_seed``) and a run that another process holds is skipped, so the screen can be stopped and
started again, or started from two shells at once. Jobs are ordered seed first: an interrupted screen has every lever
on the same seeds.

Each budget's checkpoint is also kept (``<out-dir>/<env>/ckpt/<lever>/at/<budget>/``), so a lever that changes
settings only from some real step on runs from another lever's checkpoint instead of from the start::

    python benchmarks/lever_screen.py --envs Hopper-v5 --levers sde_4000_cand2_g999from50k_last --seeds 6 7 \
        --budgets 100000 --fork sde_4000_cand2_last@50000

A forked run loads that checkpoint with the keywords in which the two levers differ (settings a saved agent cannot
change, its networks or env, are refused), learns only the budgets past it, and its rows say where it came from
(``forked_from``); it is not bit-identical to the lever run whole (the RNG states are not checkpointed).
"""

import argparse
import inspect
import json
import os
import shlex
import subprocess
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from report import load_rows, per_seed_table, plot_curves, summary_table, welch_table
from sample_efficiency import load_zoo_config, parse_overrides, run_seed

from sb3_mi import MIAgent
from sb3_mi.settings import TINY

BENCHMARKS = Path(__file__).resolve().parent

# The keys that switch off the reverts of HalfCheetah-v5's entry (since the thirty-ninth session), for the levers that
# choose among real_candidates instead (MIAgent refuses the two together); on the other envs they are the defaults
NO_REVERTS = "real_revert_tolerance=None real_score_episodes=0"

LEVERS: dict[str, str] = {
    # mi.yml's entry, unchanged: the baseline of every comparison
    "entry": "",
    # ME-TRPO / MBPO: five members, a random one for each env and step of the dream (13 rollouts per member and
    # queued policy: an update costs what one model's 64 did)
    "ensemble": "n_models=5 model_batch_size=13 dream_member=random",
    # ... and ME-TRPO's stop: TRPO in the dream ends when the policy improves in fewer than 70% of the members
    "ensemble_validation": "n_models=5 model_batch_size=13 dream_member=random policy_validation=True",
    # ... and MOReL's halt, as mi.yml's InvertedPendulum-v5 entry: a dream step where the members disagree more than
    # twice their spread on the real data ends the episode as a termination (the policy learns to stay where the model
    # knows; on HalfCheetah, the lagging seeds are the ones whose cheetah flipped onto its back: benchmarks/flips.py)
    "ensemble_halt": "n_models=5 model_batch_size=13 dream_member=random disagreement_halt=2.0",
    # Real data per generation, the table's N, n_transition and n_policy a generation (SLBO collects 10,000 a stage)
    "real_4000": "n_real_steps=4000",
    "real_10000": "n_real_steps=10000",
    # The two together: the ensemble's recoveries from flips (seeds 0 and 1 of HalfCheetah got back up) at real_4000's
    # cost a real step, the one setting whose 100k runs fit the hour of one core
    "ensemble_4000": "n_models=5 model_batch_size=13 dream_member=random n_real_steps=4000",
    # The l2 term on the last q generations, Algorithm 1 line 8 read literally (MIAgent's default: all real data)
    "l2_queue": "l2_data=queue",
    # What lifted the zoo's TRPO on HalfCheetah (trpo.yml): normalised observations and rewards (in the dream),
    # target_kl 0.04, 20 critic updates, 25 CG steps
    "zoo_trpo": "normalize_policy_obs=True normalize_dream_reward=True target_kl=0.04 n_critic_updates=20 cg_max_steps=25",
    # SLBO: every dream episode starts at a real initial state and lasts 500 steps
    "slbo_starts": "dream_initial_fraction=1.0 dream_horizon=500",
    # MBPO: short rollouts branched from any real state (TRPO bootstraps the value at the cut, a truncation)
    "mbpo_branches": "dream_horizon=5",
    # The zoo's PPO on Hopper (ppo.yml: gamma 0.999, gae_lambda 0.99; its 3 seeds score ~1000, what standing for 1000
    # steps pays) with 1000-step dreams, the real episode's length (as mi.yml's InvertedPendulum-v5 entry): the entry's
    # Hopper falls at 164 steps, which a 0.99 discount (an effective horizon of 100 steps) barely charges for
    "long_discount": "gamma=0.999 gae_lambda=0.99 dream_horizon=1000",
    # Between the two (benchmarks/falls.py: the entry's dream does show the fall, so falling is the policy's choice):
    # for the entry's hopper (3.2 a step, falls at step 168), hop-and-fall is worth 82% of hopping without a fall under
    # 0.99, 57% under 0.995 and 24% under 0.999; standing for 1000 steps is worth 38%, 54% and 127% of hop-and-fall.
    # 0.995 charges for the fall without making standing pay more than hopping
    "discount_995": "gamma=0.995",
    # ... at 4,000 real steps a generation, where Hopper's dream falls when the real hopper does (falls.py on
    # real_4000 and ensemble_4000 at 30k: a median of -16 and +1 steps) and its policies still fall at 146-150 steps
    "discount_995_4000": "gamma=0.995 n_real_steps=4000",
    # ensemble_4000 with 100 TRPO iterations an epoch (the entries: HalfCheetah 20, Hopper 10): the loop's policy of
    # ensemble_4000's HalfCheetah seed 2 went on from 1,017 to 1,404 in its frozen 50k model over 1M more dream steps
    # (dream_policy.py), so the loop leaves the model's policy improvement unused; TRPO is ~16% of a generation there
    "ensemble_4000_policy100": "n_models=5 model_batch_size=13 dream_member=random n_real_steps=4000 n_policy=100",
    # ... and ME-TRPO's stop on those 100: every 5 iterations the policy's return in each member, the epoch ending when
    # it improves in fewer than 70% of them (the seventh part's seed 2 of ensemble_4000_policy100 at 50k: 115.3 real
    # against 390.7 dream at H=200, correlation 0.83; ensemble_4000's seed 2 at 100k: 94.8 against 160.8, 0.95)
    "ensemble_4000_policy100_validation": "n_models=5 model_batch_size=13 dream_member=random n_real_steps=4000 n_policy=100 "
    "policy_validation=True",
    # Exploration in the real data: the policy's std held at the box's top, 0.3 of the action half-range (sigma_min =
    # sigma_max). Hopper's ensemble dream at 50k is truthful and no policy gets past 380 in it: its data hold one
    # hop-and-fall gait. The box does not bind there (the loop's stds at 50k: 0.15-0.24 on real_4000 and ensemble_4000
    # seed 1), so raising sigma_max would change nothing; raising the floor makes every real step explore more
    "explore_4000": "n_real_steps=4000 sigma_min=0.3",
    # mbpo_branches at 4,000 real steps a generation: the seventh part's frozen 50k models of Hopper-v5 and Walker2d-v5
    # (one model each) were exploited by every new policy over 200-step dreams; a 5-step branch from a real state lets
    # the model's error compound over 5 steps only, and the critic carries the rest
    "branches_4000": "n_real_steps=4000 dream_horizon=5",
    # branches_4000 with the zoo's Hopper TRPO settings (trpo.yml: normalised observations and rewards, 20 critic
    # updates, 25 CG steps; its target_kl is MI's 0.01): in the frozen 30k 5-step dream of branches_4000's seed 2 a new
    # zoo TRPO rose to 1,047 real at 500k dream steps where the loop's policy, continued, fell from 386 to 205
    "branches_4000_zoo_trpo": "n_real_steps=4000 dream_horizon=5 normalize_policy_obs=True normalize_dream_reward=True "
    "n_critic_updates=20 cg_max_steps=25",
    # branches_4000 with a new policy every second generation (policy_reset_every, against the primacy bias): in the same
    # frozen 30k dream a new policy with MI's own TRPO settings rose to 1,260 real at 400k dream steps (two generations'
    # worth) where the loop's policy, continued, fell to 137-205: the settings were not what held it back
    "branches_4000_reset2": "n_real_steps=4000 dream_horizon=5 policy_reset_every=2",
    # real_4000 with real_revert_tolerance 0.1: a policy whose whole real episodes score more than 10% under the last
    # one kept goes back to it before the dream trains it. HalfCheetah's real_4000 seed 0 reached 2,728 at 30k and fell
    # to 502 / 160 at 50k / 100k; the cheetahs that flip lose their gait in one generation and never regain it
    "real_4000_revert": "n_real_steps=4000 real_revert_tolerance=0.1",
    # real_4000_revert with real_revert_shrink 0.5: on HalfCheetah the dream led the policy below its start in 8 of the
    # first 10 generations of real_4000_revert's seed 0 (a revert each); a shorter dream step from the start kept
    "real_4000_revert_shrink": "n_real_steps=4000 real_revert_tolerance=0.1 real_revert_shrink=0.5",
    # real_4000_revert with real_revert_noise 1: a revert also needs the drop beyond one standard error of the two
    # scores' difference. The four episodes of one HalfCheetah collection spread by a median 54-282 (sample std, the
    # three real_4000_revert seeds), so a score's standard error (a median 27-156) was of the tolerance's size (73-169)
    "real_4000_revert_noise": "n_real_steps=4000 real_revert_tolerance=0.1 real_revert_noise=1.0",
    # real_4000 exploring with gSDE, a new noise matrix every 64 steps: the whole episodes of one Hopper-v5 collection
    # at 4,000 real steps (real_4000_revert, seeds 0 and 1, ~30 a collection) return within a std of ~5 of each other
    # (of ~380): every episode is the same hop and fall, and the model learns nothing past it. Noise that depends on
    # the state and holds for 64 steps moves a whole hop, not a single step
    "sde_4000": "n_real_steps=4000 use_sde=True sde_sample_freq=64",
    # sde_4000 with real_4000_revert's reverts (the lever screen's twelfth part left it next): on HalfCheetah-v5 the
    # reverts are the best lever at 100k (1,825.0, 3 seeds) and gSDE has not been tried; on Hopper-v5 sde_4000's seed 2
    # fell from 1,334.1 at 50k to 1,048.4 at 100k, where a revert could hold the policy a collection scored higher
    "sde_4000_revert": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_revert_tolerance=0.1",
    # sde_4000_revert returning the policy its last real collection scored (real_revert_last): sde_4000's Hopper-v5 seed
    # 4 evaluates at 977.8 at 100k where the policies that collected its last two collections evaluate at 2,278.4 and
    # 1,930.3 (benchmarks/stochastic_policy.py, deterministic): the last generation's dream training lost the gait
    "sde_4000_revert_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_revert_tolerance=0.1 "
    "real_revert_last=True",
    # sde_4000_revert_last scoring each policy by a mean-action episode (real_score_episodes): on Hopper-v5 the exploring
    # episodes scored seed 4's policy of 20k at 468 where its mean action scores 2,957.3, and the exploring score was
    # always lower where the hopper hops far (2,278.4 against 1,236.0, benchmarks/stochastic_policy.py)
    "sde_4000_score": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_revert_tolerance=0.1 real_revert_last=True "
    "real_score_episodes=1",
    # real_4000_revert scoring each policy by a mean-action episode, the return the benchmarks evaluate it by
    "real_4000_score": "n_real_steps=4000 real_revert_tolerance=0.1 real_score_episodes=1",
    # real_4000_score returning the policy its last real collection scored (real_revert_last): on HalfCheetah-v5 the
    # last dream trainings of seeds 1 and 2 at 50k and of seed 0 at 100k made policies under their references (932.8,
    # 1,582.2, 2,992.3 against 1,364.9, 3,309.1, 3,294.9: benchmarks/reference_policy.py)
    "real_4000_score_last": "n_real_steps=4000 real_revert_tolerance=0.1 real_score_episodes=1 real_revert_last=True",
    # real_4000_score_last whose reverts begin once a policy has scored above the first, untrained one
    # (real_revert_after_gain): HalfCheetah-v5 seeds 1 and 3 stood still 20k real steps, the first policy standing
    # (a score of ~0) and every dream-trained successor scoring below it and reverted to it, five generations in a row
    "real_4000_score_gain_last": "n_real_steps=4000 real_revert_tolerance=0.1 real_score_episodes=1 real_revert_last=True "
    "real_revert_after_gain=True",
    # HalfCheetah-v5's entry with gamma 0.999 in the dream (Hopper-v5's lever sde_4000_cand2_g999_last): the dream's
    # 200-step episodes discounted by 0.99 weigh about their first 100 steps; by 0.999 nearly all of them, as the
    # benchmarks' 1,000-step episodes count every step. Not measured on HalfCheetah-v5 before the forty-sixth session
    "real_4000_score_g999_last": "n_real_steps=4000 real_revert_tolerance=0.1 real_score_episodes=1 real_revert_last=True "
    "gamma=0.999",
    # ... until 20k real steps, then the entry's 0.99: 0.999 gave 593.6 at 20k against the entry's 301.3 on seeds 0-3
    # (every seed higher) and 1,912.6 at 100k against 2,432.7 (the forty-sixth session). Run from that lever's 20k
    # checkpoints (--fork real_4000_score_g999_last@20000): the same computation until then
    "real_4000_score_g999to99from20k_last": "n_real_steps=4000 real_revert_tolerance=0.1 real_score_episodes=1 "
    "real_revert_last=True gamma=0.999 gamma_schedule={20000:0.99}",
    # real_4000_score_gain_last with real_revert_shrink 0.5: its HalfCheetah-v5 seed 1 kept its 20k reference (1,003)
    # through ten reverts in a row, each generation's full dream training from it scoring -471 to 872; halving the TRPO
    # iterations after each revert (doubling them after a pass) makes the step from a reference the dream keeps
    # breaking small, where the exploring score of real_4000_revert_shrink (one seed) was too noisy to steer it
    "real_4000_score_gain_shrink_last": "n_real_steps=4000 real_revert_tolerance=0.1 real_score_episodes=1 "
    "real_revert_last=True real_revert_after_gain=True real_revert_shrink=0.5",
    # real_4000_score_last with two mean-action episodes a collection: one 1,000-step episode decides each revert, and on
    # HalfCheetah-v5 seed 0's reference scored 1,234 by one episode and evaluates at 961.5 +- 473.7 over 10 (100k)
    "real_4000_score2_last": "n_real_steps=4000 real_revert_tolerance=0.1 real_score_episodes=2 real_revert_last=True",
    # The two HalfCheetah winners together (issue 12's protocol, step 2): ensemble_4000 (1,241.8 at 100k, 3 seeds) with
    # real_4000_revert's reverts (1,825.0): the members' recoveries from flips, and the real env's veto on a generation
    "ensemble_4000_revert": "n_models=5 model_batch_size=13 dream_member=random n_real_steps=4000 real_revert_tolerance=0.1",
    # ensemble_4000_revert returning the policy its last real collection scored (real_revert_last): seed 2's policy
    # flipped (54% of its steps on its back) in the dream after its last real check, -110.7 at 50k, where the reference
    # that check kept scores 1,351.0
    "ensemble_4000_revert_last": "n_models=5 model_batch_size=13 dream_member=random n_real_steps=4000 "
    "real_revert_tolerance=0.1 real_revert_last=True",
    # The real env chooses how far to follow each dream training (real_candidates): the policy a training began from,
    # the one at its middle and the one it ends on, each scored by one mean-action episode of the next collection. Where
    # real_4000_score_last's bar stuck at a reference the full training broke many times (HalfCheetah-v5 seed 1, 24k-62k)
    # a shorter step can pass, and the reference is scored again each generation, not held at a score read once
    "real_4000_cand2_last": "n_real_steps=4000 real_candidates=2 real_revert_last=True " + NO_REVERTS,
    # real_candidates 1: the start and the end of each dream training alone, each scored by one mean-action episode (two
    # exploring episodes a collection): real_4000_score_last's reverts, but the reference scored again each generation
    # beside its successor, and no best of three noisy scores (real_4000_cand2_last's choice read 120 high on seed 0).
    # Its exploring episodes are the chosen policy's: after real_4000_score_last's reverts the reference collects no data
    # (its successor does), and from seed 7's 50k checkpoint, stuck behind a reference that evaluates at 986 over 15
    # reverts, the model scores that reference at -56 over a 1,000-step dream while the real env gives 1,076
    # (dream_training.py --dream-starts, the twenty-fifth part): the model no longer knows the gait it is asked to improve
    "real_4000_cand1_last": "n_real_steps=4000 real_candidates=1 real_revert_last=True " + NO_REVERTS,
    # real_4000_cand2_last with the first copy early (real_candidate_spacing geometric: after 6 and 40 of the 40 TRPO
    # iterations of HalfCheetah-v5's entry): from real_4000_cand1_last seed 7's stalled 50k checkpoint, whose model
    # scores its start about right (dream 889, real 733), one training gained in both after 10 iterations (1,046 real)
    # and broke it after 30 (-177 real, dream 1,760; the twenty-fifth part), where the choice saw only the end
    "real_4000_cand2geo_last": "n_real_steps=4000 real_candidates=2 real_candidate_spacing=geometric real_revert_last=True "
    + NO_REVERTS,
    # The reference's own generation kept in the WGAN's queue (real_revert_pin), over real_4000_score_last (HalfCheetah-v5's
    # entry): from the entry's seed 7 stalled at 50k, the queue (q=2) held only reverted successors' data, 65-95% of it
    # on the cheetah's back, and the dream scored the reference at -56..98 against 1,076 real (the twenty-fifth part).
    # Eight seeds (the twenty-sixth part): 1,728.9 at 50k, 1,666.2 at 100k against the entry's 1,285.1 and 1,814.9
    "real_4000_score_pin_last": "n_real_steps=4000 real_revert_tolerance=0.1 real_score_episodes=1 real_revert_last=True "
    "real_revert_pin=True",
    # real_4000_score_pin_last scored by two mean-action episodes a collection: at 100k its references scored 2,255 by one
    # episode on average and evaluate at 1,666 over ten (five of eight at a std of 655-851: gaits that fall in some
    # starts), where at 50k the two agreed (1,786.6 / 1,728.9; the twenty-sixth part). Run from its 50k checkpoints
    # (--fork real_4000_score_pin_last@50000): the same computation until then
    "real_4000_score2_pin_last": "n_real_steps=4000 real_revert_tolerance=0.1 real_score_episodes=2 real_revert_last=True "
    "real_revert_pin=True",
    # real_4000_score_pin_last itself, under another name, to be run from its own 50k checkpoints (--fork
    # real_4000_score_pin_last@50000): the control of the levers forked there. A run reloaded from a checkpoint does not
    # continue the computation of one that went on in its process (new real envs, new random draws), so its 100k is
    # another draw of the same settings from the same 50k state
    "real_4000_score_pin_resumed_last": "n_real_steps=4000 real_revert_tolerance=0.1 real_score_episodes=1 "
    "real_revert_last=True real_revert_pin=True",
    # The reference scored again in every collection it stays on, and ranked by the mean of those re-scores
    # (real_candidates=1 with real_candidates_average): real_4000_score_pin_last's bar was one episode read once, and at
    # 100k its references scored 2,255 on average and evaluate at 1,666. Its start's exploring episodes are the chosen
    # policy's, so the model keeps that policy's data without a pin. Run from real_4000_score_pin_last's 50k checkpoints
    "real_4000_cand1_avg_last": "n_real_steps=4000 real_candidates=1 real_candidates_average=True real_revert_last=True "
    + NO_REVERTS,
    # real_4000_cand2_last on Hopper-v5's best lever, gSDE exploration (sde_4000): there the last dream training took seed
    # 4's policy from 2,278 to 978 (benchmarks/stochastic_policy.py), and the hopper's short early episodes make the
    # three mean-action episodes cheap
    "sde_4000_cand2_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 real_revert_last=True",
    # The start ranked by the mean of its re-scores since it was chosen (real_candidates_average): on sde_4000_cand2_last's
    # Hopper-v5 seed 1 one policy scored 1,182.5, 1,988.9 and 884.8 in three collections, and seed 0's 2,857.0 policy
    # 1,389.7 once; HalfCheetah-v5's swing by up to 1,000 an episode (the seventeenth part)
    "sde_4000_cand2_avg_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 "
    "real_candidates_average=True real_revert_last=True",
    "real_4000_cand2_avg_last": "n_real_steps=4000 real_candidates=2 real_candidates_average=True real_revert_last=True "
    + NO_REVERTS,
    # sde_4000_cand2_last with the copies after 10 and 100 of a training's 100 TRPO iterations, not 50 and 100
    # (real_candidate_spacing geometric): one more dream training from a hopping policy (benchmarks/dream_training.py)
    # gained on it after 10-20 iterations in four of ten trainings and broke it within 10-40, so the loop's middle copy
    # comes too late (the nineteenth part). On Hopper-v5 this is the entry with the one key
    "sde_4000_cand2geo_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 "
    "real_candidate_spacing=geometric real_revert_last=True",
    # sde_4000_cand2_last with gamma 0.999 in the dream (the zoo's PPO for Hopper discounts by 0.999): from
    # sde_4000_cand2geo_last seed 6's 50k policy, stuck at 639 for 21 collections, one training in the model as saved
    # broke it with 0.99 (real 349 after 100 TRPO iterations; the dream's own 1000-step return of its mean action fell as
    # the real one did) and took it to 1,065 with 0.999 (the twentieth part). On Hopper-v5 this is the entry with gamma
    "sde_4000_cand2_g999_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 gamma=0.999 "
    "real_revert_last=True",
    # The discount in between: with 0.999 every Hopper-v5 policy stood still for 1,000 steps (0.8 m and 0.0 m of travel,
    # seeds 6 and 7) and one training at 0.99 from such a stand broke it (1,103 -> 349-405); 0.995 weighs the alive
    # bonus over ~200 steps instead of ~100 or ~1,000 (the twenty-first part). `discount_995_4000` (0.995 without gSDE or
    # the candidates, the fifth part) hopped longer but reached only 790.4 at 100k on 4 seeds
    "sde_4000_cand2_g995_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 gamma=0.995 "
    "real_revert_last=True",
    # Hopper-v5's entry until 30k real steps, then gamma 0.999 (gamma_schedule): at 0.99 the hopper falls forward and
    # hops later (2,049.3 at 100k on 6 seeds), at 0.999 and 0.995 it stands from 10k on; from seed 7's climbing 100k
    # policy one training at 0.999 in the model as saved reached 2,445 real (0.99: 640; the twentieth part)
    "sde_4000_cand2_g999from30k_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 "
    "gamma_schedule={30000:0.999} real_revert_last=True",
    # ... and from 50k: the switch at 30k made seed 7's faller stand (347.5 -> 1,026.5 at 50k) but held seed 6 under its
    # 0.99 run's 1,263.3 at 50k, where two of the entry's first six seeds hop past 2,350 (the twenty-first part). Run
    # from the entry's 50k checkpoints (--fork sde_4000_cand2_last@50000): the same computation until then
    "sde_4000_cand2_g999from50k_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 "
    "gamma_schedule={50000:0.999} real_revert_last=True",
    # The other way round: 0.999 until 50k (sde_4000_cand2_g999_last: every seed stands, 1,045.6 at 20k), then the
    # entry's 0.99 to learn to move. One training at 0.99 from such a stand broke it (the twentieth part), and the choice
    # among copies may keep the stand. Run from sde_4000_cand2_g999_last's 50k checkpoints (--fork ...@50000)
    "sde_4000_cand2_g999to99from50k_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 "
    "gamma=0.999 gamma_schedule={50000:0.99} real_revert_last=True",
    # Both: 0.999 until 20k real steps (nine of ten seeds stand for 1,000 steps, 963.1 at 20k), then that stand set aside
    # as the champion (real_champion_at) and a new policy learning at the entry's 0.99 (2,111.5 at 100k on 8 seeds) in the
    # same model; each learn call's last collection scores the champion beside the new line's copies. The twenty-second
    # part's switch without the champion went on from the stand, which 0.99 broke or the choice kept (830.6 at 100k).
    # Run from sde_4000_cand2_g999_last's 20k checkpoints (--fork sde_4000_cand2_g999_last@20000)
    "sde_4000_cand2_g999champ20k_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 "
    "gamma=0.999 gamma_schedule={20000:0.99} real_champion_at=20000 real_revert_last=True",
    # ... with each candidate (and the champion) scored by three mean-action episodes, not one: on seed 3 the line's
    # policy scored 2,946.6 and 3,034.7 at 78k and 82k and 840.3 at 86k, and was dropped; at 100k the line's best scored
    # 960.4 against the champion's 995.6 and evaluates at 1,298.8 ± 425.2 (reference_policy.py; the twenty-ninth part). Run
    # from that lever's 20k checkpoints (--fork sde_4000_cand2_g999champ20k_last@20000: the champion not yet crowned)
    "sde_4000_cand2_g999champ20k_ep3_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 "
    "real_candidate_episodes=3 gamma=0.999 gamma_schedule={20000:0.99} real_champion_at=20000 real_revert_last=True",
    # Each candidate scored by the mean of three mean-action episodes (real_candidate_episodes), not one: on Walker2d-v5
    # one episode did not tell the policies apart (a stand scored 912.4, then 89.5; seed 0's last choice 428.3 scored,
    # 179.6 evaluated; the start's re-score moved by 119-245 on average: the twenty-third part)
    "sde_4000_cand2_ep3_last": "n_real_steps=4000 use_sde=True sde_sample_freq=64 real_candidates=2 "
    "real_candidate_episodes=3 real_revert_last=True",
}


# What a run forked from another's checkpoint cannot change: the networks and what they are built for (a key that is
# not MIAgent's, the zoo's env_wrapper or normalize, is refused as well: fork_keywords)
FORK_FIXED = {"policy", "policy_kwargs", "n_models", "shared_critic", "transition_kwargs", "critic_kwargs", "use_sde"}
FORK_FIXED |= {"normalize_dream_reward", "normalize_policy_obs", "n_dream_envs", "buffer_size"}


def lever_overrides(lever: str, tiny: bool = False) -> dict[str, Any]:
    """:return: The MIAgent keywords of ``lever`` (after the tiny settings of smoke tests, if ``tiny``)"""
    if lever not in LEVERS:
        raise SystemExit(f"unknown lever {lever!r}; the levers are {', '.join(LEVERS)}")
    return {**(TINY["mi"] if tiny else {}), **parse_overrides(LEVERS[lever].split(), ["mi"])["mi"]}


def fork_keywords(source: dict[str, Any], target: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """
    :param source: The hyperparameters of the run forked from (its checkpoint's meta)
    :param target: The hyperparameters of the lever run from its checkpoint (JSON-normalised, as the rows hold them)
    :param overrides: The lever's keywords (their values are passed as they are, not JSON-normalised)
    :return: The MIAgent keywords that differ, with the lever's values (a key one of them leaves out: MIAgent's default)
    :raises SystemExit: If one of them shapes what a saved agent cannot change (its networks, its env, ...)
    """
    defaults = {key: p.default for key, p in inspect.signature(MIAgent.__init__).parameters.items()}
    changed = {}
    for key in sorted((source.keys() | target.keys()) - {"n_timesteps"}):
        if source.get(key, defaults.get(key)) != target.get(key, defaults.get(key)):
            changed[key] = overrides.get(key, target.get(key, defaults.get(key)))
    if fixed := sorted(key for key in changed if key in FORK_FIXED or key not in defaults):
        raise SystemExit(
            f"--fork: {', '.join(fixed)} differ, and a saved run cannot take another value of them: run the lever whole"
        )
    return changed


def fork_checkpoint(out_dir: Path, env_id: str, fork: str, seed: int) -> Path:
    """
    :param fork: ``LEVER@BUDGET``
    :return: That lever's checkpoint of ``seed`` after that budget (without suffix)
    """
    lever, _, budget = fork.partition("@")
    ckpt = out_dir / env_id / "ckpt" / lever / "at" / budget / f"{env_id}_mi_{seed}"
    if not ckpt.with_suffix(".json").is_file():
        raise SystemExit(f"--fork {fork}: no checkpoint {ckpt} (run --levers {lever} with --budgets {budget} first)")
    return ckpt


def run_job(
    env_id: str, lever: str, seed: int, budgets: list[int], out_dir: Path, tiny: bool, gap: list[str], fork: str | None = None
) -> None:
    """
    Learn one (env, lever, seed) up to each budget (from ``fork``'s checkpoint, ``LEVER@BUDGET``, if given), then measure
    the dream gap of its last checkpoint once.
    """
    import torch as th

    th.set_num_threads(1)
    out, ckpt_dir = out_dir / env_id / f"{lever}.jsonl", out_dir / env_id / "ckpt" / lever
    overrides, tensorboard = lever_overrides(lever, tiny), out_dir / "tb" / lever
    start = None
    if fork is not None:
        source = fork_checkpoint(out_dir, env_id, fork, seed)
        meta = json.loads(source.with_suffix(".json").read_text())
        target = load_zoo_config("mi", env_id, overrides).hyperparams
        start = (source, fork_keywords(meta["hyperparameters"], target, overrides))
    run_seed(
        env_id, "mi", seed, budgets, out, overrides=overrides, ckpt_dir=ckpt_dir, tensorboard=tensorboard, keep_budgets=True,
        fork=start,
    )  # fmt: skip
    ckpt = ckpt_dir / f"{env_id}_mi_{seed}"
    last = max((r for r in load_rows(out) if int(r["seed"]) == seed), key=lambda r: r["budget"], default=None)
    if last is None or last["budget"] != max(budgets):
        return  # another process holds this run
    gaps = load_rows(out_dir / "dream_gap.jsonl")
    if any(g["checkpoint"] == str(ckpt) and g["real_steps"] == last["real_steps"] for g in gaps):
        return
    command = [sys.executable, str(BENCHMARKS / "dream_gap.py"), "--checkpoint", str(ckpt), "--env", env_id]
    command += ["--seed", str(seed), "--out", str(out_dir / "dream_gap.jsonl"), *gap]
    subprocess.run(command, check=True)


def gap_table(out_dir: Path, env_id: str, levers: list[str]) -> str:
    """
    :return: A markdown table of the dream gaps of one env's last checkpoints: per lever of ``levers``, the mean over
        seeds of the dream's and the real return and their correlation over start states, at the longest horizon measured
    """
    by_lever: dict[str, list[dict[str, Any]]] = {}
    for row in load_rows(out_dir / "dream_gap.jsonl"):
        if row["env"] == env_id:
            by_lever.setdefault(Path(row["checkpoint"]).parent.name, []).append(row)
    if not by_lever:
        return ""
    lines = [f"{env_id}: dream gap of each run's last checkpoint (mean over seeds; the policy deterministic)", ""]
    lines += ["| lever | seeds | real steps | H | real | dream | correlation |", "|---|---|---|---|---|---|---|"]
    for lever in (name for name in levers if name in by_lever):
        rows = by_lever[lever]
        horizon = max(rows[0]["horizons"], key=int)
        cells = [[row["horizons"][horizon][key] for row in rows] for key in ("real_mean", "dream_mean", "correlation")]
        real, dream, corr = (sum(values) / len(values) for values in cells)
        steps = "/".join(map(str, sorted({row["real_steps"] for row in rows})))
        lines.append(f"| {lever} | {len(rows)} | {steps} | {horizon} | {real:.1f} | {dream:.1f} | {corr:.2f} |")
    return "\n".join(lines)


def report(out_dir: Path, envs: list[str], levers: list[str], plot_dir: Path | None = None) -> None:
    """
    Print, per env, each lever's returns over seeds, each lever minus the entry (Welch), each seed's returns and the
    dream gaps; with ``plot_dir``, write each env's learning curves (every seed's too) to ``<plot_dir>/<env>_screen.png``.
    """
    for env_id in envs:
        rows = []
        for lever in levers:
            rows += [{**row, "algo": lever} for row in load_rows(out_dir / env_id / f"{lever}.jsonl") if row["env"] == env_id]
        if not rows:
            print(f"{env_id}: no rows in {out_dir / env_id}")
            continue
        print(summary_table(rows, order=levers))
        if welch := welch_table(rows, reference="entry", minus_reference=True, order=levers):
            print("\n" + welch)
        print("\n" + per_seed_table(rows))
        if gaps := gap_table(out_dir, env_id, levers):
            print("\n" + gaps)
        if plot_dir is not None:
            title = f"{env_id}: the lever screen (thin lines: seeds)"
            print("\nwrote", plot_curves(rows, plot_dir / f"{env_id}_screen.png", title, per_seed=True))
        print()


def exit_with_parent(parent: int, poll: float = 2.0) -> None:
    """
    A worker's initializer: a daemon thread ends the worker once its parent (the screen's command) is gone. Killing the
    command does not stop the workers of its pool, which would go on with their runs and hold the cores.

    :param parent: The pid of the screen's command
    :param poll: Seconds between two looks at the worker's parent
    """

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll)
        os._exit(1)  # the parent is gone: end the run now (rows and checkpoints are written whole or not at all)

    threading.Thread(target=watch, daemon=True).start()


def main(argv: list[str] | None = None) -> None:
    formatter = type("Formatter", (argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter), {})
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah-v5", "Hopper-v5"], help="gymnasium ids")
    parser.add_argument("--levers", nargs="+", default=list(LEVERS), help="levers to run (the entry is in unless --no-entry)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="run seeds")
    parser.add_argument("--budgets", nargs="+", type=int, default=[10000, 20000, 30000], help="real steps")
    parser.add_argument("--workers", type=int, default=2, help="runs side by side (one torch thread each)")
    parser.add_argument("--out-dir", type=Path, default=BENCHMARKS / "results" / "screen", help="rows and checkpoints")
    parser.add_argument("--gap-args", default="--horizons 20 200", help="arguments of dream_gap.py, one string")
    parser.add_argument("--tiny", action="store_true", help="tiny networks and updates (smoke tests, not results)")
    parser.add_argument("--no-entry", action="store_true", help="run only the levers (say, to take one to more real steps)")
    parser.add_argument(
        "--fork", metavar="LEVER@BUDGET", help="start the levers (not the entry) from LEVER's checkpoints after BUDGET"
    )
    parser.add_argument("--report", action="store_true", help="only print the tables of what has run")
    parser.add_argument("--plot", type=Path, default=None, help="folder for each env's learning curves (<env>_screen.png)")
    args = parser.parse_args(argv)
    levers = ["entry", *(lever for lever in args.levers if lever != "entry")]
    for lever in levers:
        lever_overrides(lever)  # an unknown lever stops the screen before it starts
    if not args.report:
        runs = [lever for lever in levers if not ((args.no_entry or args.fork) and lever == "entry")]  # a fork: the levers
        jobs = [(env, lever, seed) for seed in args.seeds for env in args.envs for lever in runs]
        gap_args = shlex.split(args.gap_args)
        context, parent = get_context("spawn"), os.getpid()
        with ProcessPoolExecutor(args.workers, mp_context=context, initializer=exit_with_parent, initargs=(parent,)) as pool:
            rest = (args.budgets, args.out_dir, args.tiny, gap_args, args.fork)
            futures = {pool.submit(run_job, *job, *rest): job for job in jobs}
            for future in as_completed(futures):  # as each run ends, not in the order they were submitted
                future.result()
                print(f"done: {' '.join(map(str, futures[future]))}", flush=True)
    report(args.out_dir, args.envs, levers, args.plot)


if __name__ == "__main__":
    main()
