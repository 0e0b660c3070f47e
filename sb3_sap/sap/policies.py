"""The SAP policy: a softmax over the Q-values of a learnable set of action particles, and its Q network."""

import functools
import inspect
import math
from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_sap.sap.checks import non_finite
from sb3_sap.sap.fast import CriticArrays, NumpyMeanQ, per_state, refine_action
from sb3_sap.sap.particles import ActionParticles
from sb3_sap.sap.refinement import QAndGradient, autograd_q_and_gradient, refine_actions

# Up to this many particles, one state acts in numpy, a forward pass per particle; with more, torch's one product
# over all of them costs less.
MAX_NUMPY_PARTICLES = 16


class ParticleCritic(BaseModel):
    """
    One or more Q networks ``Q(s, a) = MLP([phi(s), a])``, the first layer ``W [phi(s); a] + b`` stored as
    ``W_s phi(s) + b`` plus ``W_a a``: ``q_particles`` computes the state part once per state and the action part once
    per particle, instead of B x N concatenated rows. The arguments not listed are those of SB3's ``ContinuousCritic``.

    :param net_arch: hidden layer sizes of each Q network (at least one)
    :param features_dim: number of features
    :param n_critics: number of Q networks
    """

    features_extractor: BaseFeaturesExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        n_critics: int = 1,
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        if len(net_arch) < 1:
            raise ValueError("net_arch must have at least one hidden layer for SAP's critic, got []")
        action_dim = get_action_dim(action_space)
        self.n_critics = n_critics
        self.state_layers = nn.ModuleList()
        self.action_layers = nn.ModuleList()
        self.heads = nn.ModuleList()
        for _ in range(n_critics):
            # Initialised as one Linear on the concatenation, so the split keeps SB3's usual init.
            joint = nn.Linear(features_dim + action_dim, net_arch[0])
            state_layer = nn.Linear(features_dim, net_arch[0])
            action_layer = nn.Linear(action_dim, net_arch[0], bias=False)
            with th.no_grad():
                state_layer.weight.copy_(joint.weight[:, :features_dim])
                state_layer.bias.copy_(joint.bias)
                action_layer.weight.copy_(joint.weight[:, features_dim:])
            self.state_layers.append(state_layer)
            self.action_layers.append(action_layer)
            self.heads.append(nn.Sequential(activation_fn(), *create_mlp(net_arch[0], 1, net_arch[1:], activation_fn)))
        # Each ReLU rectifies the fresh output of a sum or a Linear, which nothing else holds: in place, a B x N
        # activation is not allocated again (on the CPU a fresh tensor of that size costs about the product that fills it).
        for module in self.heads.modules():
            if isinstance(module, nn.ReLU):
                module.inplace = True

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """:return: one ``(B, 1)`` tensor of Q-values per critic, for one action ``(B, D)`` per observation"""
        return tuple(self.q_actions(self.extract_features(obs, self.features_extractor), actions).unsqueeze(-1))

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """:return: the first Q network's ``(B, 1)`` Q-values, features extracted without gradient, as SB3's
        ``ContinuousCritic.q1_forward``"""
        with th.no_grad():
            features = self.extract_features(obs, self.features_extractor)
        return self.heads[0](self.state_layers[0](features) + self.action_layers[0](actions))

    def q_actions(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """:return: Q-values ``(n_critics, B)`` of features ``(B, F)`` at one action ``(B, D)`` per state"""
        return th.stack(
            [
                head(state_layer(features) + action_layer(actions)).squeeze(-1)
                for state_layer, action_layer, head in zip(self.state_layers, self.action_layers, self.heads, strict=True)
            ]
        )

    def q_particles(self, features: th.Tensor, particles: th.Tensor) -> th.Tensor:
        """:return: Q-values ``(n_critics, B, N)`` of features ``(B, F)`` at particles shared by all states ``(N, D)``, or
        at a set per state ``(B, N, D)``"""
        return th.stack(
            [
                head(state_layer(features).unsqueeze(1) + per_state(action_layer(particles))).squeeze(-1)
                for state_layer, action_layer, head in zip(self.state_layers, self.action_layers, self.heads, strict=True)
            ]
        )

    @functools.cached_property
    def relu_heads(self) -> bool:
        """Whether every head is ReLU, Linear, ReLU, ..., Linear(-> 1), with biases: what the bfloat16 evaluation and
        the hand-made gradients compute (``activation_fn=nn.ReLU``)."""
        heads = [list(cast(nn.Sequential, head)) for head in self.heads]
        return all(
            all(isinstance(module, nn.ReLU) for module in head[0::2])
            and all(isinstance(module, nn.Linear) and module.bias is not None for module in head[1::2])
            for head in heads
        )

    def head_linears(self) -> list[list[nn.Linear]]:
        """:return: each head's Linears, for a ReLU critic (:attr:`relu_heads`): all but the last are followed by a ReLU"""
        return [cast(list[nn.Linear], list(cast(nn.Sequential, head))[1::2]) for head in self.heads]

    def mean_q_and_gradient(self, features: th.Tensor) -> QAndGradient:
        """:return: what ``refine_actions`` climbs: Q averaged over the critics, and its gradient in the action, of the
        states' features ``(B, F)``, by hand for a ReLU critic (autograd's graph costs more than the few rows of acting)"""
        if not self.relu_heads:
            return autograd_q_and_gradient(lambda actions: self.q_actions(features, actions).mean(dim=0))
        n_critics = self.n_critics
        linears = self.head_linears()
        with th.no_grad():
            # The critics side by side, as batched matrices: (C, B, H) activations, (C, out, in) weights.
            state_part = th.stack([state_layer(features) for state_layer in self.state_layers])
            action_weight = th.stack([cast(nn.Linear, layer).weight for layer in self.action_layers])
            hidden_layers = [
                (th.stack([head[i].weight for head in linears]), th.stack([head[i].bias for head in linears]).unsqueeze(1))
                for i in range(len(linears[0]) - 1)
            ]
            # The mean over the critics is folded into the last layer: Q = sum_c (w_c / C) h_c + mean_c b_c.
            last_weight = th.stack([head[-1].weight for head in linears]).div_(n_critics)
            last_bias = th.stack([head[-1].bias for head in linears]).mean()
        action_weight_t, flat_action_weight = action_weight.mT, action_weight.view(-1, action_weight.shape[-1])
        flat_last_weight = last_weight.view(-1)

        @th.no_grad()
        def q_and_gradient(actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
            n_states = actions.shape[0]
            hidden = th.baddbmm(state_part, actions.expand(n_critics, -1, -1), action_weight_t).relu_()
            activations = [hidden]
            for weight, bias in hidden_layers:
                hidden = th.baddbmm(bias, hidden, weight.mT).relu_()
                activations.append(hidden)
            # With the critics' units side by side in each row, one product sums over units and critics at once.
            q_values = th.addmv(last_bias, hidden.transpose(0, 1).reshape(n_states, -1), flat_last_weight)
            # Backward from dQ/dQ = 1: each Linear multiplies by its weight, each ReLU passes the units that are on.
            gradient = th.ops.aten.threshold_backward(last_weight.expand_as(hidden), hidden, 0)
            for (weight, _), activation in zip(reversed(hidden_layers), reversed(activations[:-1]), strict=True):
                gradient = th.ops.aten.threshold_backward(th.bmm(gradient, weight), activation, 0)
            return q_values, th.mm(gradient.transpose(0, 1).reshape(n_states, -1), flat_action_weight)

        return q_and_gradient


def soft_value(q_values: th.Tensor, ent_coef: float | th.Tensor) -> th.Tensor:
    """:return: ``V = alpha * logsumexp_i(Q_i / alpha)`` over the last dimension (``logsumexp`` subtracts the maximum
    first, so neither a tiny alpha nor a large ``|Q|`` overflows)"""
    return ent_coef * th.logsumexp(q_values / ent_coef, dim=-1)


def softmax_entropy(q_values: th.Tensor, ent_coef: float | th.Tensor) -> th.Tensor:
    """:return: the entropy of ``softmax(Q / alpha)`` over the last dimension"""
    log_probs = th.log_softmax(q_values / ent_coef, dim=-1)
    return -(log_probs.exp() * log_probs).sum(dim=-1)


def critic_net_arch(net_arch: list[int] | dict[str, list[int]]) -> list[int]:
    """:return: the Q network's hidden layer sizes, given as a list or in SAC's form ``dict(qf=[...])``, as a list"""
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
    Policy of SAP (eq. 5): ``pi(a_i | s) = softmax_i(Q(s, a_i) / alpha)`` over N Gaussian action particles
    ``a_i = mu_i + sigma_i * eps_i``, which take the place of SAC's actor.

    :param observation_space: observation space
    :param action_space: action space (a bounded Box)
    :param lr_schedule: learning rate schedule of the critic
    :param net_arch: hidden layers of the Q network, as a list or as SAC's ``dict(qf=[...])`` (SAP has no actor);
        None: SAC's ``[256, 256]`` (the paper: ``[400, 300, 300]``)
    :param activation_fn: activation function
    :param features_extractor_class: features extractor to use
    :param features_extractor_kwargs: keyword arguments of the features extractor
    :param normalize_images: whether to divide images by 255
    :param optimizer_class: optimizer of the critic and of the particles
    :param optimizer_kwargs: extra keyword arguments of the optimizer (None: ``{"fused": True}`` for Adam and AdamW)
    :param n_critics: number of Q networks (SAC's 2; the paper: 1). The soft target takes their minimum, acting and
        the particle step their mean
    :param n_particles: number of particles N, the paper's N_A (paper: 128)
    :param sigma_max: upper bound of every particle std, in the scaled action space (authors' code: bound / 10)
    :param ent_coef: the entropy coefficient alpha of the softmax (SAP sets it from its own ``ent_coef``)
    :param particle_learning_rate: initial learning rate of the particles (SAP sets it from its own)
    :param refine_steps: beyond the paper: when acting, this many steps of gradient ascent on Q from the chosen
        particle's mean make the action per-state (``refinement.refine_actions``); 0 is the paper's policy
    :param refine_step_size: length of the first refinement step, in the scaled action space
    :param particle_init_range: beyond the paper: the means start, and are re-drawn, uniform in ``[-r, r]^D`` of the
        scaled action space (the paper's is 1, the whole box); SAP's ``d_min="auto"`` scales with it
    :param deterministic_critic: the critic by which deterministic acting (``predict(..., deterministic=True)``, what
        evaluation uses) picks and refines a particle: ``"critic"``, as the paper tests, or beyond the paper ``"target"``,
        its Polyak average (``tau``), which moves less from one update to the next. Training acts by the critic either way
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
        deterministic_critic: str = "critic",
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
            squash_output=True,  # the particles live in [-1, 1]^D: predict() rescales to the env's bounds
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
        self.deterministic_critic = deterministic_critic
        if optimizer_kwargs is None and optimizer_class in (th.optim.Adam, th.optim.AdamW):
            # PyTorch's single-kernel Adam: the same update, in a fraction of the per-step overhead.
            self.optimizer_kwargs = {"fused": True}
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        # As in SB3's own policies: Optimizer's signature does not say that subclasses take lr and options.
        self.critic = self.make_critic()
        self.critic.optimizer = self.optimizer_class(self.critic.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
        self.critic_target = self.make_critic()
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.set_training_mode(False)

        action_dim, lr = get_action_dim(self.action_space), self.particle_learning_rate
        self.particles = ActionParticles(self.n_particles, action_dim, self.sigma_max, self.particle_init_range)
        self.particles.optimizer = self.optimizer_class(self.particles.parameters(), lr=lr, **self.optimizer_kwargs)  # type: ignore[call-arg]
        # Buffers, so that alpha travels with the weights (save, load, get_parameters). A learned alpha is the exp of
        # its log, which is learned: the log travels too, as exp and log do not undo each other to the bit.
        self.register_buffer("ent_coef_tensor", th.tensor(float(self.ent_coef)))
        self.register_buffer("log_ent_coef_tensor", th.tensor(math.log(float(self.ent_coef))))
        # One state acts on a CPU on numpy views of the weights of the critic it acts by.
        self.critic_arrays = CriticArrays(self.critic)
        self.critic_target_arrays = CriticArrays(self.critic_target)

    def make_critic(self) -> ParticleCritic:
        features_extractor = self.make_features_extractor()
        return ParticleCritic(
            self.observation_space,
            cast(spaces.Box, self.action_space),  # SAP checks that it is a bounded Box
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
        return data

    def particle_q_values(self, features: th.Tensor, particles: th.Tensor) -> th.Tensor:
        """
        :return: the Q-values ``(B, N)`` that the policy acts on, the mean over the critics, of features ``(B, F)`` at
            particles ``(N, D)``, differentiable in the particles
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
        found = non_finite("observation", observation)
        if found is not None:
            raise ValueError(
                f"predict() got a non-finite {found[0]}: {found[1].tolist()}. SAP's policy compares Q-values at its "
                "particles, which a NaN or an infinity makes meaningless"
            )
        return super().predict(observation, state, episode_start, deterministic)

    def unscale_action(self, scaled_action: np.ndarray) -> np.ndarray:
        """Rescale an action from ``[-1, 1]`` to ``[low, high]``, in the space's dtype, clipped: a mean on the box's surface
        maps to the bound itself, which ``low + (a + 1) / 2 * (high - low)`` alone can round past."""
        action_space = cast(spaces.Box, self.action_space)
        low, high = action_space.low, action_space.high
        return np.clip(low + 0.5 * (scaled_action + 1.0) * (high - low), low, high).astype(action_space.dtype, copy=False)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """
        Deterministic: ``argmax_i Q(s, mu_i)``, as the authors test, with the critic that ``deterministic_critic``
        names. Stochastic: an index from ``softmax_i(Q(s, a_i) / alpha)`` over a draw of the particles per state, as
        the authors act in training. With ``refine_steps``, the chosen particle's mean is then refined for the state
        (by the same critic), and a stochastic action keeps its particle's noise around the refined mean.
        """
        # Inference mode also skips autograd's bookkeeping, which costs more than the small products of acting.
        if self.refine_steps == 0 or self.critic.relu_heads:
            with th.inference_mode():
                actions = self._act(observation, deterministic)
            # A copy made outside inference mode is an ordinary tensor, which a caller may use with autograd.
            return actions.clone()
        # Refining a critic that is not ReLU differentiates it by autograd, which inference mode forbids: out of a
        # caller's inference mode, on ordinary copies of its tensors.
        with th.inference_mode(False), th.no_grad():
            if isinstance(observation, dict):
                return self._act({key: value.clone() for key, value in observation.items()}, deterministic)
            return self._act(observation.clone(), deterministic)

    def acting_critic(self, deterministic: bool) -> tuple[ParticleCritic, CriticArrays]:
        """:return: the critic that acting picks and refines a particle by, and the numpy views of its weights"""
        if deterministic and self.deterministic_critic == "target":
            return self.critic_target, self.critic_target_arrays
        return self.critic, self.critic_arrays

    def _act(self, observation: PyTorchObs, deterministic: bool) -> th.Tensor:
        critic, arrays = self.acting_critic(deterministic)
        features = critic.extract_features(observation, critic.features_extractor)
        if self.refine_steps > 0 and self.n_particles <= MAX_NUMPY_PARTICLES and arrays.applies(features):
            return self._act_in_numpy(NumpyMeanQ(arrays, features), deterministic)
        if deterministic:
            index = critic.q_particles(features, self.particles.means).mean(dim=0).argmax(dim=1)
            actions = self.particles.means[index]
        else:
            particle_sets, _ = self.particles.sample(n_sets=features.shape[0])
            probs = th.softmax(critic.q_particles(features, particle_sets).mean(dim=0) / self.ent_coef_tensor, dim=-1)
            index = th.multinomial(probs, 1).squeeze(-1)
            actions = particle_sets[th.arange(features.shape[0], device=index.device), index]
        if self.refine_steps == 0:
            return actions
        means = self.particles.means[index]
        refined = refine_actions(critic.mean_q_and_gradient(features), means, self.refine_steps, self.refine_step_size)
        return (refined + actions - means).clamp(-1.0, 1.0)

    def _act_in_numpy(self, mean_q: NumpyMeanQ, deterministic: bool) -> th.Tensor:
        """``_act`` for one state in numpy, where small operations cost a fraction of torch's; the draws are torch's, as on
        the batched path. :return: the action, shape ``(1, D)``"""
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

# The policy's own settings of the method, given in SAP's policy_kwargs, with their defaults from the signature above.
POLICY_SETTINGS = (
    "n_particles",
    "sigma_max",
    "n_critics",
    "refine_steps",
    "refine_step_size",
    "particle_init_range",
    "deterministic_critic",
)
POLICY_SETTING_DEFAULTS: dict[str, Any] = {
    name: inspect.signature(ActionParticlePolicy.__init__).parameters[name].default for name in POLICY_SETTINGS
}


class CnnPolicy(ActionParticlePolicy):
    """ActionParticlePolicy with a NatureCNN features extractor, for image observations."""

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN, **kwargs: Any) -> None:
        super().__init__(*args, **{**kwargs, "features_extractor_class": features_extractor_class})


class MultiInputPolicy(ActionParticlePolicy):
    """ActionParticlePolicy with a CombinedExtractor, for Dict observations."""

    def __init__(
        self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor, **kwargs: Any
    ) -> None:
        super().__init__(*args, **{**kwargs, "features_extractor_class": features_extractor_class})
