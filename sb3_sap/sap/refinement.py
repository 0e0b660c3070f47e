"""Per-state refinement of the chosen particle by gradient ascent on Q: a mechanism beyond the paper.

The particles are shared by all states, so SAP's deterministic action is one of N fixed points of the action box,
whatever the state. Refinement makes it per-state and continuous: from the particle the policy picked, a few
normalised gradient steps on ``Q(s, .)``, each kept only where Q rises, and halved where it does not. It changes
how SAP acts, not what it learns: the soft target and the particle step stay the paper's.
"""

from collections.abc import Callable

import torch as th

# A gradient shorter than this counts as zero: the action stays where it is.
GRADIENT_EPSILON = 1e-12


def refine_actions(
    q_function: Callable[[th.Tensor], th.Tensor], actions: th.Tensor, n_steps: int, step_size: float
) -> th.Tensor:
    """
    Hill-climb ``Q(s, a)`` from each state's action, inside the box ``[-1, 1]^D``. Each step moves ``a`` by
    ``step`` along ``grad_a Q / |grad_a Q|`` and clips it to the box. Where Q rises, the step is taken, and
    the next one is as long; where it does not, ``a`` stays and its next step is half as long. So Q never
    falls, and the function is evaluated ``n_steps + 1`` times, with ``n_steps`` gradients.

    :param q_function: Q of a batch of states at one action each: ``(B, D) -> (B,)``, differentiable in the action
    :param actions: the starting actions, one per state, shape ``(B, D)``
    :param n_steps: number of steps (0: the actions come back unchanged)
    :param step_size: length of the first step, in the scaled action space
    :return: the refined actions, detached, shape ``(B, D)``
    """
    if n_steps == 0:
        return actions
    current = actions.detach()
    steps = th.full(current.shape[:1], step_size, dtype=current.dtype, device=current.device)
    with th.enable_grad():
        current.requires_grad_(True)
        q_current = q_function(current)
        (gradient,) = th.autograd.grad(q_current.sum(), current)
        for _ in range(n_steps):
            direction = gradient / gradient.norm(dim=-1, keepdim=True).clamp_min(GRADIENT_EPSILON)
            candidate = (current.detach() + steps.unsqueeze(-1) * direction).clamp(-1.0, 1.0).requires_grad_(True)
            q_candidate = q_function(candidate)
            (candidate_gradient,) = th.autograd.grad(q_candidate.sum(), candidate)
            better = q_candidate.detach() > q_current.detach()
            current = th.where(better.unsqueeze(-1), candidate.detach(), current.detach())
            q_current = th.where(better, q_candidate.detach(), q_current.detach())
            gradient = th.where(better.unsqueeze(-1), candidate_gradient, gradient)
            steps = th.where(better, steps, steps / 2)
    return current.detach()
