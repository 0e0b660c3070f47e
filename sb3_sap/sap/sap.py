"""Soft Action Particle (SAP, Kang, Lee and Oh, IROS 2019) as an SB3 off-policy algorithm."""

import io
import math
import pathlib
import weakref
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, Schedule
from stable_baselines3.common.utils import FloatSchedule, get_parameters_by_name, update_learning_rate
from torch.nn import functional as F

from sb3_sap.common.deferred_buffer import DeferredReplayBufferMixin
from sb3_sap.sap.checks import (
    CHECKED_HYPERPARAMETERS,
    check_action_space,
    check_hyperparameters,
    parse_ent_coef,
    resolve_policy_settings,
)
from sb3_sap.sap.critic import ParticleCritic
from sb3_sap.sap.ent_coef import ENTROPY_STATES, LEGACY_ENTROPY_STATES, LearnedEntCoefMixin, spread_states
from sb3_sap.sap.particle_q import ParticleQEvaluator
from sb3_sap.sap.particles import ActionParticles, auto_d_min
from sb3_sap.sap.policies import (
    POLICY_SETTING_DEFAULTS,
    POLICY_SETTINGS,
    ActionParticlePolicy,
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    PolicySetting,
    soft_value,
    softmax_entropy,
)
from sb3_sap.sap.precision import resolve_precision
from sb3_sap.sap.rollout import ParticleRolloutMixin
from sb3_sap.sap.utils import fused_polyak_update

SelfSAP = TypeVar("SelfSAP", bound="SAP")


class AfterPolicyLoad:
    """
    The post-hook of the policy's ``load_state_dict``: it tells the algorithm that new weights came in. It holds a
    weak reference, so that the policy does not keep the algorithm alive. A deep copy of the algorithm gives its
    policy a hook on the copy; a policy copied or pickled alone has no algorithm to tell.

    :param model: the algorithm whose policy it hooks
    """

    def __init__(self, model: "SAP | None") -> None:
        self.model = None if model is None else weakref.ref(model)

    def __call__(self, module: th.nn.Module, incompatible_keys: Any) -> None:
        model = None if self.model is None else self.model()
        if model is not None:
            model._after_policy_load()

    def __deepcopy__(self, memo: dict[int, Any]) -> "AfterPolicyLoad":
        model = None if self.model is None else self.model()
        return AfterPolicyLoad(memo.get(id(model)))

    def __reduce__(self) -> tuple[type, tuple[None]]:
        return AfterPolicyLoad, (None,)


