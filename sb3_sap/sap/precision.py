"""Where bfloat16 pays off, and the bfloat16 arithmetic of the particle Q evaluation."""

import torch as th
from torch.nn import functional as F

from sb3_sap.sap.critic import per_state

TARGET_PRECISIONS = ("auto", "float32", "bfloat16")


def fused_linear_relu_available(device: th.device) -> bool:
    """:return: whether oneDNN's linear with a ReLU post-op (what torch.compile itself emits on the CPU) runs here"""
    return (
        device.type == "cpu"
        and th.backends.mkldnn.is_available()
        and hasattr(th.ops.mkldnn, "_linear_pointwise")
        and th.ops.mkldnn._is_mkldnn_bf16_supported()
    )


def fast_bfloat16(device: th.device) -> tuple[bool, str]:
    """
    Whether this device multiplies bfloat16 matrices much faster than float32 ones. On a CPU that takes
    AMX tiles (Intel Sapphire Rapids and later): oneDNN's bfloat16 products run on them, several times faster
    than float32. AVX-512 BF16 alone only converts and dot-products pairs, so it stays float32. On CUDA, any device
    with bfloat16 support.

    :param device: the device the critic lives on
    :return: the answer, and the reason in words (shown at ``verbose=1``)
    """
    if device.type == "cuda":
        if th.cuda.is_bf16_supported():
            return True, f"{th.cuda.get_device_name(device)} supports bfloat16"
        return False, f"{th.cuda.get_device_name(device)} has no bfloat16 support"
    if device.type == "cpu":
        amx = getattr(th.cpu, "_is_amx_tile_supported", lambda: False)()
        if amx and fused_linear_relu_available(device):
            return True, "CPU with AMX"
        return False, "CPU without AMX"
    return False, f"no bfloat16 rule for device type {device.type!r}"


def resolve_precision(precision: str, device: th.device, relu_critic: bool = True) -> tuple[str, str]:
    """
    Turn ``target_precision`` into the precision that runs: ``"auto"`` picks ``"bfloat16"`` where
    :func:`fast_bfloat16` says it pays off and the critic is a ReLU network, and ``"float32"`` elsewhere; the
    other two stay as they are.

    :param precision: ``"auto"``, ``"float32"`` or ``"bfloat16"``
    :param device: the device the critic lives on
    :param relu_critic: whether the critic's activation is ReLU, the only one the bfloat16 path computes
    :return: the resolved precision, and why
    """
    if precision != "auto":
        return precision, "set explicitly"
    if not relu_critic:
        return "float32", "the bfloat16 path computes ReLU critics only"
    fast, reason = fast_bfloat16(device)
    return ("bfloat16" if fast else "float32"), reason


def first_layer_bf16(state_part: th.Tensor, action_part: th.Tensor) -> th.Tensor:
    """ReLU of the broadcast sum, cast to bfloat16: ``(B * N, H)``. Compiled, it is a single pass."""
    return F.relu(state_part.unsqueeze(1) + per_state(action_part)).to(th.bfloat16).flatten(0, 1)


def last_layer_fp32(hidden: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
    """The single-output layer in float32 from a bfloat16 input. Compiled, the cast fuses into the reduction."""
    return (hidden.float() * weight.squeeze(0)).sum(dim=-1) + bias
