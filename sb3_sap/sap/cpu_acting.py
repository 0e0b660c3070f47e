"""
How the policy acts on one state on a CPU, in numpy: the particles' Q-values, and ``refinement.refine_actions`` on
a ReLU critic.

Acting with one environment evaluates one state: Q at the N particles, then 6 evaluations of Q and its gradient
with the default 5 refinement steps, each a few matrix-vector products. At that size a torch operation's fixed cost
(several microseconds) is most of its time, and numpy's is a fraction of it. With one row the activations are
vectors, and whether a step is kept is a Python comparison instead of a masked update of every array, which halves
the count of operations again. The torch versions stay the reference, and what an exported policy and batches of
states run; these compute the same functions, to float32 rounding.
"""

import math
from typing import cast

import numpy as np
import torch as th
from numpy.typing import NDArray
from torch import nn

from sb3_sap.sap.critic import ParticleCritic
from sb3_sap.sap.refinement import GRADIENT_EPSILON

# numpy's own BLAS multiplies one row by a weight matrix of up to this many entries in the calling thread. From two
# rows on, or on larger matrices, OpenBLAS may start threads of its own, which torch's thread setting does not bound.
MAX_WEIGHT_SIZE = 1 << 18

Array = NDArray[np.float32]


def array(tensor: th.Tensor) -> Array:
    """:return: a numpy view of a CPU tensor's memory"""
    return tensor.detach().numpy()


