"""Soft Action Particle (SAP, Kang, Lee and Oh, IROS 2019) as an SB3 off-policy algorithm."""

import io
import math
import pathlib
import warnings
import weakref
from collections import defaultdict
from collections.abc import Callable, Iterable
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, Schedule
from stable_baselines3.common.utils import FloatSchedule, get_parameters_by_name, polyak_update, update_learning_rate
from torch.nn import functional as F

from sb3_sap.sap.checks import (
    ENT_COEF_BOUNDS,
    check_action_space,
    check_hyperparameters,
    check_policy_kwargs,
    parse_ent_coef,
)
from sb3_sap.sap.fast import ParticleQEvaluator, resolve_precision
from sb3_sap.sap.particles import ActionParticles, auto_d_min
from sb3_sap.sap.policies import (
    POLICY_SETTING_DEFAULTS,
    POLICY_SETTINGS,
    ActionParticlePolicy,
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    ParticleCritic,
    soft_value,
    softmax_entropy,
)
from sb3_sap.sap.refinement import refine_actions

SelfSAP = TypeVar("SelfSAP", bound="SAP")

# target_entropy="auto" aims the particle softmax at this fraction of its largest entropy, log N.
TARGET_ENTROPY_FRACTION = 0.5
# A learned alpha's loss measures the acting policy's entropy, a B x N evaluation of the online critic, on this many
# of the batch's states: a thirty-second of the cost on a 256-state batch, for the same mean.
ENTROPY_STATES = 8


