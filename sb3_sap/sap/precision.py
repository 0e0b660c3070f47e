"""A bfloat16 copy of the target critic, for the soft target's B x N evaluation (an opt-in fast path)."""

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_sap.sap.critic import ParticleCritic


def _fused_linear_relu_available(device: th.device) -> bool:
    # oneDNN's linear with a ReLU post-op (the kernel torch.compile itself emits on the CPU).
    return (
        device.type == "cpu"
        and th.backends.mkldnn.is_available()
        and hasattr(th.ops.mkldnn, "_linear_pointwise")
        and th.ops.mkldnn._is_mkldnn_bf16_supported()
    )


class BF16ParticleQ:
    """
    Evaluates ``ParticleCritic.q_particles`` of a critic with its hidden layers in bfloat16, where CPUs
    with AMX (and GPUs) multiply several times faster than in float32. ``torch.autocast`` would cast the
    weights again on every call; this copy is cast once and refreshed in place after each Polyak update.

    The first layer's two small parts are computed in float32, added and rectified in float32, and only
    then cast; the last layer (to one Q-value) runs in float32 too, since a bfloat16 output would round
    Q itself to 8 significant bits. What is left in bfloat16 are the large hidden products.

    With ``compile=True``, ``torch.compile`` fuses the memory-bound steps: the first layer's add, ReLU and
    cast become one pass, and the last layer's cast and product one reduction (still float32 arithmetic).

    :param critic: the critic to mirror (the target critic)
    :param compile: evaluate through ``torch.compile`` (the first call compiles)
    """

    def __init__(self, critic: ParticleCritic, compile: bool = False) -> None:
        self.critic = critic
        self._fused = _fused_linear_relu_available(critic.device)
        if compile:
            # The matrix products stay with oneDNN; inductor fuses the memory-bound passes around them.
            self._first = th.compile(_first_layer_bf16, dynamic=False)
            self._last = th.compile(_last_layer_fp32, dynamic=False)
        else:
            self._first, self._last = self._first_layer_eager, self._last_layer_eager
        self.layers: list[list[tuple[th.Tensor, th.Tensor]]] = []
        self._sources: list[th.Tensor] = []
        self._copies: list[th.Tensor] = []
        for head in critic.heads:
            modules = list(head)
            if not all(isinstance(module, (nn.Linear, nn.ReLU)) for module in modules):
                raise ValueError("target_precision='bfloat16' supports ReLU critics only (activation_fn=nn.ReLU)")
            # head = ReLU, Linear, ReLU, ..., Linear(-> 1): the middle Linears, each followed by a ReLU.
            layers = []
            for module in modules[1:-1]:
                if isinstance(module, nn.Linear):
                    weight, bias = module.weight.detach().to(th.bfloat16), module.bias.detach().to(th.bfloat16)
                    self._sources += [module.weight, module.bias]
                    self._copies += [weight, bias]
                    layers.append((weight, bias))
            self.layers.append(layers)

    @th.no_grad()
    def refresh(self) -> None:
        """Copy the critic's current float32 weights into the bfloat16 copies."""
        if self._copies:
            th._foreach_copy_(self._copies, self._sources)

    def _linear_relu(self, hidden: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
        if self._fused:
            return th.ops.mkldnn._linear_pointwise(hidden, weight, bias, "relu", [], "")
        return F.linear(hidden, weight, bias).relu_()

    def _first_layer_eager(self, state_part: th.Tensor, action_part: th.Tensor) -> th.Tensor:
        """``_first_layer_bf16`` without a compiler: add and ReLU in a float32 workspace, then one cast."""
        first = self.critic.first_layer_sum(state_part, action_part)
        shape = (first.shape[0] * first.shape[1], first.shape[2])
        hidden = self.critic._workspace("first_bf16", shape, first.new_empty((), dtype=th.bfloat16))
        return hidden.copy_(first.relu_().view(shape))

    def _last_layer_eager(self, hidden: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
        """``_last_layer_fp32`` without a compiler: one cast into a float32 workspace, then the product."""
        hidden32 = self.critic._workspace("last_input", hidden.shape, weight).copy_(hidden)
        return th.addmm(bias, hidden32, weight.t())

    @th.no_grad()
    def q_particles(self, features: th.Tensor, particles: th.Tensor) -> th.Tensor:
        """
        :param features: extracted features, shape ``(B, F)``, float32
        :param particles: actions shared by all states, shape ``(N, D)``, float32
        :return: float32 Q-values of shape ``(n_critics, B, N)``
        """
        q_values = features.new_empty(self.critic.n_critics, features.shape[0], particles.shape[0])
        for index, (state_layer, action_layer, layers, head) in enumerate(
            zip(self.critic.state_layers, self.critic.action_layers, self.layers, self.critic.heads, strict=True)
        ):
            hidden = self._first(state_layer(features), action_layer(particles))
            for weight, bias in layers:
                hidden = self._linear_relu(hidden, weight, bias)
            q_values[index] = self._last(hidden, head[-1].weight, head[-1].bias).view(q_values.shape[1:])
        return q_values


def _first_layer_bf16(state_part: th.Tensor, action_part: th.Tensor) -> th.Tensor:
    """ReLU of the broadcast sum, cast to bfloat16: ``(B * N, H)``. Compiled, it is a single pass."""
    return F.relu(state_part.unsqueeze(1) + action_part.unsqueeze(0)).to(th.bfloat16).flatten(0, 1)


def _last_layer_fp32(hidden: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
    """The single-output layer in float32 from a bfloat16 input. Compiled, the cast fuses into the reduction."""
    return (hidden.float() * weight.squeeze(0)).sum(dim=-1) + bias
