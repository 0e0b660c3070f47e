"""
SAP's fast paths, each tied by a test to the reference it computes:

- :class:`ParticleQEvaluator`: ``ParticleCritic.q_particles`` without autograd, where SAP spends its time (the soft
  target's B x N rows at every gradient step), in bfloat16 on a CPU with AMX or a CUDA device.
- :class:`CriticArrays`, :class:`NumpyMeanQ`, :func:`refine_action`: acting on one state in numpy, where a torch
  operation's fixed cost is most of the time (``refinement.refine_actions`` is the reference).
"""

import math
from typing import TYPE_CHECKING, cast

import numpy as np
import torch as th
from numpy.typing import NDArray
from torch import nn
from torch.nn import functional as F

from sb3_sap.sap.refinement import GRADIENT_EPSILON

if TYPE_CHECKING:
    from sb3_sap.sap.policies import ParticleCritic

TARGET_PRECISIONS = ("auto", "float32", "bfloat16")
# The bfloat16 path walks the B x N rows in blocks of about this many bytes of float32 activations, so that the
# memory-bound passes (add, ReLU, cast) stay in a core's L2 cache.
BLOCK_BYTES = 1 << 20
# numpy's BLAS multiplies one row by a weight matrix of up to this many entries in the calling thread; beyond, or from
# two rows on, OpenBLAS may start threads of its own, which torch's thread setting does not bound.
MAX_WEIGHT_SIZE = 1 << 18

Array = NDArray[np.float32]


def per_state(action_part: th.Tensor) -> th.Tensor:
    """:return: the action part of the first layer as ``(B or 1, N, H)``, from ``(N, H)`` (shared) or ``(B, N, H)``"""
    return action_part if action_part.dim() == 3 else action_part.unsqueeze(0)


def fused_linear_relu_available(device: th.device) -> bool:
    """:return: whether oneDNN's linear with a ReLU post-op (what torch.compile emits on the CPU) runs here"""
    return (
        device.type == "cpu"
        and th.backends.mkldnn.is_available()
        and hasattr(th.ops.mkldnn, "_linear_pointwise")
        and th.ops.mkldnn._is_mkldnn_bf16_supported()
    )


def fast_bfloat16(device: th.device) -> tuple[bool, str]:
    """
    :return: whether ``device`` multiplies bfloat16 matrices much faster than float32 ones (a CPU with AMX tiles, a
        CUDA device with bfloat16; AVX-512 BF16 alone is not enough), and the reason in words
    """
    if device.type == "cuda":
        name = th.cuda.get_device_name(device)
        return (True, f"{name} supports bfloat16") if th.cuda.is_bf16_supported() else (False, f"{name} has no bfloat16")
    if device.type == "cpu":
        amx = getattr(th.cpu, "_is_amx_tile_supported", lambda: False)()
        return (True, "CPU with AMX") if amx and fused_linear_relu_available(device) else (False, "CPU without AMX")
    return False, f"no bfloat16 rule for device type {device.type!r}"


def resolve_precision(precision: str, device: th.device, relu_critic: bool = True) -> tuple[str, str]:
    """
    :return: the precision that ``target_precision`` runs in, and why: ``"auto"`` is ``"bfloat16"`` where
        :func:`fast_bfloat16` says it pays off and the critic is ReLU (``relu_critic``), ``"float32"`` elsewhere
    """
    if precision != "auto":
        return precision, "set explicitly"
    if not relu_critic:
        return "float32", "the bfloat16 path computes ReLU critics only"
    fast, reason = fast_bfloat16(device)
    return ("bfloat16" if fast else "float32"), reason


