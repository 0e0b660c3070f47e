"""
Q-values of B states against N shared particles, without autograd. This is where SAP spends its time:
the soft target pushes B x N (state, particle) rows through the target critic at every gradient step.
One object owns every way of doing it (exact float32, bfloat16, compiled), and is told to ``sync()``
after each Polyak update of the critic it evaluates.
"""

import warnings
from collections.abc import Callable
from typing import cast

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_sap.sap.critic import ParticleCritic, per_state
from sb3_sap.sap.precision import first_layer_bf16, fused_linear_relu_available, last_layer_fp32

# The bfloat16 path walks the B x N rows in blocks of whole states, about this many bytes of float32
# first-layer activations each, so that the memory-bound passes (add, ReLU, cast; cast of the last
# layer's input) stay in a core's L2 instead of streaming 12,800 x 400 intermediates through memory.
BLOCK_BYTES = 1 << 20


class ParticleQEvaluator:
    """
    ``critic.q_particles(features, particles)`` without autograd, the same function computed faster.

    - ``"float32"``: the reference's kernels in the reference's order, bit for bit, but each B x N
      activation goes into a buffer kept between calls. On the CPU a fresh tensor of that size costs as
      much as the matrix product that fills it (its pages are faulted in every time).
    - ``"bfloat16"``: the large hidden products run on a bfloat16 copy of the weights (several times faster
      on CPUs with AMX and on GPUs; Q within about 0.1% of the exact value). The first layer's two small
      parts are computed, added and rectified in float32 and only then cast; the last layer (to one Q-value)
      runs in float32, since a bfloat16 output would round Q itself to 8 significant bits. The copy is cast
      once and refreshed by :meth:`sync`, not cast again on every call as ``torch.autocast`` would.

    :param critic: the critic to evaluate
    :param precision: ``"float32"`` or ``"bfloat16"`` (already resolved, see ``precision.resolve_precision``)
    :param compile: evaluate through ``torch.compile`` (the first call compiles; if that fails, it falls back to
        eager with one warning)
    """

    def __init__(self, critic: ParticleCritic, precision: str = "float32", compile: bool = False) -> None:
        if precision not in ("float32", "bfloat16"):
            raise ValueError(f"precision must be 'float32' or 'bfloat16', got {precision!r}")
        self.critic = critic
        # Each head is ReLU, Linear, ..., Linear(-> 1), in a ModuleList that does not say so.
        self._heads: list[list[nn.Module]] = [list(cast(nn.Sequential, head)) for head in critic.heads]
        self._last_layers = [cast(nn.Linear, head[-1]) for head in self._heads]
        self.precision = precision
        self.compile = compile
        self._workspaces: dict[str, th.Tensor] = {}
        self._sources: list[th.Tensor] = []
        self._copies: list[th.Tensor] = []
        self._hidden_bf16: list[list[tuple[th.Tensor, th.Tensor]]] = []
        self._fused = False
        if precision == "bfloat16":
            self._setup_bfloat16()
        self._use_eager()
        if compile:
            self._use_compiled()

    def _setup_bfloat16(self) -> None:
        self._fused = fused_linear_relu_available(self.critic.device)
        if not self.critic.relu_heads:
            raise ValueError("target_precision='bfloat16' supports ReLU critics only (activation_fn=nn.ReLU)")
        for modules in self._heads:
            # head = ReLU, Linear, ReLU, ..., Linear(-> 1): the middle Linears, each followed by a ReLU.
            layers = []
            for module in modules[1:-1]:
                if isinstance(module, nn.Linear):
                    weight, bias = module.weight.detach().to(th.bfloat16), module.bias.detach().to(th.bfloat16)
                    self._sources += [module.weight, module.bias]
                    self._copies += [weight, bias]
                    layers.append((weight, bias))
            self._hidden_bf16.append(layers)

    def _use_eager(self) -> None:
        self._compiled = False
        self._first_bf16: Callable[..., th.Tensor] = self._first_layer_blocked
        self._last_fp32: Callable[..., th.Tensor] = self._last_layer_blocked
        self._float32: Callable[..., th.Tensor] = self._float32_workspace

    def _use_compiled(self) -> None:
        if self.precision == "bfloat16":
            # The matrix products stay with oneDNN; inductor fuses the memory-bound passes around them.
            self._first_bf16 = th.compile(first_layer_bf16, dynamic=False)
            self._last_fp32 = th.compile(last_layer_fp32, dynamic=False)
        else:
            # The functional reference: inductor plans its own buffers, and fuses the first layer's add and ReLU.
            self._float32 = th.compile(self.critic.q_particles, dynamic=False)
        self._compiled = True

    @th.no_grad()
    def sync(self) -> None:
        """Copy the critic's current float32 weights into the bfloat16 copy (nothing to do in float32)."""
        if self._copies:
            th._foreach_copy_(self._copies, self._sources)

    @th.no_grad()
    def __call__(self, features: th.Tensor, particles: th.Tensor) -> th.Tensor:
        """
        :param features: extracted features, shape ``(B, F)``, float32
        :param particles: actions shared by all states, shape ``(N, D)``, or a set per state, ``(B, N, D)``, float32
        :return: float32 Q-values of shape ``(n_critics, B, N)``, a new tensor
        """
        if self._compiled:
            # torch.compile compiles at the first call, so that is where a missing C++ compiler or an
            # unsupported platform shows: training goes on eagerly.
            try:
                return self._evaluate(features, particles)
            except Exception as error:
                warnings.warn(
                    f"torch.compile of the particle Q evaluation failed, so it runs eagerly ({type(error).__name__}: {error})",
                    RuntimeWarning,
                )
                self._use_eager()
        return self._evaluate(features, particles)

    def _evaluate(self, features: th.Tensor, particles: th.Tensor) -> th.Tensor:
        if self.precision == "float32":
            return self._float32(features, particles)
        return self._bfloat16(features, particles)

    def __getstate__(self) -> dict:
        # Workspaces are scratch memory, not state.
        return {**self.__dict__, "_workspaces": {}}

    def _workspace(self, name: str, shape: tuple[int, ...], dtype: th.dtype, device: th.device) -> th.Tensor:
        buffer = self._workspaces.get(name)
        # A buffer made in inference mode (acting) cannot be written outside it: a change of mode makes a new one.
        if (
            buffer is None
            or buffer.is_inference() != th.is_inference_mode_enabled()
            or (buffer.shape, buffer.dtype, buffer.device) != (shape, dtype, device)
        ):
            buffer = self._workspaces[name] = th.empty(shape, dtype=dtype, device=device)
        return buffer

    def _float32_workspace(self, features: th.Tensor, particles: th.Tensor) -> th.Tensor:
        n_states, n_particles = features.shape[0], particles.shape[-2]
        q_values = features.new_empty(self.critic.n_critics, n_states, n_particles)
        for index, (state_layer, action_layer, head, last) in enumerate(
            zip(self.critic.state_layers, self.critic.action_layers, self._heads, self._last_layers, strict=True)
        ):
            state_part, action_part = state_layer(features), action_layer(particles)
            first = self._workspace("first", (n_states, n_particles, state_part.shape[1]), features.dtype, features.device)
            hidden = th.add(state_part.unsqueeze(1), per_state(action_part), out=first).view(n_states * n_particles, -1)
            for position, module in enumerate(head[:-1]):
                if isinstance(module, nn.Linear):
                    shape = (hidden.shape[0], module.out_features)
                    output = self._workspace(f"linear{position}", shape, hidden.dtype, hidden.device)
                    # The kernel that nn.Linear itself runs on a 2-D input with a bias.
                    hidden = th.addmm(module.bias, hidden, module.weight.t(), out=output)
                elif isinstance(module, nn.ReLU):
                    hidden = hidden.relu_()
                else:
                    hidden = module(hidden)
            q_values[index] = th.addmm(last.bias, hidden, last.weight.t()).view(n_states, n_particles)
        return q_values

    def _bfloat16(self, features: th.Tensor, particles: th.Tensor) -> th.Tensor:
        q_values = features.new_empty(self.critic.n_critics, features.shape[0], particles.shape[-2])
        for index, (state_layer, action_layer, layers, last) in enumerate(
            zip(self.critic.state_layers, self.critic.action_layers, self._hidden_bf16, self._last_layers, strict=True)
        ):
            hidden = self._first_bf16(state_layer(features), action_layer(particles))
            for weight, bias in layers:
                hidden = self._linear_relu(hidden, weight, bias)
            q_values[index] = self._last_fp32(hidden, last.weight, last.bias).view(q_values.shape[1:])
        return q_values

    def _linear_relu(self, hidden: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
        if self._fused:
            return th.ops.mkldnn._linear_pointwise(hidden, weight, bias, "relu", [], "")
        return F.linear(hidden, weight, bias).relu_()

    def _block_states(self, n_particles: int, width: int) -> int:
        """:return: how many states (of N rows each) one block of about ``BLOCK_BYTES`` of float32 holds"""
        return max(1, BLOCK_BYTES // (4 * n_particles * width))

    def _first_layer_blocked(self, state_part: th.Tensor, action_part: th.Tensor) -> th.Tensor:
        """``first_layer_bf16`` without a compiler: add and ReLU block by block in float32, each cast as it is made."""
        action_part = per_state(action_part)
        n_states, n_particles, width = state_part.shape[0], action_part.shape[1], state_part.shape[1]
        output = self._workspace("first_bf16", (n_states, n_particles, width), th.bfloat16, state_part.device)
        step = self._block_states(n_particles, width)
        block = self._workspace("first_block", (step, n_particles, width), state_part.dtype, state_part.device)
        for start in range(0, n_states, step):
            stop = min(start + step, n_states)
            actions = action_part if action_part.shape[0] == 1 else action_part[start:stop]
            summed = th.add(state_part[start:stop].unsqueeze(1), actions, out=block[: stop - start])
            output[start:stop].copy_(summed.relu_())
        return output.view(n_states * n_particles, width)

    def _last_layer_blocked(self, hidden: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
        """``last_layer_fp32`` without a compiler: each block of rows cast into a small float32 buffer, then multiplied."""
        n_rows, width = hidden.shape
        output = hidden.new_empty((n_rows, 1), dtype=weight.dtype)
        step = max(1, BLOCK_BYTES // (4 * width))
        block = self._workspace("last_block", (step, width), weight.dtype, hidden.device)
        for start in range(0, n_rows, step):
            stop = min(start + step, n_rows)
            rows = block[: stop - start].copy_(hidden[start:stop])
            th.addmm(bias, rows, weight.t(), out=output[start:stop])
        return output
