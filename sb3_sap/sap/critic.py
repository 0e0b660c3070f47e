"""The Q network of SAP, with a first layer split into a state part and an action part."""

import functools
from typing import cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from torch import nn

from sb3_sap.sap.refinement import QAndGradient, autograd_q_and_gradient


class ParticleCritic(BaseModel):
    """
    One or more Q networks ``Q(s, a) = MLP([phi(s), a])``. The first layer ``W [phi(s); a] + b`` is
    stored as ``W_s phi(s) + b`` plus ``W_a a``, which is the same function. It lets ``q_particles``
    evaluate B states against N shared particles with the state part computed once per state and the
    action part once per particle, instead of pushing B x N concatenated rows through the first layer.
    ``q_particles`` is the reference; ``particle_q.ParticleQEvaluator`` computes it faster without autograd.

    :param observation_space: observation space
    :param action_space: action space
    :param net_arch: hidden layer sizes of each Q network (at least one)
    :param features_extractor: network that extracts features from the observations
    :param features_dim: number of features
    :param activation_fn: activation function
    :param normalize_images: whether to divide images by 255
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
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
        )
        if len(net_arch) < 1:
            raise ValueError("net_arch must have at least one hidden layer for SAP's critic, got []")
        action_dim = get_action_dim(action_space)
        self.n_critics = n_critics
        self.state_layers = nn.ModuleList()
        self.action_layers = nn.ModuleList()
        self.heads = nn.ModuleList()
        for _ in range(n_critics):
            # Initialise as one Linear on the concatenation, so the split keeps SB3's usual init.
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

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """
        :param obs: a batch of observations
        :param actions: one action per observation, shape ``(B, D)``
        :return: one ``(B, 1)`` tensor of Q-values per critic
        """
        return tuple(self.q_actions(self.extract_features(obs, self.features_extractor), actions).unsqueeze(-1))

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        The first Q network alone, as SB3's ``ContinuousCritic.q1_forward``, for code written against SAC's and TD3's
        critics. As there, the features are extracted without gradient.

        :param obs: a batch of observations
        :param actions: one action per observation, shape ``(B, D)``
        :return: Q-values of shape ``(B, 1)``
        """
        with th.no_grad():
            features = self.extract_features(obs, self.features_extractor)
        return self.heads[0](self.state_layers[0](features) + self.action_layers[0](actions))

    def q_actions(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        :param features: extracted features, shape ``(B, F)``
        :param actions: one action per state, shape ``(B, D)``
        :return: Q-values of shape ``(n_critics, B)``
        """
        return th.stack(
            [
                head(state_layer(features) + action_layer(actions)).squeeze(-1)
                for state_layer, action_layer, head in zip(self.state_layers, self.action_layers, self.heads, strict=True)
            ]
        )

    def q_particles(self, features: th.Tensor, particles: th.Tensor) -> th.Tensor:
        """
        Q of every state against every particle, in one batched pass per critic.

        :param features: extracted features, shape ``(B, F)``
        :param particles: actions shared by all states, shape ``(N, D)``, or a set per state, ``(B, N, D)``
        :return: Q-values of shape ``(n_critics, B, N)``
        """
        return th.stack(
            [
                head(state_layer(features).unsqueeze(1) + per_state(action_layer(particles))).squeeze(-1)
                for state_layer, action_layer, head in zip(self.state_layers, self.action_layers, self.heads, strict=True)
            ]
        )

    @functools.cached_property
    def relu_heads(self) -> bool:
        """Whether every head is ReLU, Linear, ReLU, ..., Linear(-> 1), with biases: the network that the bfloat16
        evaluation and the hand-made gradient compute (``activation_fn=nn.ReLU``, SAP's default)."""
        heads = [list(cast(nn.Sequential, head)) for head in self.heads]
        return all(
            all(isinstance(module, nn.ReLU) for module in head[0::2])
            and all(isinstance(module, nn.Linear) and module.bias is not None for module in head[1::2])
            for head in heads
        )

    def mean_q_and_gradient(self, features: th.Tensor) -> QAndGradient:
        """
        Q averaged over the critics, and its gradient in the action, for these states: what
        ``refinement.refine_actions`` climbs. The state part of the first layer is computed here, once. A ReLU
        critic is differentiated by hand (a backward pass through each ReLU's output), with no autograd graph;
        the few rows of acting make autograd's bookkeeping cost more than the products themselves. Another
        activation goes through autograd.

        :param features: extracted features, shape ``(B, F)``
        :return: a function from actions ``(B, D)`` to ``(Q (B,), dQ/da (B, D))``
        """
        if not self.relu_heads:
            return autograd_q_and_gradient(lambda actions: self.q_actions(features, actions).mean(dim=0))
        n_critics = self.n_critics
        linears = [[cast(nn.Linear, module) for module in list(cast(nn.Sequential, head))[1::2]] for head in self.heads]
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
            gradient = relu_backward(last_weight.expand_as(hidden), hidden)
            for (weight, _), activation in zip(reversed(hidden_layers), reversed(activations[:-1]), strict=True):
                gradient = relu_backward(th.bmm(gradient, weight), activation)
            return q_values, th.mm(gradient.transpose(0, 1).reshape(n_states, -1), flat_action_weight)

        return q_and_gradient


def relu_backward(gradient: th.Tensor, output: th.Tensor) -> th.Tensor:
    """:return: the gradient through a ReLU, from the gradient at its output and the output: kept where the unit is on"""
    return th.ops.aten.threshold_backward(gradient, output, 0)


def per_state(action_part: th.Tensor) -> th.Tensor:
    """:return: the action part of the first layer as ``(B or 1, N, H)``, from ``(N, H)`` (shared) or ``(B, N, H)``"""
    return action_part if action_part.dim() == 3 else action_part.unsqueeze(0)
