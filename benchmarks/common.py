"""Shared helpers of the benchmark scripts: the machine description and the peers' rl-zoo3 settings."""

import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml

from sb3_sap.hyperparams import parse_policy_kwargs


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines() if line.startswith("model name")]
        flags = next((line for line in cpuinfo.read_text().splitlines() if line.startswith("flags")), "")
        amx = " (AMX)" if "amx_bf16" in flags else ""
        cpu = f"{names[0] if names else cpu}{amx}, {len(names)} logical CPUs"
    return (
        f"{cpu}; torch {th.__version__}, {th.get_num_threads()} intra-op threads; "
        f"Python {platform.python_version()}; numpy {np.__version__}"
    )


def command_line() -> str:
    return "python " + " ".join(sys.argv)


def zoo_hyperparams(algo: str, env_id: str) -> dict[str, Any]:
    """rl-zoo3's own entry for ``algo`` on ``env_id``, turned into keyword arguments of the SB3 class."""
    import rl_zoo3
    from stable_baselines3.common.noise import NormalActionNoise

    path = Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
    params = dict(yaml.safe_load(path.read_text())[env_id])
    params.pop("n_timesteps", None)
    policy = params.pop("policy")
    parse_policy_kwargs(params)
    noise_type, noise_std = params.pop("noise_type", None), params.pop("noise_std", None)
    if noise_type == "normal":
        # HalfCheetah's action space has 6 dimensions.
        params["action_noise"] = NormalActionNoise(np.zeros(6), noise_std * np.ones(6))
    return {"policy": policy, **params}
