"""The SAP policy: a softmax over the Q-values of a learnable set of action particles."""

import inspect
import math
from typing import Any, Generic, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_sap.sap.cpu_acting import CriticArrays, NumpyMeanQ, refine_action, refine_actions_numpy
from sb3_sap.sap.critic import ParticleCritic
from sb3_sap.sap.particle_q import ParticleQEvaluator
from sb3_sap.sap.particles import ActionParticles
from sb3_sap.sap.refinement import refine_actions

# Up to this many particles, one state acts in numpy (ActionParticlePolicy._act_in_numpy), one forward pass per
# particle; with more, torch's one product over all of them costs less.
MAX_NUMPY_PARTICLES = 16


def soft_value(q_values: th.Tensor, ent_coef: float | th.Tensor) -> th.Tensor:
    """
    ``V = alpha * logsumexp_i(Q_i / alpha)`` over the last dimension. ``torch.logsumexp`` subtracts
    the maximum first, so neither a tiny alpha nor a large ``|Q|`` overflows.

    :param q_values: Q-values, particles on the last dimension
    :param ent_coef: the entropy coefficient alpha
    :return: the soft state value
    """
    return ent_coef * th.logsumexp(q_values / ent_coef, dim=-1)


def softmax_entropy(q_values: th.Tensor, ent_coef: float | th.Tensor) -> th.Tensor:
    """:return: the entropy of ``softmax(Q / alpha)`` over the last dimension"""
    log_probs = th.log_softmax(q_values / ent_coef, dim=-1)
    return -(log_probs.exp() * log_probs).sum(dim=-1)


def critic_net_arch(net_arch: list[int] | dict[str, list[int]]) -> list[int]:
    """
    :param net_arch: the Q network's hidden layer sizes, as a list or in SAC's form ``dict(qf=[...])``
    :return: them as a list
    """
    if isinstance(net_arch, dict):
        if set(net_arch) != {"qf"}:
            raise ValueError(
                f"net_arch={net_arch!r}: SAP has no actor network, so only the Q network's layers can be given, as a "
                "list or as dict(qf=[...])"
            )
        net_arch = net_arch["qf"]
    if not all(isinstance(size, (int, np.integer)) and not isinstance(size, bool) and size > 0 for size in net_arch):
        raise ValueError(f"net_arch must list the Q network's hidden layer sizes as positive integers, got {net_arch!r}")
    return [int(size) for size in net_arch]


