"""MIAgent: Model Imitation (Wu et al.) as a Stable-Baselines3 algorithm."""

from collections import deque
from typing import Any, ClassVar, TypeVar

import torch as th
from gymnasium import spaces
from sb3_contrib.trpo.policies import MlpPolicy
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_mi.callback import ModelImitationCallback
from sb3_mi.champion import MIChampion
from sb3_mi.dream_learning import MIDreamLearning
from sb3_mi.model_learning import MIModelLearning
from sb3_mi.persistence import MIPersistence
from sb3_mi.validation import env_id_of, validate_settings, validate_spaces

SelfMIAgent = TypeVar("SelfMIAgent", bound="MIAgent")


class MIAgent(MIModelLearning, MIDreamLearning, MIChampion, MIPersistence, BaseAlgorithm):
    """
    Model Imitation for model-based RL (Wu, Fan, Ramadge, Su): a Gaussian transition model learned by matching the
    distribution of its multi-step rollouts to the real ones with a WGAN (hinge loss, gradient penalty; the model is the
    generator, updated by PPO on the critic's pseudo-reward plus an L2 term), and a TRPO policy trained in that model.
    ``total_timesteps`` and ``num_timesteps`` count REAL env steps only. Algorithm 1 is in
    :class:`sb3_mi.callback.ModelImitationCallback`.

    :param policy: The policy model to use (MlpPolicy, ...), as for TRPO
    :param env: The real environment (a gymnasium id, an env or a VecEnv)
    :param learning_rate: TRPO: learning rate of the value function
    :param n_steps: TRPO: dream steps per dream env per TRPO iteration
    :param batch_size: TRPO: minibatch size of the value function
    :param gamma: TRPO: discount factor
    :param gamma_schedule: Not in the paper: the dream's discount from given real steps on. ``{30_000: 0.999}`` trains
        with ``gamma`` until 30k real steps are collected and with 0.999 from then on; None: ``gamma`` throughout
    :param gae_lambda: TRPO: GAE lambda
    :param cg_max_steps: TRPO: conjugate gradient steps
    :param cg_damping: TRPO: damping of the Hessian vector product
    :param line_search_shrinking_factor: TRPO: line-search step reduction
    :param line_search_max_iter: TRPO: line-search iterations
    :param n_critic_updates: TRPO: value function updates per policy update
    :param normalize_advantage: TRPO: normalise the advantage
    :param target_kl: TRPO: KL trust region
    :param sub_sampling_factor: TRPO: sub-sample the batch of the policy step
    :param use_sde: Explore with generalized State Dependent Exploration (gSDE, Raffin et al., CoRL 2021; not in the paper) in
        the dream, the real collection and the model update's synthetic rollouts (one noise matrix per rollout). The
        std box (``sigma_min``, ``sigma_max``) then bounds the entries of gSDE's std matrix, not the action's std
    :param sde_sample_freq: With ``use_sde``, sample a new noise matrix every n steps of the dream and of the real
        collection (-1: only at the start of each rollout)
    :param n_real_steps: Real env steps per generation (D_i)
    :param n_epochs: N: epochs of (model updates, policy updates) per real collection
    :param n_transition: n_transition: model-imitation updates per epoch
    :param n_policy: n_policy: TRPO iterations in the dream per epoch
    :param horizon: Length of the synthetic rollouts of the model update ("horizon for model update")
    :param n_queue: q: length of the policy queue (and number of generations of real data matched)
    :param sigma_min: Lower bound of the policy std, in units of the action half-range
    :param sigma_max: Upper bound of the policy std, in units of the action half-range
    :param delta: Margin of the hinge loss, Eq. (hinge-wgan-kai)
    :param lambda_gp: Weight of the critic's gradient penalty
    :param ent_coef: Entropy regularisation of the TRPO policy
    :param eta: Weight of the L2 loss in the transition loss, Eq. (tloss)
    :param model_loss: "wgan" (Model Imitation) or "l2" (ablation: the same model trained by the L2 loss alone)
    :param n_dream_envs: Dream episodes stepped together (one batched forward per step)
    :param dream_horizon: Length of the policy's dream episodes
    :param dream_initial_fraction: Fraction of dream episodes that start from real episodes' initial states (the rest
        start from any real state)
    :param normalize_policy_obs: The policy reads states standardised by the real data's running mean and std
        (updated after each real collection), as the tuned zoo settings of TRPO/PPO on MuJoCo do with VecNormalize
    :param normalize_dream_reward: The inner TRPO sees the dream's rewards divided by the running std of their discounted
        return (SB3's ``VecNormalize(norm_obs=False, norm_reward=True)`` over the dream, its statistics saved with the
        agent), as the tuned zoo settings of TRPO/PPO on MuJoCo normalise the real rewards; ``dream/ep_rew_mean`` stays
        in the env's own units
    :param model_batch_size: Synthetic rollouts per queued policy in one model update
    :param model_learning_rate: Adam learning rate of the transition model
    :param critic_learning_rate: Adam learning rate of the WGAN critic
    :param model_ppo_epochs: Gradient steps of the transition's PPO on one batch of synthetic rollouts
    :param model_clip_range: Clip range of the transition's PPO ratio
    :param model_normalize_advantage: Standardise the advantages of the transition's PPO (see :class:`ModelImitation`)
    :param model_max_grad_norm: Gradient-norm clip of the transition's updates (None: off)
    :param n_l2_steps: Steps of the transition on the L2 term alone after each real collection, before the model-imitation
        updates (not in the paper: its n_transition updates alone leave the model unfitted, see CHANGELOG.md)
    :param l2_data: Real data of the L2 term of Eq. (tloss): ``"queue"`` (the last q generations, Algorithm 1 line 8)
        or ``"all"`` (uniform over all real data kept, as SLBO and ME-TRPO fit their models; see :class:`ModelImitation`)
    :param reward_fn: Batched reward r(s, a, s') -> (batch,); default: the registered function of the env, else learned
    :param termination_fn: Batched termination (s, a, s') -> (batch,) bool; default: registered, else learned
    :param transition_kwargs: Keywords of :class:`GaussianTransition` (net_arch, spectral_norm, ...)
    :param critic_kwargs: Keywords of :class:`Critic` (net_arch, ...)
    :param state_clip: Dream states are clipped to this multiple of the real states' range beyond it (None: off)
    :param project_states: Map each dream state onto the observations the env can produce, with the env's registered
        ``project_fn`` (Pendulum-v1, Reacher, InvertedDoublePendulum: each (cos, sin) pair onto the unit circle; not in
        the paper). It makes Pendulum's dream truthful but did not make its learning better (CHANGELOG.md), so it is off
        by default; envs without a ``project_fn`` are unaffected
    :param clip_truncates: A dream episode whose state had to be clipped ends there (truncated), so runaway model
        states do not feed the policy (see :class:`DreamDynamics`)
    :param clip_terminates: A dream step that leaves the real data's box (``state_clip``) ends the episode as a
        termination with a pessimistic reward (:func:`sb3_mi.dream.pessimistic_halt_reward`), so the policy gains
        nothing by driving the model away from its data (see :class:`DreamDynamics`)
    :param n_models: K, the members of an ensemble transition (not in the paper; ME-TRPO, MBPO): each trained by the
        model-imitation update on its own data draws and rollouts, all stepped in one batched forward. 1: the paper's model
    :param shared_critic: With K > 1, one critic for all members (it tells real data from the members' mixture); False:
        one critic per member, stacked as the members are
    :param dream_member: How the dream uses the members (K > 1): "random" (a member per env per step), "mean", "elite"
    :param n_elites: With ``dream_member="elite"``, the members (lowest l2 error on each new real collection, before
        they are fitted on it) drawn from; None: all
    :param disagreement_penalty: MOPO's lambda: dream rewards minus lambda times the members' disagreement (0: off)
    :param disagreement_truncate: End a dream episode where the members' disagreement passes this many times their mean
        disagreement on the real data (measured after each model update, ``dream/disagreement_on_data``; None: off)
    :param disagreement_halt: A dream step whose members' disagreement passes this many times their mean disagreement on
        the real data ends the episode as a termination with the pessimistic reward of ``clip_terminates`` (MOReL's
        unknown-state detector; None: off)
    :param policy_validation: ME-TRPO's stop (made for K > 1, works with K = 1): every ``validation_freq`` TRPO
        iterations the deterministic policy's return in each member, from ``n_dream_envs`` fixed real start states, is
        compared with the last check; if it improved on fewer than ``validation_ratio`` of the members, the epoch's
        remaining TRPO iterations are skipped
    :param validation_freq: TRPO iterations between two checks of ``policy_validation``
    :param validation_ratio: Share of the members the return must improve on for the TRPO iterations to go on
    :param validation_revert: Not in ME-TRPO: a failed check of ``policy_validation`` also puts the policy back to its
        parameters at the last passed check (or the epoch's start), and the epoch's end is checked too
        (``dream/validation_reverts``)
    :param keep_best_policy: Not in the paper or ME-TRPO: the checks of ``policy_validation`` (every ``validation_freq``
        TRPO iterations, and the epoch's end) also select: each epoch ends on the policy with the highest return
        averaged over the members among its start and its checks (``dream/kept_best``: epochs that ended on an
        earlier policy). Works with or without ``policy_validation``'s stop
    :param keep_generation_start: Not in the paper or ME-TRPO: with ``keep_best_policy``, the policy a generation
        started from (the one that collected its real data) is a candidate of each later epoch's selection too, scored
        in that epoch's model, so a generation does not end on a policy its last model finds worse than its start
        (``dream/generation_start_best``: epochs in which it was the best candidate)
    :param validation_starts: Real start states of the checks (None: ``n_dream_envs``)
    :param policy_reset_every: Not in the paper: every ``policy_reset_every`` generations (the first reset at the
        ``policy_reset_every + 1``-th) the policy and its value net start again from a new initialisation (the optimiser's
        state cleared, the std at ``sigma_max``) once the real data of the generation are collected, and train in its
        dreams from scratch: a policy shaped by the first, worst models can stay in their gait where a new one finds a
        better one in the same model (the primacy bias, Nikishin et al., 2022; ``dream/policy_reset``). 0: never
    :param real_revert_tolerance: Not in the paper: after each real collection, the policy that collected it is scored
        by the mean return of the collection's whole episodes; a score below the reference's (the last policy not
        reverted) by more than ``real_revert_tolerance`` x abs(that score) puts the policy back to the reference before it
        trains in the generation's dreams, so a policy the dream misled does not become the start of the next one (its
        data still teach the model). ``real/generation_return``, ``real/reference_return``, ``real/reverts``. No extra
        real steps: the score comes from the data the loop collects anyway. None: off
    :param real_revert_noise: Not in the paper: with ``real_revert_tolerance``, a revert also needs the score below the
        reference's by this many standard errors of the two scores' difference (from the spread of each collection's
        episode returns; :func:`sb3_mi.dream_learning.revert_bar`, ``real/revert_bar``), so a few noisy episodes do not
        decide. 0: the tolerance alone
    :param real_revert_shrink: Not in the paper: with ``real_revert_tolerance``, a revert multiplies the TRPO
        iterations an epoch of the next generations by this factor (at least 1) and a pass divides them by it (at most
        ``n_policy``), so the dream moves the policy less far from a start the real env kept where the dream misled it
        (``real/policy_iterations``). 1: always ``n_policy``
    :param real_revert_last: Not in the paper: with ``real_revert_tolerance`` (or ``real_candidates``), ``learn`` returns
        once the budget's last real collection has scored the policy (reverted if it dropped; the best candidate), not
        after a dream training no real step checked; the next ``learn`` call trains on that collection first (so a call
        of a single collection trains nothing). A last collection without a whole episode scores nothing: the policy
        returns unchecked. False: the last collection trains the policy too
    :param real_revert_after_gain: Not in the paper: with ``real_revert_tolerance``, no policy is reverted (each
        becomes the reference) until one has scored above the first scored policy, the untrained one: the bar guards a
        gain, not the start. On HalfCheetah-v5 the untrained policy's mean action stands still (a score of about 0),
        and while the model is young its dream-trained successors score below it and were reverted for up to five
        generations in a row (``real/revert_armed``). False: the first score sets the bar
    :param real_revert_pin: Not in the paper: with ``real_revert_tolerance``, the model imitation (Algorithm 1, lines
        7-9) always matches the reference's generation (its real data and the frozen policy that collected them): once
        later generations push it out of the last q, it takes the oldest queued generation's place. Without it, q
        reverts in a row leave the WGAN matching only the reverted successors' data, and the model forgets the gait of
        the policy every dream training starts from (on HalfCheetah-v5 the dream then scores that policy far below the
        real env). Needs ``n_queue`` >= 2. False: the last q generations
    :param real_score_episodes: Not in the paper: each env's first ``real_score_episodes`` episodes that begin in a real
        collection act by the policy's mean action, the action it is evaluated by; ``real_revert_tolerance`` scores the
        policy by their returns alone (``real/mean_action_return``), not by its exploring ones. Their steps teach the
        model as the others do (and count in ``rollout/ep_rew_mean``). 0: every episode explores
    :param real_candidates: Not in the paper: each generation's dream training keeps this many copies of the policy at
        evenly spaced TRPO iterations (the last the policy it ends on); the next real collection scores each, and the
        policy the training began from, by one mean-action episode and goes on with the best, exploring (see
        :mod:`sb3_mi.candidates`; ``real/candidate_<j>_return``, ``real/chosen_candidate``, 0 the policy the training
        began from). The real env so decides how far to follow each dream training. 0: off
    :param real_candidates_average: Not in the paper: with ``real_candidates``, the policy a training began from is
        ranked by the mean of its scores in every collection since it was chosen (one a collection it stays on;
        ``real/start_mean_return``), not the latest alone; the score that chose it, the best of several noisy ones, is
        left out. False: the latest score alone
    :param real_candidate_spacing: Not in the paper: where ``real_candidates``' copies are kept in a training of ``n``
        TRPO iterations: ``"even"`` (copy j of k after j * n / k iterations) or ``"geometric"`` (after n ** (j / k):
        2 of 100 after 10 and 100), most of them early, where a hopping policy's dream training still gains before
        it breaks it
    :param real_candidate_episodes: Not in the paper: with ``real_candidates``, each candidate (the start too) is
        scored by the mean return of this many mean-action episodes of the collection, taken in rounds, not by one
        (on Walker2d-v5 one episode did not tell the policies apart: a stand scored 912.4, then 89.5). Every episode
        more is real steps that do not explore; a collection that ends first chooses by the episodes it has. 1: one each
    :param real_champion_at: Not in the paper: with ``real_candidates`` and ``real_revert_last``, the policy at the first
        generation that trains from this many real steps on is set aside as the champion and a new policy learns from
        there, judged against its own predecessors only; each ``learn`` call's last collection scores the champion
        beside the new line's candidates, and ``learn`` returns with the best (the next call goes on with the new line;
        see :mod:`sb3_mi.champion`, ``real/champion_return``). With ``gamma=0.999, gamma_schedule={20_000: 0.99}``
        Hopper-v5's stand is kept while a hopper learns. None: off
    :param max_rollbacks: An update of the transition, critic and value net (or of the policy in the dream) that
        produces non-finite values is rolled back to the last finite state and its batch dropped (counted in
        ``mi/rollbacks`` and ``dream/policy_rollbacks``); only this many rollbacks in a row stop training, with an error
    :param buffer_size: Maximum number of real transitions kept (first in, first out)
    :param stats_window_size: Window of the episode statistics in the logs
    :param tensorboard_log: The log location for tensorboard (if None, no logging)
    :param policy_kwargs: Additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 no output, 1 info, 2 debug
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: Whether or not to build the networks at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: ActorCriticPolicy
    observation_space: spaces.Box  # validate_spaces refuses any other
    action_space: spaces.Box

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 1e-3,
        n_steps: int = 128,
        batch_size: int = 128,
        gamma: float = 0.99,
        gamma_schedule: dict[int, float] | None = None,
        gae_lambda: float = 0.95,
        cg_max_steps: int = 15,
        cg_damping: float = 0.1,
        line_search_shrinking_factor: float = 0.8,
        line_search_max_iter: int = 10,
        n_critic_updates: int = 10,
        normalize_advantage: bool = True,
        target_kl: float = 0.01,
        sub_sampling_factor: int = 1,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        n_real_steps: int = 1000,
        n_epochs: int = 1,
        n_transition: int = 100,
        n_policy: int = 20,
        horizon: int = 15,
        n_queue: int = 2,
        sigma_min: float = 0.1,
        sigma_max: float = 0.3,
        delta: float = 1.0,
        lambda_gp: float = 10.0,
        ent_coef: float = 1e-5,
        eta: float = 10.0,
        model_loss: str = "wgan",
        n_dream_envs: int = 16,
        dream_horizon: int = 200,
        dream_initial_fraction: float = 0.0,
        normalize_policy_obs: bool = False,
        normalize_dream_reward: bool = False,
        model_batch_size: int = 64,
        model_learning_rate: float = 3e-4,
        critic_learning_rate: float = 1e-4,
        model_ppo_epochs: int = 3,
        model_clip_range: float = 0.2,
        model_normalize_advantage: bool = False,
        model_max_grad_norm: float | None = 0.5,
        n_l2_steps: int = 500,
        l2_data: str = "all",
        reward_fn: Any = None,
        termination_fn: Any = None,
        transition_kwargs: dict[str, Any] | None = None,
        critic_kwargs: dict[str, Any] | None = None,
        state_clip: float | None = 1.0,
        project_states: bool = False,
        clip_truncates: bool = False,
        clip_terminates: bool = False,
        n_models: int = 1,
        shared_critic: bool = True,
        dream_member: str = "random",
        n_elites: int | None = None,
        disagreement_penalty: float = 0.0,
        disagreement_truncate: float | None = None,
        disagreement_halt: float | None = None,
        policy_validation: bool = False,
        validation_freq: int = 5,
        validation_ratio: float = 0.7,
        validation_revert: bool = False,
        keep_best_policy: bool = False,
        keep_generation_start: bool = False,
        validation_starts: int | None = None,
        policy_reset_every: int = 0,
        real_revert_tolerance: float | None = None,
        real_revert_shrink: float = 1.0,
        real_revert_noise: float = 0.0,
        real_revert_last: bool = False,
        real_revert_after_gain: bool = False,
        real_revert_pin: bool = False,
        real_score_episodes: int = 0,
        real_candidates: int = 0,
        real_candidates_average: bool = False,
        real_candidate_spacing: str = "even",
        real_candidate_episodes: int = 1,
        real_champion_at: int | None = None,
        max_rollbacks: int = 10,
        buffer_size: int = 1_000_000,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        self.env_id = env if isinstance(env, str) else None
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
        )
        self.trpo_kwargs = dict(
            n_steps=n_steps, batch_size=batch_size, gamma=gamma, gae_lambda=gae_lambda, cg_max_steps=cg_max_steps,
            cg_damping=cg_damping, line_search_shrinking_factor=line_search_shrinking_factor,
            line_search_max_iter=line_search_max_iter, n_critic_updates=n_critic_updates,
            normalize_advantage=normalize_advantage, target_kl=target_kl, sub_sampling_factor=sub_sampling_factor,
            use_sde=use_sde, sde_sample_freq=sde_sample_freq,
        )  # fmt: skip
        self.gamma_schedule = gamma_schedule
        self.n_real_steps, self.n_epochs, self.n_transition, self.n_policy = n_real_steps, n_epochs, n_transition, n_policy
        self.horizon, self.n_queue, self.sigma_min, self.sigma_max = horizon, n_queue, sigma_min, sigma_max
        self.delta, self.lambda_gp, self.ent_coef, self.eta, self.model_loss = delta, lambda_gp, ent_coef, eta, model_loss
        self.n_dream_envs, self.dream_horizon, self.model_batch_size = n_dream_envs, dream_horizon, model_batch_size
        self.dream_initial_fraction, self.normalize_policy_obs = dream_initial_fraction, normalize_policy_obs
        self.normalize_dream_reward = normalize_dream_reward
        # normalize_dream_reward's statistics: made here, not in _setup_model, so that load() keeps the saved ones
        self.dream_reward_rms = RunningMeanStd(shape=()) if normalize_dream_reward else None
        self.model_learning_rate, self.critic_learning_rate = model_learning_rate, critic_learning_rate
        self.model_ppo_epochs, self.model_clip_range = model_ppo_epochs, model_clip_range
        self.model_normalize_advantage, self.model_max_grad_norm = model_normalize_advantage, model_max_grad_norm
        self.l2_data, self.n_l2_steps = l2_data, n_l2_steps
        self.reward_fn, self.termination_fn = reward_fn, termination_fn
        self.transition_kwargs = transition_kwargs or {}
        self.critic_kwargs = critic_kwargs or {}
        self.state_clip, self.clip_truncates, self.buffer_size = state_clip, clip_truncates, buffer_size
        self.project_states = project_states
        self.clip_terminates, self.max_rollbacks = clip_terminates, max_rollbacks
        self.n_models, self.shared_critic, self.dream_member, self.n_elites = n_models, shared_critic, dream_member, n_elites
        self.disagreement_penalty, self.disagreement_truncate = disagreement_penalty, disagreement_truncate
        self.disagreement_halt = disagreement_halt
        self.policy_validation, self.validation_freq = policy_validation, validation_freq
        self.validation_ratio, self.validation_revert = validation_ratio, validation_revert
        self.keep_best_policy, self.validation_starts = keep_best_policy, validation_starts
        self.keep_generation_start, self.policy_reset_every = keep_generation_start, policy_reset_every
        self._init_real_revert(
            real_revert_tolerance, real_revert_shrink, real_revert_noise, real_revert_last, real_revert_after_gain,
            real_revert_pin,
        )  # fmt: skip
        self.real_score_episodes = real_score_episodes
        self._init_real_candidates(real_candidates, real_candidates_average, real_candidate_spacing, real_candidate_episodes)
        self._init_real_champion(real_champion_at)
        self.generation = 0
        self.policy_queue: deque[dict[str, th.Tensor]] = deque(maxlen=n_queue)
        validate_settings(self)
        if self.env is not None:
            validate_spaces(self.observation_space, self.action_space, self._vec_normalize_env)
            self.env_id = self.env_id or env_id_of(self.env)
        if _init_setup_model:
            self._setup_model()

    @classmethod
    def from_zoo(cls, env_id: str, seed: int | None = None, **overrides: Any) -> "MIAgent":
        """
        MIAgent with the packaged settings of ``env_id`` (``mi.yml``: the paper's table; its ``default`` entry for an
        env it does not list), on the env the entry describes. See :func:`sb3_mi.settings.load_hyperparams`.

        :param env_id: Gymnasium id
        :param seed: Seed of the agent and its env
        :param overrides: Constructor keywords replacing the entry's (``verbose=1``, ``n_real_steps=500``, ...)
        :return: The agent; ``learn`` it for the entry's budget with ``load_hyperparams(env_id).n_timesteps``
        """
        from sb3_mi.settings import load_hyperparams

        agent = load_hyperparams(env_id, "mi").build(seed=seed, **overrides)
        assert isinstance(agent, cls)
        return agent

    def _setup_model(self) -> None:
        self.set_random_seed(self.seed)
        env_fns = self._setup_model_learning()
        self._setup_dream(env_fns.reward_fn, env_fns.termination_fn, env_fns.project_fn if self.project_states else None)
        # seconds spent in the parts of Algorithm 1 during the current learn() (the rest is TRPO in the dream)
        self.timings = {"real_collection": 0.0, "model_imitation": 0.0}

    def learn(
        self: SelfMIAgent,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "MI",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMIAgent:
        """
        Train with Model Imitation for ``total_timesteps`` REAL env steps.

        :param total_timesteps: Real env steps to take
        :param callback: Callback(s) called at every real env step (EvalCallback, CheckpointCallback, ...)
        :param log_interval: Dump the logs every ``log_interval`` generations
        :param tb_log_name: The name of the run for tensorboard logging
        :param reset_num_timesteps: Whether to reset the real-step counter
        :param progress_bar: Display a progress bar of real steps (tqdm and rich)
        :return: The trained agent
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        self.trpo.set_logger(self.logger)
        self.timings = dict.fromkeys(self.timings, 0.0)
        callback.on_training_start(locals(), globals())
        loop = ModelImitationCallback(self, callback, total_timesteps, log_interval)
        self.trpo.learn(total_timesteps=2**62, callback=loop, log_interval=None, reset_num_timesteps=False)  # type: ignore[arg-type]
        callback.on_training_end()
        return self