def spread_states(observations: PyTorchObs, n_states: int) -> PyTorchObs:
    """:return: ``n_states`` observations evenly spaced through the batch (each key's, for a dict), as a batch may be
    ordered (HER's: real transitions first, relabelled ones after)"""

    def spread(values: th.Tensor) -> th.Tensor:
        return values[:: max(1, values.shape[0] // n_states)][:n_states]

    if isinstance(observations, dict):
        return {key: spread(value) for key, value in observations.items()}
    return spread(observations)


class AfterPolicyLoad:
    """The post-hook of the policy's ``load_state_dict``, which tells the algorithm, held by a weak reference (that of a
    deep copy, none for a policy copied or pickled alone), that new weights came in."""

    def __init__(self, model: "SAP | None") -> None:
        self.model: Callable[[], SAP | None] = (lambda: None) if model is None else weakref.ref(model)

    def __call__(self, module: th.nn.Module, incompatible_keys: Any) -> None:
        model = self.model()
        if model is not None:
            model._after_policy_load()

    def __deepcopy__(self, memo: dict[int, Any]) -> "AfterPolicyLoad":
        return AfterPolicyLoad(memo.get(id(self.model())))

    def __reduce__(self) -> tuple[type, tuple[None]]:
        return AfterPolicyLoad, (None,)


class SAP(OffPolicyAlgorithm):
    """
    Soft Action Particle method (SAP): N Gaussian action particles replace the actor. The policy is
    ``softmax_i(Q(s, a_i) / alpha)``, the critic learns from ``r + gamma * alpha * logsumexp_i(Q_target(s', a_i) /
    alpha)`` at the Polyak-averaged target particles, and every ``particle_update_interval`` gradient steps the
    particles climb the policy-weighted gradient of Q (eq. 7/8), are projected into the action box, and are resampled
    where crowded (eq. 9).

    Paper: "Soft Action Particle Deep Reinforcement Learning for a Continuous Action Space", IROS 2019. The defaults
    are tuned for short budgets; each parameter names the authors' value (their code:
    rllab-snu/soft_action_particle_method), and ``SAP("MlpPolicy", env, **PAPER_HYPERPARAMS)`` takes them all. The
    policy's settings of the method (``n_particles``, ``sigma_max``, ``n_critics``, ``refine_steps``,
    ``refine_step_size``, ``particle_init_range``, ``deterministic_critic``) go in ``policy_kwargs``
    (:class:`~sb3_sap.ActionParticlePolicy`).

    :param policy: the policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy, ...)
    :param env: the environment to learn from (if registered in Gym, can be str)
    :param learning_rate: learning rate of the Q network and of log alpha, or a schedule (authors' code: 1e-4)
    :param particle_learning_rate: learning rate of the particle means and stds, or a schedule (authors' code: 1e-2)
    :param buffer_size: size of the replay buffer (authors' code: 1e6)
    :param learning_starts: how many steps to collect before the first gradient step (authors' code: from the first
        minibatch, 100)
    :param warmup_steps: steps at the start in which SAP acts by a uniformly picked particle's Gaussian instead of its
        policy (``None``: ``learning_starts``). The authors train meanwhile: ``learning_starts=batch_size,
        warmup_steps=10_000``
    :param batch_size: minibatch size (authors' code: 100)
    :param tau: Polyak coefficient of the target critic and the target particles (paper and code: 0.001)
    :param gamma: discount factor (authors' code and SAC: 0.99)
    :param train_freq: update the model every ``train_freq`` steps, or ``(n, "episode")``
    :param gradient_steps: gradient steps per rollout (-1: as many as environment steps were taken)
    :param action_noise: optional extra action noise; SAP explores through its softmax without it
    :param replay_buffer_class: replay buffer class (chosen automatically when None)
    :param replay_buffer_kwargs: keyword arguments of the replay buffer
    :param optimize_memory_usage: memory-efficient replay buffer variant (see SB3's ReplayBuffer)
    :param n_steps: n-step returns for the critic, through SB3's NStepReplayBuffer
    :param ent_coef: entropy coefficient alpha: a float in ``ENT_COEF_BOUNDS``, or ``"auto"`` (``"auto_0.1"``: from
        0.1 instead of 1): log alpha is learned, inside the bounds, so that the softmax entropy on ``ENTROPY_STATES``
        of each batch's states tracks ``target_entropy``, as SAC learns its temperature. The authors fix it (their
        grid: 0.5, 0.1, 0.01)
    :param target_entropy: the entropy in nats that ``ent_coef="auto"`` aims at, in ``[0, log N]``; ``"auto"``:
        ``TARGET_ENTROPY_FRACTION * log(N)``
    :param d_min: the Euclidean distance under which two means are a crowded pair (eq. 9). ``"auto"``:
        ``particles.auto_d_min`` (0.95 for N = 8 in 6 dimensions) times ``particle_init_range``, kept in ``d_min_``.
        The authors compare the squared distance: their HalfCheetah ``min_d`` 0.3 is ``d_min = sqrt(0.3)``
    :param particle_update_interval: gradient steps between particle updates, the paper's c (paper and code: 100)
    :param particle_update: ``"weighted"`` (eq. 7/8), ``"naive"`` (the plain mean of grad_a Q, the "Grad" ablation)
        or ``"none"`` (the "Fixed particles" ablation, with ``resampling="none"``: particles and targets never change)
    :param resampling: ``"random"`` (uniform re-draw), ``"dpp"`` (greedy DPP re-draw, the authors' choice for Swimmer
        and Hopper) or ``"none"``
    :param target_update_interval: gradient steps between two Polyak updates of the target critic
    :param target_precision: how the soft target's B x N evaluation runs (``fast.ParticleQEvaluator``): ``"float32"``
        (the critic itself), ``"bfloat16"`` (Q within 2% of its spread, typically 0.1%; ReLU critics only) or
        ``"auto"``: bfloat16 where the hardware multiplies it fast and the critic is ReLU, float32 elsewhere, chosen
        once, kept in ``target_precision_`` and by a saved model, and printed at ``verbose=1``
    :param stats_window_size: window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: arguments of the policy (``net_arch``, ``n_particles``, ``refine_steps``, ...)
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
        batch_size: int = 256,
        tau: float = 0.0106,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: float | str = "auto",
        target_entropy: float | str = "auto",
        d_min: float | str = "auto",
        particle_update_interval: int = 50,
        particle_update: str = "weighted",
        resampling: str = "random",
        target_update_interval: int = 1,
        target_precision: str = "auto",
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        # Set and checked before SB3's __init__, so that a bad value raises before an environment is built.
        self.learning_rate, self.particle_learning_rate = learning_rate, particle_learning_rate
        self.warmup_steps = warmup_steps
        self.batch_size, self.learning_starts, self.tau, self.gamma = batch_size, learning_starts, tau, gamma
        self.ent_coef = ent_coef
        self.target_entropy = target_entropy
        self.d_min = d_min
        self.particle_update_interval = particle_update_interval
        self.particle_update = particle_update
        self.resampling = resampling
        self.target_update_interval = target_update_interval
        self.target_precision = target_precision
        # What "auto" resolved to, once: a saved model keeps it.
        self.target_precision_: str | None = None
        check_hyperparameters(self, policy_kwargs or {})
        # What the policy gets from SAP's own arguments: a caller's policy_kwargs may only repeat it.
        initial_lr = FloatSchedule(particle_learning_rate)(1)
        check_policy_kwargs(policy_kwargs or {}, ent_coef=parse_ent_coef(ent_coef)[0], particle_learning_rate=initial_lr)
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
            supported_action_spaces=None,  # check_action_space says what is wrong
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        check_action_space(self.action_space)
        # Again for SAP.load, which restores the attributes without __init__; ent_coef is parsed again, so that
        # SAP.load(path, ent_coef=...) switches the rule.
        check_hyperparameters(self, self.policy_kwargs)
        self.initial_ent_coef, self.learn_ent_coef = parse_ent_coef(self.ent_coef)
        self.particle_lr_schedule = FloatSchedule(self.particle_learning_rate)
        # Each setting of the method in its default's type (checked first: 2.5 particles raise, 8.0 become 8).
        settings = {
            name: type(default)(self.policy_kwargs.get(name, default)) for name, default in POLICY_SETTING_DEFAULTS.items()
        }
        # "auto" is the distance for means uniform in the whole box, scaled to the range they are drawn from.
        auto = auto_d_min(settings["n_particles"], get_action_dim(self.action_space)) * settings["particle_init_range"]
        self.d_min_ = auto if self.d_min == "auto" else float(self.d_min)
        # A copy, the caller's dict unchanged; train() follows the particle learning rate's schedule from its start.
        self.policy_kwargs = {
            **self.policy_kwargs,
            **settings,
            "ent_coef": self.initial_ent_coef,
            "particle_learning_rate": self.particle_lr_schedule(1),
        }
        super()._setup_model()

        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target
        self.particles = self.policy.particles
        self.batch_norm_stats = get_parameters_by_name(self.critic, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.critic_target, ["running_"])
        self._critic_params = list(self.critic.parameters())
        self._critic_target_params = list(self.critic_target.parameters())
        self._particle_diagnostics: dict[str, th.Tensor] = {}
        if self.target_precision_ is None:
            self.target_precision_, reason = resolve_precision(self.target_precision, self.device, self.critic.relu_heads)
            if self.verbose >= 1:
                print(f"SAP: target_precision={self.target_precision!r} runs in {self.target_precision_} ({reason})")
        self.target_evaluator = ParticleQEvaluator(self.critic_target, self.target_precision_)
        self._setup_ent_coef()
        # Whatever loads the policy's weights (set_parameters, SAP.load, policy.load_state_dict), alpha and the
        # evaluators' copies follow them.
        self.policy.register_load_state_dict_post_hook(AfterPolicyLoad(self))

    @th.no_grad()
    def _after_policy_load(self) -> None:
        """New weights in the policy: a fixed alpha is put back, a learned one goes on from the policy's log alpha."""
        if self.log_ent_coef is None:
            self.policy.ent_coef_tensor.fill_(self.initial_ent_coef)
            self.policy.log_ent_coef_tensor.fill_(math.log(self.initial_ent_coef))
        else:
            self.log_ent_coef.copy_(self.policy.log_ent_coef_tensor.view_as(self.log_ent_coef))
            self._apply_log_ent_coef()
            self._entropy_evaluator.sync()
        self.target_evaluator.sync()

    def _setup_ent_coef(self) -> None:
        self.log_ent_coef: th.Tensor | None = None
        self.ent_coef_optimizer: th.optim.Optimizer | None = None
        if not self.learn_ent_coef:
            return
        max_entropy = math.log(self.policy.n_particles)
        if self.target_entropy == "auto":
            self.target_entropy_value = TARGET_ENTROPY_FRACTION * max_entropy
        else:
            self.target_entropy_value = float(self.target_entropy)
            if not 0.0 <= self.target_entropy_value <= max_entropy:
                raise ValueError(
                    f"target_entropy must lie in [0, log(n_particles)] = [0, {max_entropy:.3f}], got {self.target_entropy!r}"
                )
        self.log_ent_coef = th.full((1,), math.log(self.initial_ent_coef), device=self.device).requires_grad_(True)
        self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.lr_schedule(1))
        self._ent_coef_bound_warned = False
        # The acting policy's entropy, on the online critic, evaluated as fast as the target.
        self._entropy_evaluator = ParticleQEvaluator(self.critic, self.target_precision_ or "float32")

    @th.no_grad()
    def policy_entropy(self, observations: PyTorchObs) -> th.Tensor:
        """
        :param observations: a batch of observations, as the replay buffer gives them
        :return: the mean entropy of the acting policy, ``softmax_i(Q(s, a_i) / alpha)`` with the online critic and a
            draw of the particles, over a batch of observations: what ``ent_coef="auto"`` drives to ``target_entropy``
        """
        self._entropy_evaluator.sync()
        features = self.critic.extract_features(observations, self.critic.features_extractor)
        actions, _ = self.particles.sample()
        q_values = self._entropy_evaluator(features, actions).mean(dim=0)
        return softmax_entropy(q_values, self.policy.ent_coef_tensor).mean()

    def _ent_coef_step(self, entropy: th.Tensor, at_bound: list[th.Tensor]) -> th.Tensor:
        """One step of SAC's temperature loss ``log alpha * (H - target_entropy)`` at the policy's mean entropy H, which
        appends to ``at_bound`` whether the bounds stopped alpha. :return: the loss"""
        assert self.log_ent_coef is not None and self.ent_coef_optimizer is not None, "only ent_coef='auto' learns alpha"
        # The loss is linear in log alpha: its gradient, H - target, is set without autograd.
        gap = entropy - self.target_entropy_value
        loss = (self.log_ent_coef.detach() * gap).sum()
        self.log_ent_coef.grad = gap.reshape(self.log_ent_coef.shape)
        self.ent_coef_optimizer.step()
        at_bound.append(self._apply_log_ent_coef())
        return loss

    @th.no_grad()
    def _apply_log_ent_coef(self) -> th.Tensor:
        """Clamp log alpha into ``ENT_COEF_BOUNDS``, copy it and alpha into the policy. :return: whether it moved"""
        assert self.log_ent_coef is not None, "only ent_coef='auto' learns log alpha"
        low, high = ENT_COEF_BOUNDS
        clamped = self.log_ent_coef.clamp(math.log(low), math.log(high))
        moved = clamped.ne(self.log_ent_coef).any()
        self.log_ent_coef.copy_(clamped)
        self.policy.log_ent_coef_tensor.copy_(clamped.squeeze(0))
        self.policy.ent_coef_tensor.copy_(clamped.exp().squeeze(0))
        return moved

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """Until ``warmup_steps``, act by a uniformly picked particle's Gaussian; from there on by the softmax policy."""
        warmup_steps = learning_starts if self.warmup_steps is None else self.warmup_steps
        if self.num_timesteps >= warmup_steps:
            return super()._sample_action(0, action_noise, n_envs)
        # The particles are flat: the env gets actions of its own Box shape.
        action_shape = cast(tuple[int, ...], self.action_space.shape)
        scaled_action = self.particles.sample_random_particle(n_envs).cpu().numpy().reshape(n_envs, *action_shape)
        if action_noise is not None:
            scaled_action = np.clip(scaled_action + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled_action), scaled_action

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.critic.optimizer] + ([self.ent_coef_optimizer] if self.ent_coef_optimizer else []))
        update_learning_rate(self.particles.optimizer, self.particle_lr_schedule(self._current_progress_remaining))
        if self.log_ent_coef is not None:
            # log alpha may have been set from outside (a user, a callback): bring it inside its bounds first.
            self._apply_log_ent_coef()

        # Statistics stay on the device until the end of the call, so the loop never waits on it.
        stats: dict[str, list[th.Tensor]] = defaultdict(list)
        assert self.replay_buffer is not None, "learn() builds the replay buffer before it trains"
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            # For n-step replay, the discount is gamma**n (or less after an early termination).
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma

            if self.ent_coef_optimizer is not None:
                entropy = self.policy_entropy(spread_states(replay_data.observations, ENTROPY_STATES))
                stats["policy_entropy"].append(entropy)
                stats["ent_coef_loss"].append(self._ent_coef_step(entropy, stats["ent_coef_at_bound"]))

            with th.no_grad():
                target_q_values, next_q_values = self.soft_target(
                    replay_data.rewards, replay_data.dones, replay_data.next_observations, discounts
                )
                stats["target_softmax_entropy"].append(softmax_entropy(next_q_values, self.policy.ent_coef_tensor).mean())

            current_q_values = self.critic(replay_data.observations, replay_data.actions)
            critic_loss = sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
            assert isinstance(critic_loss, th.Tensor)
            stats["critic_loss"].append(critic_loss.detach())
            stats["q_mean"].append(current_q_values[0].detach().mean())

            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            self._n_updates += 1
            if self._n_updates % self.target_update_interval == 0:
                polyak_update(self._critic_params, self._critic_target_params, self.tau)
                # Running statistics are copied, not averaged.
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
                self.target_evaluator.sync()
            if self._n_updates % self.particle_update_interval == 0:
                self._update_particles(replay_data.observations)

        self._record(stats)

    def soft_target(
        self,
        rewards: th.Tensor,
        dones: th.Tensor,
        next_observations: PyTorchObs,
        discounts: float | th.Tensor,
        noise: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        The soft Bellman target ``y = r + gamma (1 - done) alpha logsumexp_i(Q_target(s', a_i) / alpha)`` for one draw
        of the target particles (eps ``noise``, shape ``(N, D)``, or drawn), shared by the batch; with several critics,
        Q_target is their minimum. ``rewards`` and ``dones`` (terminations) are ``(B, 1)``, ``discounts`` gamma or the
        n-step returns' own.

        :return: the targets ``(B, 1)`` and the Q-values ``(B, N)`` they were made from
        """
        features = self.critic_target.extract_features(next_observations, self.critic_target.features_extractor)
        actions, _ = self.particles.sample(target=True, noise=noise)
        next_q_values = self.target_evaluator(features, actions).amin(dim=0)
        next_values = soft_value(next_q_values, self.policy.ent_coef_tensor).unsqueeze(-1)
        return rewards + (1 - dones) * discounts * next_values, next_q_values

    def particle_objective(self, observations: PyTorchObs, noise: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        """
        What the particle step ascends. ``"weighted"``: ``sum_s sum_i stopgrad(pi(a_i|s)) Q(s, a_i)`` with
        ``a_i = clip(mu_i + sigma_i eps_i)`` (eps: ``noise``, or drawn), whose gradients are eq. 7 (means) and eq. 8
        (stds), summed over the batch as in the authors' code. ``"naive"``: ``sum_s sum_i Q(s, a_i)``.

        :return: the objective, and the mean entropy of the policy weights it used (a free diagnostic)
        """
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
        """One particle step (section IV-B): ascent on ``particle_objective``, the std clip, the projection of the means,
        the resampling and the target particle update; fixed particles only take the diagnostics."""
        moving = self.particle_update != "none"
        diagnostics: dict[str, th.Tensor] = {}
        if moving:
            self.particles.optimizer.zero_grad()
            objective, diagnostics["policy_entropy"] = self.particle_objective(observations)
            # Only the particles need gradients: the critic's weight gradients would be wasted work.
            (-objective).backward(inputs=list(self.particles.parameters()))
            self.particles.optimizer.step()
            self.particles.constrain_()
        diagnostics.update(self.particles.diagnostics(self.d_min_))
        diagnostics["n_resampled"] = self.particles.resample_(self.resampling, self.d_min_)
        self._particle_diagnostics = diagnostics | self._refine_gain(observations)
        if moving:
            self.particles.update_targets_(self.tau)

    def _refine_gain(self, observations: PyTorchObs) -> dict[str, th.Tensor]:
        """:return: what acting's refinement adds to the mean Q of the best particle, on ``ENTROPY_STATES`` of the batch's
        states (``refine_gain``; nothing without refinement)"""
        if self.policy.refine_steps == 0:
            return {}
        with th.no_grad():
            states = spread_states(observations, ENTROPY_STATES)
            features = self.critic.extract_features(states, self.critic.features_extractor)
            means = self.particles.means.detach()
            q_best, index = self.critic.q_particles(features, means).mean(dim=0).max(dim=1)
        q_and_gradient = self.critic.mean_q_and_gradient(features)
        refined = refine_actions(q_and_gradient, means[index], self.policy.refine_steps, self.policy.refine_step_size)
        return {"refine_gain": (q_and_gradient(refined)[0] - q_best).mean()}

    def _record(self, stats: dict[str, list[th.Tensor]]) -> None:
        """Log a ``train`` call under ``train/``: the means of its statistics, and the last particle step's diagnostics
        (the paper's Fig. 1 among them; their ``policy_entropy`` only with a fixed alpha, which takes no alpha step)."""
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", self.policy.ent_coef_tensor.item())
        logged = {**self._particle_diagnostics, **{name: th.stack(values).float().mean() for name, values in stats.items()}}
        # One read of the device for all of them.
        values = th.stack([value.float() for value in logged.values()]).tolist() if logged else []
        for name, value in zip(logged, values, strict=True):
            self.logger.record(f"train/{name}", value)
        if self.logger.name_to_value.get("train/ent_coef_at_bound", 0) > 0 and not self._ent_coef_bound_warned:
            self._ent_coef_bound_warned = True
            warnings.warn(
                f"ent_coef='auto': alpha reached the end of its range {ENT_COEF_BOUNDS} and stays there. The policy's "
                f"entropy ({self.logger.name_to_value['train/policy_entropy']:.3f} nats) cannot reach target_entropy "
                f"({self.target_entropy_value:.3f}): this happens when several particles give the same action (d_min=0, "
                "resampling='none', or means stacked on a bound of a 1-D action space). train/ent_coef_at_bound shows "
                "how often",
                RuntimeWarning,
            )

    def set_parameters(
        self,
        load_path_or_dict: str | pathlib.Path | io.BufferedIOBase | dict[str, Any],
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        """SB3's ``set_parameters`` (also ``SAP.load``'s). A learned alpha goes on from the one that came in, a fixed one
        stays; alpha's optimizer state is taken where both sides have one, so a fixed-alpha model loads as "auto"."""
        if isinstance(load_path_or_dict, dict):
            params = dict(load_path_or_dict)
        else:
            _, params, _ = load_from_zip_file(load_path_or_dict, device=device, load_data=False)
        if self.ent_coef_optimizer is None:
            params.pop("ent_coef_optimizer", None)
        elif "ent_coef_optimizer" not in params:
            params["ent_coef_optimizer"] = self.ent_coef_optimizer.state_dict()
        super().set_parameters(params, exact_match=exact_match, device=device)

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """SB3's ``save``, with the policy's settings as they are now (``model.policy.refine_steps = 0`` included)."""
        self.policy_kwargs = {**self.policy_kwargs, **{name: getattr(self.policy, name) for name in POLICY_SETTINGS}}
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
        # What _setup_model derives again on load; log alpha travels in the policy's buffers.
        derived = ["critic", "critic_target", "particles", "batch_norm_stats", "batch_norm_stats_target", "d_min_"]
        derived += ["_critic_params", "_critic_target_params", "_particle_diagnostics", "target_evaluator"]
        derived += ["_entropy_evaluator", "initial_ent_coef", "learn_ent_coef", "log_ent_coef", "_ent_coef_bound_warned"]
        return [*super()._excluded_save_params(), *derived]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "critic.optimizer", "particles.optimizer"]
        if self.ent_coef_optimizer is not None:
            state_dicts.append("ent_coef_optimizer")
        return state_dicts, []