class ActionParticlePolicy(BasePolicy):
    """
    Policy of SAP (eq. 5): ``pi(a_i | s) = softmax_i(Q(s, a_i) / alpha)`` over N Gaussian action
    particles ``a_i = mu_i + sigma_i * eps_i``. The particle set takes the place of SAC's actor.

    :param observation_space: observation space
    :param action_space: action space (a bounded Box)
    :param lr_schedule: learning rate schedule of the critic
    :param net_arch: hidden layers of the Q network. Default ``[256, 256]``, SAC's; the paper's text and Table I
        describe ``[400, 300, 300]`` (the authors' code uses a 300/400 network with the action entering at the
        second layer). SAC's form ``dict(qf=[...])`` is taken too; SAP has no actor, so a ``"pi"`` entry is refused
    :param activation_fn: activation function
    :param features_extractor_class: features extractor to use
    :param features_extractor_kwargs: keyword arguments of the features extractor
    :param normalize_images: whether to divide images by 255
    :param optimizer_class: optimizer of the critic and of the particles
    :param optimizer_kwargs: extra keyword arguments of the optimizer; for Adam and AdamW, None means
        ``{"fused": True}``
    :param n_critics: number of Q networks; acting uses their mean
    :param n_particles: number of particles N (the paper's N_A)
    :param sigma_max: upper bound of each particle std, in the scaled action space
    :param ent_coef: the entropy coefficient alpha of the softmax
    :param particle_learning_rate: (initial) learning rate of the particle means and stds
    :param refine_steps: steps of gradient ascent on Q from the chosen particle's mean when acting
        (``refinement.refine_actions``; 0: none, the paper's policy and the authors')
    :param refine_step_size: length of the first refinement step, in the scaled action space
    :param particle_init_range: the means start, and are re-drawn, uniform in ``[-r, r]^D`` of the scaled action
        space (1: the whole box, the paper's and the authors')
    """

    critic: ParticleCritic
    critic_target: ParticleCritic
    particles: ActionParticles
    ent_coef_tensor: th.Tensor
    log_ent_coef_tensor: th.Tensor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        n_particles: int = 8,
        sigma_max: float = 0.058,
        ent_coef: float = 1.0,
        particle_learning_rate: float = 1.9e-3,
        refine_steps: int = 5,
        refine_step_size: float = 0.1,
        particle_init_range: float = 0.5,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
            # The particles live in [-1, 1]^D, so predict() must rescale to the env's bounds.
            squash_output=True,
        )
        self.net_arch = [256, 256] if net_arch is None else critic_net_arch(net_arch)
        self.activation_fn = activation_fn
        self.n_critics = n_critics
        self.n_particles = n_particles
        self.sigma_max = sigma_max
        self.ent_coef = ent_coef
        self.particle_learning_rate = particle_learning_rate
        self.refine_steps = refine_steps
        self.refine_step_size = refine_step_size
        self.particle_init_range = particle_init_range
        if optimizer_kwargs is None and optimizer_class in (th.optim.Adam, th.optim.AdamW):
            # PyTorch's single-kernel Adam: the same update, in a fraction of the per-step overhead.
            self.optimizer_kwargs = {"fused": True}
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.critic = self.make_critic()
        self.critic.optimizer = self.optimizer_class(
            self.critic.parameters(),
            lr=lr_schedule(1),
            # As in SB3's own policies: Optimizer's signature does not say that subclasses take lr and options.
            **self.optimizer_kwargs,  # type: ignore[call-arg]
        )
        self.critic_target = self.make_critic()
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.set_training_mode(False)

        self.particles = ActionParticles(
            self.n_particles, get_action_dim(self.action_space), self.sigma_max, self.particle_init_range
        )
        self.particles.optimizer = self.optimizer_class(
            self.particles.parameters(),
            lr=self.particle_learning_rate,
            # As in SB3's own policies: Optimizer's signature does not say that subclasses take lr and options.
            **self.optimizer_kwargs,  # type: ignore[call-arg]
        )
        # Buffers, so that alpha travels with the weights (save, load, get_parameters). A learned alpha is the exp of
        # its log, which is learned: the log travels too, as exp and log do not undo each other to the bit.
        self.register_buffer("ent_coef_tensor", th.tensor(float(self.ent_coef)))
        self.register_buffer("log_ent_coef_tensor", th.tensor(math.log(float(self.ent_coef))))
        # Acting needs no gradients: the exact values, without a fresh allocation for each large activation.
        self.q_evaluator = ParticleQEvaluator(self.critic)
        # One state acts on a CPU on numpy views of the critic's weights (cpu_acting).
        self.critic_arrays = CriticArrays(self.critic)
        # A list while SAP collects its rollouts with ent_coef_entropy="visited": each stochastic action appends
        # the entropies of the softmaxes it was drawn from, one per state. Not saved: train() empties it.
        self.visited_entropies: list[th.Tensor] | None = None

    def make_critic(self) -> ParticleCritic:
        features_extractor = self.make_features_extractor()
        return ParticleCritic(
            self.observation_space,
            cast(spaces.Box, self.action_space),  # SAP.__init__ checks that it is a bounded Box
            net_arch=self.net_arch,
            features_extractor=features_extractor,
            features_dim=features_extractor.features_dim,
            activation_fn=self.activation_fn,
            normalize_images=self.normalize_images,
            n_critics=self.n_critics,
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                **{name: getattr(self, name) for name in POLICY_SETTINGS},
                ent_coef=self.ent_coef,
                lr_schedule=self._dummy_schedule,
                particle_learning_rate=self.particle_learning_rate,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
            )
        )
        return data

    def particle_q_values(self, features: th.Tensor, particles: th.Tensor) -> th.Tensor:
        """
        The Q-values the policy acts on: the mean over the critics (the only one when ``n_critics=1``),
        differentiable with respect to the particles (the particle step's objective).

        :param features: extracted features, shape ``(B, F)``
        :param particles: actions shared by all states, shape ``(N, D)``
        :return: Q-values of shape ``(B, N)``
        """
        return self.critic.q_particles(features, particles).mean(dim=0)

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict``, which first refuses an observation that holds a NaN or an infinity."""
        for key, value in observation.items() if isinstance(observation, dict) else [(None, observation)]:
            array = np.asarray(value)
            if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
                what = "observation" if key is None else f"observation[{key!r}]"
                raise ValueError(
                    f"predict() got a non-finite {what}: {array.tolist()}. SAP's policy compares Q-values at its "
                    "particles, which a NaN or an infinity makes meaningless"
                )
        return super().predict(observation, state, episode_start, deterministic)

    def unscale_action(self, scaled_action: np.ndarray) -> np.ndarray:
        """
        Rescale an action from ``[-1, 1]`` to the action space's ``[low, high]``, in its dtype. A mean on the box's
        surface (where the projection puts it) maps to the bound itself: ``low + (a + 1) / 2 * (high - low)``
        alone can round one step past it.

        :param scaled_action: the action in ``[-1, 1]``
        :return: the action in the environment's bounds
        """
        action_space = cast(spaces.Box, self.action_space)
        low, high = action_space.low, action_space.high
        return np.clip(low + 0.5 * (scaled_action + 1.0) * (high - low), low, high).astype(action_space.dtype, copy=False)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """
        Deterministic: ``argmax_i Q(s, mu_i)``, as the authors test. Stochastic: sample the particles,
        then an index from ``softmax_i(Q(s, a_i) / alpha)``, as the authors act in training; each state of the
        batch has its own draw of the particles, so that several envs act independently. With
        ``refine_steps``, the chosen particle's mean is then refined for the state, and a stochastic action
        keeps its particle's noise around the refined mean.
        """
        # Acting needs no gradient: inference mode also skips autograd's bookkeeping (version counters, view
        # tracking), which costs more than the small products of acting. Refining on a critic that is not ReLU
        # differentiates it by autograd, which inference mode forbids.
        inference = self.refine_steps == 0 or self.critic.relu_heads
        if not inference and th.is_inference_mode_enabled():
            # Autograd is needed, also under a caller's inference mode: out of it, on ordinary copies of its tensors.
            with th.inference_mode(False), th.no_grad():
                if isinstance(observation, dict):
                    return self._act({key: value.clone() for key, value in observation.items()}, deterministic)
                return self._act(observation.clone(), deterministic)
        with th.inference_mode() if inference else th.no_grad():
            actions = self._act(observation, deterministic)
        # A copy made outside inference mode is an ordinary tensor, which a caller may use with autograd.
        return actions.clone() if inference else actions

    def _act(self, observation: PyTorchObs, deterministic: bool) -> th.Tensor:
        features = self.critic.extract_features(observation, self.critic.features_extractor)
        if self.refine_steps > 0 and self.n_particles <= MAX_NUMPY_PARTICLES and self.critic_arrays.applies(features):
            # One state on a CPU (one environment): applies() has just refreshed the views.
            return self._act_in_numpy(NumpyMeanQ(self.critic_arrays, features), deterministic)
        if deterministic:
            index = self.q_evaluator(features, self.particles.means).mean(dim=0).argmax(dim=1)
            actions = self.particles.means[index]
        else:
            particle_sets, _ = self.particles.sample(n_sets=features.shape[0])
            probs = th.softmax(self.q_evaluator(features, particle_sets).mean(dim=0) / self.ent_coef_tensor, dim=-1)
            index = th.multinomial(probs, 1).squeeze(-1)
            if self.visited_entropies is not None:
                # entr(p) = -p log p, and 0 where p is 0.
                self.visited_entropies.append(th.special.entr(probs).sum(dim=-1))
            actions = particle_sets[th.arange(features.shape[0], device=index.device), index]
        if self.refine_steps == 0:
            return actions
        means = self.particles.means[index]
        if self.critic_arrays.applies(means):
            # One state of more particles than MAX_NUMPY_PARTICLES: the hill-climb in numpy.
            refined = refine_actions_numpy(self.critic_arrays, features, means, self.refine_steps, self.refine_step_size)
        else:
            q_and_gradient = self.critic.mean_q_and_gradient(features)
            refined = refine_actions(q_and_gradient, means, self.refine_steps, self.refine_step_size)
        return (refined + actions - means).clamp(-1.0, 1.0)

    def _act_in_numpy(self, mean_q: NumpyMeanQ, deterministic: bool) -> th.Tensor:
        """
        ``_act`` for one state, in numpy (``cpu_acting``): the particles' Q-values, the choice and the
        hill-climb, each of whose small operations costs a fraction of a torch operation's fixed cost. The
        particles are drawn and the index is sampled by torch's generator, as on the batched path.

        :param mean_q: Q of the state, averaged over the critics
        :param deterministic: act by the best mean, or sample the softmax policy
        :return: the action, shape ``(1, D)``
        """
        means = self.particles.means.detach().numpy()
        if deterministic:
            index = int(np.argmax(mean_q.values(means)))
            action = means[index]
        else:
            particles = self.particles.sample(n_sets=1)[0][0].numpy()
            logits = mean_q.values(particles) / np.float32(self.ent_coef_tensor.item())
            probs = np.exp(logits - logits.max())
            probs /= probs.sum()
            index = int(th.multinomial(th.from_numpy(probs), 1))
            if self.visited_entropies is not None:
                # entr(p) = -p log p, and 0 where p is 0.
                log_probs = np.log(probs, out=np.zeros_like(probs), where=probs > 0)
                self.visited_entropies.append(th.tensor([-(probs * log_probs).sum()]))
            action = particles[index]
        mean = means[index]
        refined = refine_action(mean_q, mean, self.refine_steps, self.refine_step_size)
        return th.from_numpy(np.clip(refined + action - mean, -1.0, 1.0)[None])

    def set_training_mode(self, mode: bool) -> None:
        # SB3 calls this on every environment step; walking the module tree each time costs more than acting.
        if mode != self.training or mode != self.critic.training:
            self.critic.set_training_mode(mode)
            self.training = mode


MlpPolicy = ActionParticlePolicy

# The policy's arguments that SAP also takes as its own (where SAC and TQC users, and rl-zoo3 files, may put them
# in policy_kwargs instead), and their defaults: the signature above is their one home.
POLICY_SETTINGS = ("n_particles", "sigma_max", "n_critics", "refine_steps", "refine_step_size", "particle_init_range")
POLICY_SETTING_DEFAULTS: dict[str, Any] = {
    name: inspect.signature(ActionParticlePolicy.__init__).parameters[name].default for name in POLICY_SETTINGS
}
SettingType = TypeVar("SettingType")


class PolicySetting(Generic[SettingType]):
    """
    An attribute of SAP that is a setting of its policy (``POLICY_SETTINGS``): once the policy exists, it is read
    from the policy and written to both, so ``model.refine_steps`` and ``model.policy.refine_steps`` are one value.
    The model's own copy is what it saves; ``SAP.save`` brings it up to date first.
    """

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, model: Any, owner: type | None = None) -> SettingType:
        if model is None:
            return self  # type: ignore[return-value]  # the class attribute itself
        policy = model.__dict__.get("policy")
        return getattr(policy, self.name) if policy is not None else model.__dict__[self.name]

    def __set__(self, model: Any, value: SettingType) -> None:
        model.__dict__[self.name] = value
        policy = model.__dict__.get("policy")
        if policy is not None:
            setattr(policy, self.name, value)


class CnnPolicy(ActionParticlePolicy):
    """ActionParticlePolicy with a NatureCNN features extractor, for image observations."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )


class MultiInputPolicy(ActionParticlePolicy):
    """ActionParticlePolicy with a CombinedExtractor, for Dict observations."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )
