"""Per-state refinement of the chosen particle by gradient ascent on Q: a mechanism beyond the paper.

The particles are shared by all states, so SAP's deterministic action is one of N fixed points of the action box,
whatever the state. Refinement makes it per-state and continuous: from the particle the policy picked, a few
normalised gradient steps on ``Q(s, .)``, each kept only where Q rises, and halved where it does not. It changes
how SAP acts, not what it learns: the soft target and the particle step stay the paper's.
"""

from collections.abc import Callable

import torch as th
from torch.nn import functional as F

# A gradient shorter than this counts as zero: the action stays where it is.
GRADIENT_EPSILON = 1e-12
# Q of a batch of states at one action each, and its gradient in the action: ``(B, D) -> ((B,), (B, D))``.
QAndGradient = Callable[[th.Tensor], tuple[th.Tensor, th.Tensor]]


def autograd_q_and_gradient(q_function: Callable[[th.Tensor], th.Tensor]) -> QAndGradient:
    """
    :param q_function: Q of a batch of states at one action each, ``(B, D) -> (B,)``, differentiable in the action
    :return: the function and its gradient, by autograd
    """

    def q_and_gradient(actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        with th.enable_grad():
            actions = actions.detach().requires_grad_(True)
            q_values = q_function(actions)
            (gradient,) = th.autograd.grad(q_values.sum(), actions)
        return q_values.detach(), gradient

    return q_and_gradient


def refine_actions(q_and_gradient: QAndGradient, actions: th.Tensor, n_steps: int, step_size: float) -> th.Tensor:
    """
    Hill-climb ``Q(s, a)`` from each state's action, inside the box ``[-1, 1]^D``. Each step moves ``a`` by
    ``step`` along ``grad_a Q / |grad_a Q|`` and clips it to the box. Where Q rises, the step is taken, and
    the next one is as long; where it does not, ``a`` stays and its next step is half as long. So Q never
    falls, and Q and its gradient are evaluated ``n_steps + 1`` times.

    :param q_and_gradient: Q and its gradient in the action (``ParticleCritic.mean_q_and_gradient``, or
        :func:`autograd_q_and_gradient` of any differentiable Q)
    :param actions: the starting actions, one per state, shape ``(B, D)``
    :param n_steps: number of steps (0: the actions come back unchanged)
    :param step_size: length of the first step, in the scaled action space
    :return: the refined actions, detached, shape ``(B, D)``
    """
    if n_steps == 0:
        return actions
    current = actions.detach()
    steps = th.full((current.shape[0], 1), step_size, dtype=current.dtype, device=current.device)
    q_current, gradient = q_and_gradient(current)
    for _ in range(n_steps):
        # The gradient's direction: gradient / max(|gradient|, GRADIENT_EPSILON).
        direction = F.normalize(gradient, dim=-1, eps=GRADIENT_EPSILON)
        candidate = th.addcmul(current, steps, direction).clamp_(-1.0, 1.0)
        q_candidate, candidate_gradient = q_and_gradient(candidate)
        better = q_candidate > q_current
        rows = better.unsqueeze(-1)
        current = th.where(rows, candidate, current)
        q_current = th.where(better, q_candidate, q_current)
        gradient = th.where(rows, candidate_gradient, gradient)
        steps = th.where(rows, steps, steps / 2)
    return current