class ParticleQEvaluator:
    """
    ``critic.q_particles(features, particles)`` without autograd, the float32 ``(n_critics, B, N)`` Q-values in a new
    tensor.

    - ``"float32"``: the reference itself.
    - ``"bfloat16"``: the hidden products on a bfloat16 copy of the weights, refreshed by :meth:`sync` (Q within about
      0.1%). The first layer is added and rectified in float32 before the cast, and the last layer runs in float32:
      a bfloat16 output would round Q itself to 8 significant bits.

    :param precision: ``"float32"`` or ``"bfloat16"`` (see :func:`resolve_precision`)
    """

    def __init__(self, critic: "ParticleCritic", precision: str = "float32") -> None:
        if precision not in ("float32", "bfloat16"):
            raise ValueError(f"precision must be 'float32' or 'bfloat16', got {precision!r}")
        if precision == "bfloat16" and not critic.relu_heads:
            raise ValueError("target_precision='bfloat16' supports ReLU critics only (activation_fn=nn.ReLU)")
        self.critic = critic
        self.precision = precision
        self._workspaces: dict[str, th.Tensor] = {}
        self._fused = precision == "bfloat16" and fused_linear_relu_available(critic.device)
        linears = critic.head_linears() if precision == "bfloat16" else []
        self._last_layers = [head[-1] for head in linears]
        # Per head, the bfloat16 (weight, bias) of each middle Linear, copies of the float32 ``_sources``.
        self._hidden_bf16 = [
            [(linear.weight.detach().to(th.bfloat16), linear.bias.detach().to(th.bfloat16)) for linear in head[:-1]]
            for head in linears
        ]
        self._sources = [parameter for head in linears for linear in head[:-1] for parameter in (linear.weight, linear.bias)]
        self._copies = [copy for layers in self._hidden_bf16 for layer in layers for copy in layer]

    @th.no_grad()
    def sync(self) -> None:
        """Copy the critic's current float32 weights into the bfloat16 copy (nothing to do in float32)."""
        if self._copies:
            th._foreach_copy_(self._copies, self._sources)

    @th.no_grad()
    def __call__(self, features: th.Tensor, particles: th.Tensor) -> th.Tensor:
        if self.precision == "float32":
            return self.critic.q_particles(features, particles)
        q_values = features.new_empty(self.critic.n_critics, features.shape[0], particles.shape[-2])
        for index, (state_layer, action_layer, layers, last) in enumerate(
            zip(self.critic.state_layers, self.critic.action_layers, self._hidden_bf16, self._last_layers, strict=True)
        ):
            hidden = self._first_layer(state_layer(features), action_layer(particles))
            for weight, bias in layers:
                if self._fused:
                    hidden = th.ops.mkldnn._linear_pointwise(hidden, weight, bias, "relu", [], "")
                else:
                    hidden = F.linear(hidden, weight, bias).relu_()
            q_values[index] = self._last_layer(hidden, last.weight, last.bias).view(q_values.shape[1:])
        return q_values

    def __getstate__(self) -> dict:
        # Workspaces are scratch memory, not state.
        return {**self.__dict__, "_workspaces": {}}

    def _workspace(self, name: str, shape: tuple[int, ...], dtype: th.dtype, device: th.device) -> th.Tensor:
        buffer = self._workspaces.get(name)
        # A buffer made in inference mode cannot be written outside it: a change of mode makes a new one.
        if (
            buffer is None
            or buffer.is_inference() != th.is_inference_mode_enabled()
            or (buffer.shape, buffer.dtype, buffer.device) != (shape, dtype, device)
        ):
            buffer = self._workspaces[name] = th.empty(shape, dtype=dtype, device=device)
        return buffer

    def _first_layer(self, state_part: th.Tensor, action_part: th.Tensor) -> th.Tensor:
        """ReLU of the broadcast sum in float32, in blocks of whole states, each cast to bfloat16 as it is made."""
        action_part = per_state(action_part)
        n_states, n_particles, width = state_part.shape[0], action_part.shape[1], state_part.shape[1]
        output = self._workspace("first_bf16", (n_states, n_particles, width), th.bfloat16, state_part.device)
        step = max(1, BLOCK_BYTES // (4 * n_particles * width))
        block = self._workspace("first_block", (step, n_particles, width), state_part.dtype, state_part.device)
        for start in range(0, n_states, step):
            stop = min(start + step, n_states)
            actions = action_part if action_part.shape[0] == 1 else action_part[start:stop]
            summed = th.add(state_part[start:stop].unsqueeze(1), actions, out=block[: stop - start])
            output[start:stop].copy_(summed.relu_())
        return output.view(n_states * n_particles, width)

    def _last_layer(self, hidden: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
        """The single-output layer in float32, on blocks of the bfloat16 rows cast into a small buffer."""
        n_rows, width = hidden.shape
        output = hidden.new_empty((n_rows, 1), dtype=weight.dtype)
        step = max(1, BLOCK_BYTES // (4 * width))
        block = self._workspace("last_block", (step, width), weight.dtype, hidden.device)
        for start in range(0, n_rows, step):
            stop = min(start + step, n_rows)
            rows = block[: stop - start].copy_(hidden[start:stop])
            th.addmm(bias, rows, weight.t(), out=output[start:stop])
        return output


def array(tensor: th.Tensor) -> Array:
    """:return: a numpy view of a CPU tensor's memory"""
    return tensor.detach().numpy()


class CriticArrays:
    """
    Numpy views of a ReLU critic's weights, which show the optimizer's in-place steps. They are made again when a
    parameter's storage changes (a move, a dtype, or ``load_state_dict(..., assign=True)``, which replaces them).
    """

    def __init__(self, critic: "ParticleCritic") -> None:
        self.critic = critic
        # Where each parameter lives, found at the first refresh: a module's parameter may be replaced by another.
        self._slots: list[tuple[nn.Module, str]] | None = None
        self._storage: list[int] = []
        self._in_numpy = False

    def __getstate__(self) -> dict:
        # Views are not state: a copy makes its own at its first use.
        return {"critic": self.critic}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["critic"])  # type: ignore[misc]  # the state is the critic alone

    def applies(self, rows: th.Tensor) -> bool:
        """:return: whether the numpy path takes these rows (the state's features, or the action to refine): one row,
        a ReLU critic, float32 on a CPU, and weight matrices that numpy multiplies in the calling thread"""
        return (
            rows.shape[0] == 1
            and rows.device.type == "cpu"
            and rows.dtype == th.float32
            and self.critic.relu_heads
            and self._refresh()
        )

    def _refresh(self) -> bool:
        """Make the views again where a parameter's storage changed. :return: whether numpy takes the weights"""
        if self._slots is None:
            self._slots = [
                (module, name)
                for module in self.critic.modules()
                for name, value in module._parameters.items()
                if value is not None
            ]
        parameters = [cast(th.Tensor, module._parameters[name]) for module, name in self._slots]
        storage = [parameter.data_ptr() for parameter in parameters]
        if storage == self._storage:
            return self._in_numpy
        self._storage = storage
        self._in_numpy = all(
            parameter.dtype == th.float32 and parameter.device.type == "cpu" and parameter.numel() <= MAX_WEIGHT_SIZE
            for parameter in parameters
        )
        if self._in_numpy:
            critic = self.critic
            linears = critic.head_linears()
            self.state_layers = [(array(layer.weight), array(layer.bias)) for layer in critic.state_layers]  # type: ignore[arg-type]
            self.action_weights = [array(cast(nn.Linear, layer).weight) for layer in critic.action_layers]
            self.hidden = [
                [(array(head[i].weight), array(head[i].bias)) for head in linears] for i in range(len(linears[0]) - 1)
            ]
            # Views (a row, a 1-vector): an element taken here would be a copy, stale after the next step.
            self.last = [(array(head[-1].weight)[0], array(head[-1].bias)) for head in linears]
        return self._in_numpy


class NumpyMeanQ:
    """
    ``ParticleCritic.mean_q_and_gradient`` for one state. Its activations are vectors of the critics' units side by
    side, so that the action part of all of them is one product; deeper layers are multiplied critic by critic.

    :param weights: the critic's weights, their views current (:meth:`CriticArrays.applies` refreshes them)
    :param features: extracted features of the state, shape ``(1, F)``
    """

    def __init__(self, weights: CriticArrays, features: th.Tensor) -> None:
        if features.shape[0] != 1:
            raise ValueError(f"NumpyMeanQ evaluates one state, got features of shape {tuple(features.shape)}")
        self.n_critics = len(weights.state_layers)
        state = array(features)[0]
        # (C H1,) and (C H1, D): the state parts and the action weights of all critics.
        self.state_part = np.concatenate([np.dot(weight, state) + bias for weight, bias in weights.state_layers])
        self.action_weight = np.concatenate(weights.action_weights)
        self.hidden = [
            ([weight for weight, _ in layer], np.concatenate([bias for _, bias in layer])) for layer in weights.hidden
        ]
        # The mean over the critics, folded into the last layer.
        self.last_weight = np.concatenate([weight for weight, _ in weights.last]) / self.n_critics
        self.last_bias = sum(bias[0] for _, bias in weights.last) / self.n_critics

    def _per_critic(self, vector: Array, weights: list[Array], forward: bool) -> Array:
        """:return: each critic's slice of ``vector`` through its weight (``W x`` forward, ``x W`` backward), side by side"""
        out_width, width = weights[0].shape if forward else weights[0].shape[::-1]
        output = np.empty(out_width * len(weights), dtype=vector.dtype)
        for i, weight in enumerate(weights):
            part, out = vector[i * width : (i + 1) * width], output[i * out_width : (i + 1) * out_width]
            if forward:
                np.dot(weight, part, out=out)
            else:
                np.dot(part, weight, out=out)
        return output

    def forward(self, action: Array) -> tuple[float, list[Array]]:
        """:return: ``Q`` at an action ``(D,)``, and the activations of every hidden layer, for :meth:`gradient`"""
        hidden = np.dot(self.action_weight, action)
        hidden += self.state_part
        np.maximum(hidden, 0, out=hidden)
        activations = [hidden]
        for weights, bias in self.hidden:
            output = self._per_critic(hidden, weights, forward=True)
            output += bias
            hidden = np.maximum(output, 0, out=output)
            activations.append(hidden)
        return float(np.dot(hidden, self.last_weight) + self.last_bias), activations

    def gradient(self, activations: list[Array]) -> Array:
        """:return: ``dQ/da (D,)`` at the action whose activations :meth:`forward` returned"""
        # Backward from dQ/dQ = 1: each Linear multiplies by its weight, each ReLU passes the units that are on.
        back = self.last_weight * (activations[-1] > 0)
        for (weights, _), activation in zip(reversed(self.hidden), reversed(activations[:-1]), strict=True):
            back = self._per_critic(back, weights, forward=False)
            back *= activation > 0
        return np.dot(back, self.action_weight)

    def values(self, actions: Array) -> Array:
        """:return: ``Q`` at each of the actions ``(N, D)``, a forward pass per row (see ``MAX_WEIGHT_SIZE``)"""
        return np.array([self.forward(action)[0] for action in actions], dtype=np.float32)


def refine_action(mean_q: NumpyMeanQ, action: Array, n_steps: int, step_size: float) -> Array:
    """
    ``refinement.refine_actions`` for one state, in numpy: the starting ``action`` ``(D,)`` refined, in a new array.
    Whether a step is taken is a Python comparison, and the backward pass runs only where its gradient is used (not
    at a rejected candidate, which the next step leaves from the same action, nor at the last one).
    """
    current = action.copy()
    if n_steps == 0:
        return current
    q_current, activations = mean_q.forward(current)
    gradient = mean_q.gradient(activations)
    for step in range(n_steps):
        norm = math.sqrt(float(np.dot(gradient, gradient)))
        candidate = current + np.float32(step_size / max(norm, GRADIENT_EPSILON)) * gradient
        np.minimum(candidate, 1.0, out=candidate)
        np.maximum(candidate, -1.0, out=candidate)
        q_candidate, activations = mean_q.forward(candidate)
        if q_candidate > q_current:
            current, q_current = candidate, q_candidate
            if step < n_steps - 1:
                gradient = mean_q.gradient(activations)
        else:
            step_size /= 2
    return current