class SAP(ParticleRolloutMixin, LearnedEntCoefMixin, DeferredReplayBufferMixin, OffPolicyAlgorithm):
    """
    Soft Action Particle method. A set of N Gaussian action particles replaces the actor; the policy is
    ``softmax_i(Q(s, a_i) / alpha)`` and the critic learns from the soft target
    ``r + gamma * alpha * logsumexp_i(Q_target(s', a_i) / alpha)``. Every ``particle_update_interval``
    gradient steps the particles climb the policy-weighted gradient of Q (eq. 7/8), their means are
    projected back into the action box, and crowded particles are resampled (eq. 9).

    Paper: "Soft Action Particle Deep Reinforcement Learning for a Continuous Action Space", IROS 2019.
    The method is the paper's. The defaults are not its settings: they are tuned for short budgets (see the
    benchmarks in the documentation), with alpha learned (``ent_coef="auto"``). Each parameter names the authors'
    value (their code: rllab-snu/soft_action_particle_method); ``PAPER_HYPERPARAMS`` holds them all, for
    ``SAP("MlpPolicy", env, **PAPER_HYPERPARAMS)``.

    :param policy: the policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy, ...)
    :param env: the environment to learn from (if registered in Gym, can be str)
    :param learning_rate: learning rate of the Q network and of log alpha, a float or a schedule (default 1.66e-3;
        authors' code: 1e-4)
    :param particle_learning_rate: Adam learning rate of the particle means and stds, a float or a schedule
        (default 1.9e-3; authors' code: 1e-2)
    :param buffer_size: size of the replay buffer (authors' code: 1e6)
    :param learning_starts: how many steps to collect before the first gradient step (SB3's meaning; default
        10,000, the authors' and rl-zoo3's for MuJoCo)
    :param warmup_steps: steps at the start in which SAP acts by a uniformly picked particle's Gaussian
        instead of its softmax policy, as the authors' 10,000 initial steps do. ``None`` (default): as long as
        ``learning_starts``, so nothing learns while it lasts, as in SB3. The authors train during it: their
        setting is ``learning_starts=batch_size, warmup_steps=10_000``
    :param warmup_actions: how SAP acts during the warm-up: ``"particles"`` (default, the authors': a uniformly
        picked particle's Gaussian) or ``"uniform"`` (beyond the paper: uniform actions in the box, as SB3's SAC
        acts before ``learning_starts``; the critic's first data then covers the box instead of N points)
    :param batch_size: minibatch size (default 256, as SAC's; authors' code: 100)
    :param tau: Polyak coefficient of the target critic and the target particles (default 0.0106; paper and
        code: 0.001)
    :param gamma: discount factor (default 0.9995; authors' code: 0.99)
    :param train_freq: update the model every ``train_freq`` steps, or ``(n, "episode")``
    :param gradient_steps: gradient steps per rollout (-1: as many as environment steps were taken)
    :param action_noise: optional extra action noise; SAP explores through its softmax without it
    :param replay_buffer_class: replay buffer class (chosen automatically when None)
    :param replay_buffer_kwargs: keyword arguments of the replay buffer
    :param optimize_memory_usage: memory-efficient replay buffer variant (see SB3's ReplayBuffer)
    :param n_steps: n-step returns for the critic, through SB3's NStepReplayBuffer
    :param n_particles: number of particles N, the paper's N_A (``None``: the policy's default, 8; paper Table I:
        128). This, ``sigma_max``, ``n_critics``, ``refine_steps``, ``refine_step_size`` and ``particle_init_range``
        build the policy, so ``policy_kwargs`` may carry them instead; given in both places with different values,
        they raise
    :param ent_coef: entropy coefficient alpha of the softmax policy and the soft target, a float > 0 (fixed),
        or ``"auto"`` (default, as SAC's): log alpha is learned so that the entropy of the particle softmax
        tracks ``target_entropy``, as SAC does for its temperature; ``"auto_0.1"`` starts it at 0.1 instead
        of 1.0. Learned, alpha follows the reward's scale; it is kept inside ``ent_coef.ENT_COEF_BOUNDS``, and a loaded or
        transferred model goes on from its own alpha. The authors fix it (their grid: 0.5, 0.1, 0.01)
    :param target_entropy: the entropy, in nats, that ``ent_coef="auto"`` aims the particle softmax at.
        It lies in ``[0, log N]``; ``"auto"`` is ``ent_coef.TARGET_ENTROPY_FRACTION * log(N)``
    :param ent_coef_entropy: with ``ent_coef="auto"``, the softmax whose entropy alpha drives towards
        ``target_entropy``: ``"acting"`` (default), the policy that acts (online critic and particles) on
        ``ent_coef_states`` of the batch's states, an evaluation of its own at every gradient step; or
        ``"target"``, the soft target's softmax (target critic and particles, on the next states), which the target
        computes anyway, so that learning alpha costs no evaluation. ``"target"`` cannot be combined with
        ``target_subset``. Or ``"visited"``: the softmaxes the policy acted from in its rollouts since the last
        ``train`` call, on the states it visited, which acting computes anyway; alpha does not move while no such
        action was taken (the warm-up)
    :param ent_coef_states: with ``ent_coef="auto"`` and ``ent_coef_entropy="acting"``, how many of the batch's states
        (evenly spaced through it) the acting policy's entropy is measured on at each gradient step, an integer >= 1
        (``None``, the default: ``ent_coef.ENTROPY_STATES``, 8; a smaller batch is measured whole; a model saved before
        the setting existed loads with the 32 it was trained with, whatever the default). Fewer cost less and
        estimate the same mean, less precisely; the other rules do not use it
    :param d_min: two means closer than this Euclidean distance are a crowded pair (eq. 9), or ``"auto"``
        (default): the distance ``particles.auto_d_min`` gives for N and the action dimension (0.95 for N = 8 in 6
        dimensions, smaller for more particles or fewer dimensions), times ``particle_init_range``; ``d_min_``
        holds the value in use.
        The authors' code compares the squared distance with its ``min_d``: their HalfCheetah value
        0.3 is ``d_min = sqrt(0.3) = 0.548``
    :param sigma_max: upper bound of every particle std in the scaled action space (``None``: the policy's
        default, 0.058; authors' code: bound / 10, 0.1)
    :param particle_update_interval: gradient steps between particle updates, the paper's c (default 50;
        paper and code: 100)
    :param particle_update: ``"weighted"`` (eq. 7/8, SAP), ``"naive"`` (the plain mean of grad_a Q,
        the "Grad" ablation) or ``"none"``: the "Fixed particles" ablation, as in the authors' code: the
        particles and their target copies never change (no gradient step, no resampling, no target
        update). It needs ``resampling="none"``; any other resampling raises a ValueError
    :param resampling: ``"random"`` (uniform re-draw), ``"dpp"`` (greedy DPP re-draw, the authors' choice
        for Swimmer and Hopper) or ``"none"``
    :param use_target_particles: draw the soft target's actions from the Polyak-averaged target particles
        (default, as the authors' code does: the target then moves as slowly as the target critic, instead
        of jumping every ``particle_update_interval`` steps) or from the online particles
    :param n_critics: number of Q networks (``None``: the policy's default, 2, as SAC's; the paper: 1). Also
        accepted in ``policy_kwargs``, where SAC and TQC take it. With more than one the soft target takes their minimum,
        while the particle update and acting use their mean
    :param refine_steps: beyond the paper: when acting, this many steps of gradient ascent on Q from the chosen
        particle's mean make the action per-state (``refinement.refine_actions``). ``None``: the policy's default,
        5; 0 is the paper's policy. Also accepted in ``policy_kwargs``. The soft target and the particle step are
        unchanged
    :param refine_step_size: the first refinement step's length in the scaled action space (``None``: the policy's
        default, 0.1); also accepted in ``policy_kwargs``
    :param particle_init_range: beyond the paper: the means start, and are re-drawn by the resampling, uniform in
        ``[-r, r]^D`` of the scaled action space (``None``: the policy's default, 0.5; the paper's is 1.0, the whole
        box); ``d_min="auto"`` scales with it. Also accepted in ``policy_kwargs``
    :param target_update_interval: gradient steps between two Polyak updates of the target critic
    :param target_precision: how the soft target's B x N evaluation of the target critic runs (see
        ``particle_q.ParticleQEvaluator``). ``"float32"``: the exact path. ``"bfloat16"``: its hidden layers on
        a bfloat16 copy of the target critic, refreshed after every Polyak update (first and last layers stay
        float32; Q within about 0.1% of the exact value). ``"auto"`` (default) picks bfloat16 where the
        hardware multiplies it fast (a CPU with AMX, a CUDA device with bfloat16) and float32 elsewhere,
        once, at set-up: ``target_precision_`` holds the choice, a saved model keeps it, and ``verbose=1``
        prints it
    :param target_subset: evaluate the soft target on a random subset of K of the N particles, drawn anew
        every gradient step, with the ``alpha * log(N / K)`` correction that keeps the sum's scale
        (``None``: all N, the method as published)
    :param compile_target: ``torch.compile`` the soft target's particle Q evaluation (the first call
        compiles, which takes a while; if compiling fails, it runs eagerly with one warning)
    :param stats_window_size: window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments for the policy on creation (``net_arch``, ...)
    :param verbose: verbosity level: 0 no output, 1 info, 2 debug
    :param seed: seed for the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: ActionParticlePolicy
    # POLICY_SETTINGS, set from whichever route gave them (see resolve_policy_settings), one value with the policy's
    n_particles = PolicySetting[int]()
    sigma_max = PolicySetting[float]()
    n_critics = PolicySetting[int]()
    refine_steps = PolicySetting[int]()
    refine_step_size = PolicySetting[float]()
    particle_init_range = PolicySetting[float]()
    # A model saved before ent_coef_states existed measured the entropy on 32 states: it loads with them.
    ent_coef_states: int = LEGACY_ENTROPY_STATES
    critic: ParticleCritic
    critic_target: ParticleCritic
    particles: ActionParticles

    def __init__(
        self,
        policy: str | type[ActionParticlePolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1.66e-3,
        particle_learning_rate: float | Schedule = 1.9e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 10_000,
        warmup_steps: int | None = None,
        warmup_actions: str = "particles",
        batch_size: int = 256,
        tau: float = 0.0106,
        gamma: float = 0.9995,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        n_particles: int | None = None,
        ent_coef: float | str = "auto",
        target_entropy: float | str = "auto",
        ent_coef_entropy: str = "acting",
        ent_coef_states: int | None = None,
        d_min: float | str = "auto",
        sigma_max: float | None = None,
        particle_update_interval: int = 50,
        particle_update: str = "weighted",
        resampling: str = "random",
        use_target_particles: bool = True,
        n_critics: int | None = None,
        refine_steps: int | None = None,
        refine_step_size: float | None = None,
        particle_init_range: float | None = None,
        target_update_interval: int = 1,
        target_precision: str = "auto",
        target_subset: int | None = None,
        compile_target: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        # The settings that the policy is built with have one value each, from the argument or policy_kwargs.
        settings = resolve_policy_settings(
            policy_kwargs or {},
            dict(
                n_particles=n_particles,
                sigma_max=sigma_max,
                n_critics=n_critics,
                refine_steps=refine_steps,
                refine_step_size=refine_step_size,
                particle_init_range=particle_init_range,
            ),
            # SAP's own: policy_kwargs may only repeat them.
            ent_coef=parse_ent_coef(ent_coef)[0],
            particle_learning_rate=FloatSchedule(particle_learning_rate)(1),
        )
        # Set before SB3's __init__, so that a bad value raises before an environment is built.
        for name in POLICY_SETTINGS:
            setattr(self, name, settings[name])
        self.particle_learning_rate = particle_learning_rate
        self.warmup_steps = warmup_steps
        self.warmup_actions = warmup_actions
        self.ent_coef = ent_coef
        self.target_entropy = target_entropy
        self.ent_coef_entropy = ent_coef_entropy
        # SB3's load builds the model with _init_setup_model=False, then restores the saved attributes: a model saved
        # before ent_coef_states existed keeps the class attribute, the 32 states it was trained with.
        if ent_coef_states is not None or _init_setup_model:
            self.ent_coef_states = ENTROPY_STATES if ent_coef_states is None else ent_coef_states
        self.d_min = d_min
        self.particle_update_interval = particle_update_interval
        self.particle_update = particle_update
        self.resampling = resampling
        self.use_target_particles = use_target_particles
        self.target_update_interval = target_update_interval
        # SB3's own settings that SAP checks: OffPolicyAlgorithm sets them again, to the same values.
        self.batch_size, self.learning_starts, self.tau, self.gamma = batch_size, learning_starts, tau, gamma
        self.target_precision = target_precision
        # What "auto" resolved to, once: a saved model keeps it (see _setup_target_evaluation).
        self.target_precision_: str | None = None
        self.target_subset = target_subset
        self.compile_target = compile_target
        self._check_hyperparameters()
        # Cast only once checked: 2.5 particles must raise, not become 2. Each setting takes its default's type.
        for name in POLICY_SETTINGS:
            setattr(self, name, type(POLICY_SETTING_DEFAULTS[name])(getattr(self, name)))
        self.particle_update_interval = int(self.particle_update_interval)
        self.ent_coef_states = int(self.ent_coef_states)
        if self.d_min != "auto":
            self.d_min = float(self.d_min)
        if not isinstance(env, str) and env is not None:
            # Before SB3's own assertion, which does not name the parameter.
            check_action_space(env.action_space)
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            support_multi_env=True,
            sde_support=False,
            # Checked by check_action_space, with a message that says what is wrong.
            supported_action_spaces=None,
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        check_action_space(self.action_space)
        # Again here for SAP.load, which restores the attributes without __init__'s arguments: a model saved
        # before a combination was refused must not load as something else.
        self._check_hyperparameters()
        # From ent_coef on every set-up, also SAP.load's: SAP.load(path, ent_coef=...) switches the rule.
        self.initial_ent_coef, self.learn_ent_coef = parse_ent_coef(self.ent_coef)
        self.particle_lr_schedule = FloatSchedule(self.particle_learning_rate)
        action_dim = get_action_dim(self.action_space)
        # "auto" is the distance for means uniform in the whole box, scaled to the range they are drawn from.
        auto = auto_d_min(self.n_particles, action_dim) * self.particle_init_range
        self.d_min_ = auto if self.d_min == "auto" else float(self.d_min)
        # A copy: the caller's dict stays as it was. The policy only needs the first particle learning rate;
        # train() follows the schedule from there.
        self.policy_kwargs = {
            **self.policy_kwargs,
            **{name: getattr(self, name) for name in POLICY_SETTINGS},
            "ent_coef": self.initial_ent_coef,
            "particle_learning_rate": self.particle_lr_schedule(1),
        }
        super()._setup_model()
        self._create_aliases()
        self.batch_norm_stats = get_parameters_by_name(self.critic, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.critic_target, ["running_"])
        self._critic_params = list(self.critic.parameters())
        self._critic_target_params = list(self.critic_target.parameters())
        self._particle_diagnostics: dict[str, th.Tensor] = {}
        self._setup_target_evaluation()
        self._setup_ent_coef()
        # Whatever loads the policy's weights (set_parameters, SAP.load, policy.load_state_dict), alpha and the
        # evaluators' copies follow them.
        self.policy.register_load_state_dict_post_hook(AfterPolicyLoad(self))

    def _after_policy_load(self) -> None:
        """New weights in the policy: log alpha goes on from the policy's (a fixed alpha stays), the evaluators re-copy."""
        self._sync_ent_coef()
        self.target_evaluator.sync()

    def _check_hyperparameters(self) -> None:
        check_hyperparameters({name: getattr(self, name) for name in CHECKED_HYPERPARAMETERS})

    def _setup_target_evaluation(self) -> None:
        """Resolve ``target_precision`` (once: a loaded model keeps its resolution) and build the soft target's evaluator."""
        if self.target_precision_ is None:
            self.target_precision_, reason = resolve_precision(self.target_precision, self.device, self.critic.relu_heads)
            if self.verbose >= 1:
                resolved = f"the soft target runs in {self.target_precision_} ({reason})"
                print(f"SAP: target_precision={self.target_precision!r}: {resolved}")
        self.target_evaluator = ParticleQEvaluator(self.critic_target, self.target_precision_, compile=self.compile_target)

    def _create_aliases(self) -> None:
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target
        self.particles = self.policy.particles

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.critic.optimizer] + ([self.ent_coef_optimizer] if self.ent_coef_optimizer else []))
        update_learning_rate(self.particles.optimizer, self.particle_lr_schedule(self._current_progress_remaining))
        ent_coef = self.policy.ent_coef_tensor
        if self.log_ent_coef is not None:
            # log alpha may have been set from outside (a user, a callback): bring it inside its bounds first.
            self._apply_log_ent_coef()

        # Statistics stay on the device until the end of the call, so the loop never waits on it.
        critic_losses: list[th.Tensor] = []
        q_means: list[th.Tensor] = []
        target_entropies: list[th.Tensor] = []
        entropies: list[th.Tensor] = []
        ent_coef_losses: list[th.Tensor] = []
        at_bound: list[th.Tensor] = []
        assert self.replay_buffer is not None, "learn() builds the replay buffer before it trains"
        # Which entropy a learned alpha tracks: the acting policy's (evaluated here, or recorded where it acted) or
        # the soft target's softmax.
        alpha_from_acting = self.ent_coef_optimizer is not None and self.ent_coef_entropy == "acting"
        alpha_from_target = self.ent_coef_optimizer is not None and self.ent_coef_entropy == "target"
        visited = self._take_visited_entropy() if self.ent_coef_optimizer is not None else None
        if visited is not None:
            entropies.append(visited)
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            # For n-step replay, the discount is gamma**n (or less after an early termination).
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma

            if alpha_from_acting:
                entropy = self.policy_entropy(spread_states(replay_data.observations, self.ent_coef_states))
                entropies.append(entropy)
                ent_coef_losses.append(self._ent_coef_step(entropy, at_bound))
            elif visited is not None:
                # Every gradient step of the call steps alpha, as with the other rules, on what the policy acted from.
                ent_coef_losses.append(self._ent_coef_step(visited, at_bound))

            with th.no_grad():
                target_q_values, next_q_values = self.soft_target(
                    replay_data.rewards, replay_data.dones, replay_data.next_observations, discounts
                )
                target_entropies.append(softmax_entropy(next_q_values, ent_coef).mean())
            if alpha_from_target:
                # After the target, which used the alpha of this step: the next step's target uses the new one.
                ent_coef_losses.append(self._ent_coef_step(target_entropies[-1], at_bound))

            current_q_values = self.critic(replay_data.observations, replay_data.actions)
            critic_loss = sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
            assert isinstance(critic_loss, th.Tensor)
            critic_losses.append(critic_loss.detach())
            q_means.append(current_q_values[0].detach().mean())

            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            self._n_updates += 1
            if self._n_updates % self.target_update_interval == 0:
                fused_polyak_update(self._critic_params, self._critic_target_params, self.tau)
                # Running statistics are copied, not averaged.
                fused_polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
                self.target_evaluator.sync()
            if self._n_updates % self.particle_update_interval == 0:
                self._update_particles(replay_data.observations)

        self._record(critic_losses, q_means, target_entropies, entropies, ent_coef_losses, at_bound)

    def soft_target(
        self,
        rewards: th.Tensor,
        dones: th.Tensor,
        next_observations: PyTorchObs,
        discounts: float | th.Tensor,
        noise: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        The soft Bellman target ``y = r + gamma (1 - done) alpha logsumexp_i(Q_target(s', a_i) / alpha)``
        for one draw of the (target) particles, shared by the batch. With several critics, Q_target is
        their minimum. ``target_subset`` evaluates a random K of the N particles and adds ``alpha log(N / K)``.

        :param rewards: rewards, shape ``(B, 1)``
        :param dones: episode-end flags (terminations only), shape ``(B, 1)``
        :param next_observations: the next observations
        :param discounts: gamma, or the per-sample discounts of n-step returns
        :param noise: eps of the particle draw, shape ``(N, D)``; drawn when None
        :return: the targets ``(B, 1)`` and the Q-values ``(B, K)`` they were made from
        """
        ent_coef = self.policy.ent_coef_tensor
        features = self.critic_target.extract_features(next_observations, self.critic_target.features_extractor)
        actions, _ = self.particles.sample(target=self.use_target_particles, noise=noise)
        correction: float | th.Tensor = 0.0
        if self.target_subset is not None and self.target_subset < self.n_particles:
            subset = th.randperm(self.n_particles, device=actions.device)[: self.target_subset]
            actions = actions[subset]
            correction = ent_coef * math.log(self.n_particles / self.target_subset)
        next_q_values = self.target_evaluator(features, actions).amin(dim=0)
        next_values = (soft_value(next_q_values, ent_coef) + correction).unsqueeze(-1)
        return rewards + (1 - dones) * discounts * next_values, next_q_values

    def particle_objective(self, observations: PyTorchObs, noise: th.Tensor | None = None) -> th.Tensor:
        """
        What the particle step ascends. ``"weighted"``: ``sum_s sum_i stopgrad(pi(a_i|s)) Q(s, a_i)`` with
        ``a_i = clip(mu_i + sigma_i eps_i)``, whose gradients are eq. 7 (means) and eq. 8 (stds), summed
        over the batch as in the authors' code. ``"naive"``: ``sum_s sum_i Q(s, a_i)``, the plain gradient
        of Q. The critic is held fixed: only the particles get gradients.

        :param observations: a batch of observations
        :param noise: eps of the particle draw, shape ``(N, D)``; drawn when None
        :return: the objective, a scalar
        """
        return self._particle_objective(observations, noise)[0]

    def _particle_objective(self, observations: PyTorchObs, noise: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        """:return: ``particle_objective``, and the entropy of the policy weights it used (a free diagnostic)"""
        with th.no_grad():
            features = self.critic.extract_features(observations, self.critic.features_extractor)
        actions, _ = self.particles.sample(noise=noise)
        q_values = self.policy.particle_q_values(features, actions)
        ent_coef = self.policy.ent_coef_tensor
        entropy = softmax_entropy(q_values.detach(), ent_coef).mean()
        if self.particle_update == "naive":
            return q_values.sum(), entropy
        weights = th.softmax(q_values.detach() / ent_coef, dim=-1)
        return (weights * q_values).sum(), entropy

    def _update_particles(self, observations: PyTorchObs) -> None:
        """
        One particle step (section IV-B): a gradient step on ``particle_objective``, then the std clip,
        the projection of the means, the resampling of crowded particles and the target particle update.
        With ``particle_update="none"`` (fixed particles) only the diagnostics are taken.
        """
        if self.particle_update == "none":
            # The authors' Fixed ablation: no step, no re-draw and no target update; the logger still shows the set.
            n_resampled = th.zeros((), dtype=th.long, device=self.device)
            self._particle_diagnostics = {**self.particles.diagnostics(self.d_min_), "n_resampled": n_resampled}
            return
        diagnostics: dict[str, th.Tensor] = {}
        self.particles.optimizer.zero_grad()
        objective, diagnostics["policy_entropy"] = self._particle_objective(observations)
        # Only the particles need gradients: the critic's weight gradients would be wasted work.
        (-objective).backward(inputs=list(self.particles.parameters()))
        self.particles.optimizer.step()
        self.particles.constrain_()

        diagnostics.update(self.particles.diagnostics(self.d_min_))
        diagnostics["n_resampled"] = self.particles.resample_(self.resampling, self.d_min_)
        self._particle_diagnostics = diagnostics
        self.particles.update_targets_(self.tau)

    def _record(
        self,
        critic_losses: list[th.Tensor],
        q_means: list[th.Tensor],
        target_entropies: list[th.Tensor],
        entropies: list[th.Tensor],
        ent_coef_losses: list[th.Tensor],
        at_bound: list[th.Tensor],
    ) -> None:
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self._record_ent_coef(entropies, ent_coef_losses, at_bound, entropies if entropies else target_entropies)
        if critic_losses:
            stats = th.stack([th.stack(critic_losses), th.stack(q_means), th.stack(target_entropies)]).mean(dim=1).cpu()
            self.logger.record("train/critic_loss", stats[0].item())
            self.logger.record("train/q_mean", stats[1].item())
            self.logger.record("train/target_softmax_entropy", stats[2].item())
        if self._particle_diagnostics:
            diagnostics = {key: value.item() for key, value in self._particle_diagnostics.items()}
            if not entropies and "policy_entropy" in diagnostics:
                # With a fixed alpha, the particle step's own softmax is the acting policy's entropy, for free.
                self.logger.record("train/policy_entropy", diagnostics["policy_entropy"])
            self.logger.record("train/particle_mean_distance", diagnostics["mean_distance"])
            self.logger.record("train/particle_close_pairs", diagnostics["close_pairs"])
            self.logger.record("train/n_resampled", diagnostics["n_resampled"])
            self.logger.record("train/sigma_mean", diagnostics["sigma_mean"])
            self.logger.record("train/particle_on_bound", diagnostics["on_bound"])
            self.logger.record("train/particle_mean_rms", diagnostics["mean_rms"])

    def set_parameters(
        self,
        load_path_or_dict: str | pathlib.Path | io.BufferedIOBase | dict[str, Any],
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        """
        SB3's ``set_parameters`` (also the path of ``SAP.load``), then what is derived from the new weights: the
        bfloat16 copies of the evaluators, and log alpha. The policy's ``ent_coef_tensor`` carries alpha: with
        ``ent_coef="auto"`` learning goes on from the alpha that came in; with a fixed ``ent_coef`` that value
        stays, whatever came in. The state of alpha's optimizer is taken where the parameters have one and
        ``ent_coef="auto"`` uses one, so a model saved with a fixed alpha loads with ``ent_coef="auto"`` and back.
        """
        if isinstance(load_path_or_dict, dict):
            params = dict(load_path_or_dict)
        else:
            _, params, _ = load_from_zip_file(load_path_or_dict, device=device, load_data=False)
        # Loading the policy's weights brings alpha and the evaluators along (_after_policy_load).
        super().set_parameters(self._ent_coef_params(params), exact_match=exact_match, device=device)

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """SB3's ``save``, with the policy's settings as they are now (``model.policy.refine_steps = 0`` included)."""
        for name in POLICY_SETTINGS:
            self.__dict__[name] = getattr(self.policy, name)
        super().save(path, exclude, include)

    def learn(
        self: SelfSAP,
        total_timesteps: int | float,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "SAP",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfSAP:
        return super().learn(
            total_timesteps=int(total_timesteps),
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        # Aliases and state that _setup_model derives again on load.
        derived = ["critic", "critic_target", "particles", "batch_norm_stats", "batch_norm_stats_target"]
        derived += ["_critic_params", "_critic_target_params"]
        derived += ["_particle_diagnostics", "target_evaluator", "_entropy_evaluator", "_visited_entropies"]
        # Parsed from ent_coef at set-up; log alpha is the log of the policy's ent_coef_tensor, which is saved.
        derived += ["initial_ent_coef", "learn_ent_coef", "log_ent_coef", "_ent_coef_bound_warned", "d_min_"]
        return [*super()._excluded_save_params(), *derived]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "critic.optimizer", "particles.optimizer"]
        if self.ent_coef_optimizer is not None:
            state_dicts.append("ent_coef_optimizer")
        return state_dicts, []
