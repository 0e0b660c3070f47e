"""Small numeric helpers of SAP."""

from collections.abc import Sequence

import torch as th


@th.no_grad()
def fused_polyak_update(params: Sequence[th.Tensor], target_params: Sequence[th.Tensor], tau: float) -> None:
    """
    SB3's ``polyak_update`` (``target = (1 - tau) * target + tau * param``), with the same two operations on
    every tensor, in two fused multi-tensor kernels instead of a Python loop of two kernels per tensor.
    The result is bit for bit that of SB3's loop.

    :param params: the online tensors
    :param target_params: the target tensors, updated in place
    :param tau: the soft update coefficient, in [0, 1]
    """
    if len(params) != len(target_params):
        raise ValueError(f"params and target_params differ in length: {len(params)} != {len(target_params)}")
    if not params:
        return
    targets, sources = list(target_params), list(params)
    th._foreach_mul_(targets, 1 - tau)
    th._foreach_add_(targets, sources, alpha=tau)
