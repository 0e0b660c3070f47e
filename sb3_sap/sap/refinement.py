"""Per-state refinement of the chosen particle by gradient ascent on Q: a mechanism beyond the paper.

The particles are shared by all states, so SAP's deterministic action is one of N fixed points, whatever the state.
Refinement makes it per-state: a few normalised gradient steps on ``Q(s, .)`` from the chosen particle. It changes the
actions SAP takes (and so the data its critic learns from), not the soft target or the particle step.
"""

from collections.abc import Callable

import torch as th
from torch.nn import functional as F

# A gradient shorter than this counts as zero: the action stays where it is.
GRADIENT_EPSILON = 1e-12
# Q of a batch of states at one action each, and its gradient in the action: ``(B, D) -> ((B,), (B, D))``.
QAndGradient = Callable[[th.Tensor], tuple[th.Tensor, th.Tensor]]


def autograd_q_and_gradient(q_function: Callable[[th.Tensor], th.Tensor]) -> QAndGradient:
    """:return: ``q_function`` (``(B, D) -> (B,)``, differentiable in the action) and its gradient, by autograd"""

    def q_and_gradient(actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        with th.enable_grad():
            actions = actions.detach().requires_grad_(True)
            q_values = q_function(actions)
            (gradient,) = th.autograd.grad(q_values.sum(), actions)
        return q_values.detach(), gradient

    return q_and_gradient


def refine_actions(q_and_gradient: QAndGradient, actions: th.Tensor, n_steps: int, step_size: float) -> th.Tensor:
    """
    Hill-climb ``Q(s, a)`` from each state's action ``(B, D)`` inside ``[-1, 1]^D``: each of ``n_steps`` steps moves
    ``a`` by ``step`` along ``grad_a Q / |grad_a Q|``, clipped to the box. Where Q rises, the step is taken; where it
    does not, ``a`` stays and its next step is half as long, so Q never falls.

    :param q_and_gradient: Q and its gradient (``ParticleCritic.mean_q_and_gradient``, :func:`autograd_q_and_gradient`)
    :param actions: each state's starting action ``(B, D)``, in the scaled action space ``[-1, 1]^D``
    :param n_steps: the number of steps; 0 returns ``actions`` as they are
    :param step_size: length of the first step, in the scaled action space
    :return: the refined actions, detached
    """
    if n_steps == 0:
        return actions
    current = actions.detach()
    steps = th.full((current.shape[0], 1), step_size, dtype=current.dtype, device=current.device)
    q_current, gradient = q_and_gradient(current)
    for _ in range(n_steps):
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
