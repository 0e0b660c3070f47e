"""
``refinement.refine_actions`` on a ReLU critic, in numpy: how the policy refines the action of one state on a CPU.

Acting with one environment refines one row, through about 15 small operations per evaluation of Q and its
gradient, 6 evaluations with the default 5 steps. At that size a torch operation's fixed cost (several microseconds)
is most of its time, and numpy's is a fraction of it: the same hill-climb takes less than half as long. The torch
version stays the reference, and what an exported policy and batches of states run; this one computes the same
function, to float32 rounding.
"""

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
    show in them; they are made again only when a parameter's storage changes (a move, a change of dtype).

    :param critic: the critic
    """

    def __init__(self, critic: ParticleCritic) -> None:
        self.critic = critic
        self._parameters = list(critic.parameters())
        self._storage: list[int] = []
        self._in_numpy = False

    def __getstate__(self) -> dict:
        # Views are not state: a copy makes its own at its first use.
        return {"critic": self.critic, "_parameters": self._parameters, "_storage": [], "_in_numpy": False}

    def applies(self, actions: th.Tensor) -> bool:
        """
        :param actions: the actions to refine
        :return: whether :func:`refine_actions_numpy` refines them: one row, a ReLU critic, float32 on a CPU, and
            weight matrices that numpy multiplies in the calling thread
        """
        return (
            actions.shape[0] == 1
            and actions.device.type == "cpu"
            and actions.dtype == th.float32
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
        storage = [parameter.data_ptr() for parameter in self._parameters]
        if storage == self._storage:
            return self._in_numpy
        self._storage = storage
        self._in_numpy = all(
            parameter.dtype == th.float32 and parameter.device.type == "cpu" and parameter.numel() <= MAX_WEIGHT_SIZE
            for parameter in self._parameters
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
    Q averaged over the critics, and its gradient in the action, for a few states: what
    ``ParticleCritic.mean_q_and_gradient`` computes. The critics' units sit side by side in each row, so that the
    action part of all of them is one product; the deeper layers are multiplied critic by critic, each on its slice.

    :param weights: the critic's weights
    :param features: extracted features of the states, shape ``(B, F)``
    """

    def __init__(self, weights: CriticArrays, features: th.Tensor) -> None:
        self.n_critics = len(weights.state_layers)
        features_array = array(features)
        # (B, C H1): each critic's state part, and (C H1, D): the action weights of all critics.
        self.state_part = np.concatenate([features_array @ weight.T + bias for weight, bias in weights.state_layers], axis=1)
        self.action_weight = np.concatenate(weights.action_weights)
        # Per layer: the critics' weights (each (out, in)), and their biases side by side.
        self.hidden = [
            ([weight for weight, _ in layer], np.concatenate([bias for _, bias in layer])) for layer in weights.hidden
        ]
        # The mean over the critics, folded into the last layer.
        self.last_weight = np.concatenate([weight for weight, _ in weights.last]) / self.n_critics
        self.last_bias = sum(bias[0] for _, bias in weights.last) / self.n_critics

    def _per_critic(self, rows: Array, weights: list[Array], transpose: bool) -> Array:
        """:return: each critic's slice of ``rows`` times its weight (``W^T`` forward, ``W`` backward), side by side"""
        width = rows.shape[1] // self.n_critics
        return np.concatenate(
            [rows[:, i * width : (i + 1) * width] @ (weight.T if transpose else weight) for i, weight in enumerate(weights)],
            axis=1,
        )

    def __call__(self, actions: Array, gradient: bool = True) -> tuple[Array, Array | None]:
        """
        :param actions: one action per state, shape ``(B, D)``
        :param gradient: whether to compute the gradient too
        :return: ``Q (B,)`` and ``dQ/da (B, D)`` (None without ``gradient``)
        """
        hidden = self.state_part + actions @ self.action_weight.T
        np.maximum(hidden, 0, out=hidden)
        activations = [hidden]
        for weights, bias in self.hidden:
            hidden = self._per_critic(hidden, weights, transpose=True)
            hidden += bias
            np.maximum(hidden, 0, out=hidden)
            activations.append(hidden)
        q_values = hidden @ self.last_weight + self.last_bias
        if not gradient:
            return q_values, None
        # Backward from dQ/dQ = 1: each Linear multiplies by its weight, each ReLU passes the units that are on.
        back = np.where(hidden > 0, self.last_weight, np.float32(0))
        for (weights, _), activation in zip(reversed(self.hidden), reversed(activations[:-1]), strict=True):
            back = self._per_critic(back, weights, transpose=False)
            back *= activation > 0
        return q_values, back @ self.action_weight


def refine_actions_numpy(
    weights: CriticArrays, features: th.Tensor, actions: th.Tensor, n_steps: int, step_size: float
) -> th.Tensor:
    """
    ``refine_actions(critic.mean_q_and_gradient(features), actions, n_steps, step_size)`` in numpy, where
    ``CriticArrays.applies``. The last candidate's gradient is not computed: no step follows it.

    :param weights: the critic whose mean Q is climbed, its views current (``applies`` or ``views`` refreshes them)
    :param features: extracted features, shape ``(B, F)``
    :param actions: the starting actions, shape ``(B, D)``
    :param n_steps: number of steps (0: the actions come back unchanged)
    :param step_size: length of the first step, in the scaled action space
    :return: the refined actions, a new float32 tensor of shape ``(B, D)``
    """
    if n_steps == 0:
        return actions
    q_and_gradient = NumpyMeanQ(weights, features)
    current = actions.detach().numpy()
    steps = np.full((current.shape[0], 1), step_size, dtype=np.float32)
    q_current, gradient = q_and_gradient(current)
    for step in range(n_steps):
        assert gradient is not None
        norm = np.sqrt(np.einsum("ij,ij->i", gradient, gradient))[:, None]
        candidate = current + steps * (gradient / np.maximum(norm, GRADIENT_EPSILON))
        np.clip(candidate, -1.0, 1.0, out=candidate)
        q_candidate, candidate_gradient = q_and_gradient(candidate, gradient=step < n_steps - 1)
        better = q_candidate > q_current
        rows = better[:, None]
        current = np.where(rows, candidate, current)
        q_current = np.where(better, q_candidate, q_current)
        if candidate_gradient is not None:
            gradient = np.where(rows, candidate_gradient, gradient)
        steps = np.where(rows, steps, steps / 2)
    return th.from_numpy(current)