class CriticArrays:
    """
    Numpy views of a ReLU critic's weights. They share the weights' memory, so an optimizer's in-place steps
    show in them; they are made again only when a parameter's storage changes (a move, a change of dtype, or a
    parameter replaced, as ``load_state_dict(..., assign=True)`` replaces them).

    :param critic: the critic
    """

    def __init__(self, critic: ParticleCritic) -> None:
        self.critic = critic
        # Where each parameter lives (found at the first refresh), read again at each refresh: a module's parameter
        # may be replaced by another.
        self._slots: list[tuple[nn.Module, str]] | None = None
        self._storage: list[int] = []
        self._in_numpy = False

    def __getstate__(self) -> dict:
        # Views are not state: a copy makes its own at its first use.
        return {"critic": self.critic}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["critic"])  # type: ignore[misc]  # the state is the critic alone

    def applies(self, rows: th.Tensor) -> bool:
        """
        :param rows: what is to be evaluated: the state's features, or the action to refine
        :return: whether the numpy path takes it: one row, a ReLU critic, float32 on a CPU, and weight matrices that
            numpy multiplies in the calling thread
        """
        return (
            rows.shape[0] == 1
            and rows.device.type == "cpu"
            and rows.dtype == th.float32
            and self.critic.relu_heads
            and self._refresh()
        )

    def views(self) -> "CriticArrays":
        """:return: this, with views of the critic's current parameters (where :meth:`applies`)"""
        assert self._refresh(), "the critic's weights are not float32 arrays that numpy multiplies in one thread"
        return self

    def _refresh(self) -> bool:
        """
        Make the views again where a parameter's storage changed (dtype, device and size change only with it).

        :return: whether every parameter is a float32 CPU tensor small enough for numpy's calling thread
        """
        if self._slots is None:
            modules = self.critic.modules()
            self._slots = [
                (module, name) for module in modules for name, value in module._parameters.items() if value is not None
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
            linears = [[m for m in cast(nn.Sequential, head) if isinstance(m, nn.Linear)] for head in critic.heads]
            state_layers = [cast(nn.Linear, layer) for layer in critic.state_layers]
            self.state_layers = [(array(layer.weight), array(layer.bias)) for layer in state_layers]
            self.action_weights = [array(cast(nn.Linear, layer).weight) for layer in critic.action_layers]
            depth = len(linears[0]) - 1
            self.hidden = [[(array(head[i].weight), array(head[i].bias)) for head in linears] for i in range(depth)]
            # Views (a row, a 1-vector): an element taken here would be a copy, stale after the next step.
            self.last = [(array(head[-1].weight)[0], array(head[-1].bias)) for head in linears]
        return self._in_numpy


class NumpyMeanQ:
    """
    Q averaged over the critics, and its gradient in the action, for one state: what
    ``ParticleCritic.mean_q_and_gradient`` computes for one row. Its activations are vectors, the critics' units
    side by side, so that the action part of all of them is one product; the deeper layers are multiplied critic by
    critic, each into its slice of one buffer.

    :param weights: the critic's weights
    :param features: extracted features of the state, shape ``(1, F)``
    """

    def __init__(self, weights: CriticArrays, features: th.Tensor) -> None:
        if features.shape[0] != 1:
            raise ValueError(f"NumpyMeanQ evaluates one state, got features of shape {tuple(features.shape)}")
        self.n_critics = len(weights.state_layers)
        state = array(features)[0]
        # (C H1,): each critic's state part, and (C H1, D): the action weights of all critics.
        self.state_part = np.concatenate([np.dot(weight, state) + bias for weight, bias in weights.state_layers])
        self.action_weight = np.concatenate(weights.action_weights)
        # Per layer: the critics' weights (each (out, in)) and their biases side by side.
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
        """
        :param action: the action, shape ``(D,)``
        :return: ``Q`` and the activations of every hidden layer, which :meth:`gradient` takes
        """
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
        """
        :param activations: what :meth:`forward` returned for an action
        :return: ``dQ/da (D,)`` at that action
        """
        # Backward from dQ/dQ = 1: each Linear multiplies by its weight, each ReLU passes the units that are on.
        back = self.last_weight * (activations[-1] > 0)
        for (weights, _), activation in zip(reversed(self.hidden), reversed(activations[:-1]), strict=True):
            below = self._per_critic(back, weights, forward=False)
            below *= activation > 0
            back = below
        return np.dot(back, self.action_weight)

    def evaluate(self, action: Array, gradient: bool = True) -> tuple[float, Array | None]:
        """
        :param action: the action, shape ``(D,)``
        :param gradient: whether to compute the gradient too
        :return: ``Q`` and ``dQ/da (D,)`` (None without ``gradient``)
        """
        q_value, activations = self.forward(action)
        return q_value, self.gradient(activations) if gradient else None

    def values(self, actions: Array) -> Array:
        """
        :param actions: actions, shape ``(N, D)``
        :return: ``Q`` at each, shape ``(N,)``: a forward pass per row, so that every product stays a matrix-vector
            one (numpy's BLAS may start threads of its own for a product of several rows, even a small one)
        """
        return np.array([self.forward(action)[0] for action in actions], dtype=np.float32)

    def __call__(self, actions: Array, gradient: bool = True) -> tuple[Array, Array | None]:
        """
        :param actions: the action, shape ``(1, D)``
        :param gradient: whether to compute the gradient too
        :return: ``Q (1,)`` and ``dQ/da (1, D)`` (None without ``gradient``)
        """
        q_value, action_gradient = self.evaluate(actions[0], gradient)
        return np.array([q_value], dtype=np.float32), None if action_gradient is None else action_gradient[None]


def refine_actions_numpy(
    weights: CriticArrays, features: th.Tensor, actions: th.Tensor, n_steps: int, step_size: float
) -> th.Tensor:
    """
    ``refine_actions(critic.mean_q_and_gradient(features), actions, n_steps, step_size)`` in numpy for one state,
    where ``CriticArrays.applies``. With one row, whether a step is taken is a Python comparison, not a masked
    update, and the backward pass runs only where it is: a rejected candidate's gradient is never used (the next
    step leaves from the same action, along the same gradient), nor is the last candidate's.

    :param weights: the critic whose mean Q is climbed, its views current (``applies`` or ``views`` refreshes them)
    :param features: extracted features, shape ``(1, F)``
    :param actions: the starting action, shape ``(1, D)``
    :param n_steps: number of steps (0: the action comes back unchanged)
    :param step_size: length of the first step, in the scaled action space
    :return: the refined action, a new float32 tensor of shape ``(1, D)``
    """
    if n_steps == 0:
        return actions
    refined = refine_action(NumpyMeanQ(weights, features), actions.detach().numpy()[0], n_steps, step_size)
    return th.from_numpy(refined[None])


def refine_action(mean_q: NumpyMeanQ, action: Array, n_steps: int, step_size: float) -> Array:
    """
    The hill-climb of :func:`refine_actions_numpy` on an evaluated state.

    :param mean_q: Q of the state
    :param action: the starting action, shape ``(D,)``
    :param n_steps: number of steps
    :param step_size: length of the first step, in the scaled action space
    :return: the refined action, a new array of shape ``(D,)``
    """
    current = action.copy()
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
