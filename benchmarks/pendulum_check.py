"""Seeded Pendulum-v1 check of hyperparams/sap.yml: SAP against its fixed-particle ablation.

Usage: ``python benchmarks/pendulum_check.py [--seeds 0 1 2] [--out benchmarks/results/pendulum.md]``
Each run trains with sap.yml's Pendulum-v1 entry and reports the mean deterministic return over 10
evaluation episodes. The "fixed" rows use the same values with ``particle_update="none"`` and
``resampling="none"`` (the "Fixed particles" variant of the paper's Fig. 2).
"""

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_sap import SAP
from sb3_sap.hyperparams import load_hyperparams

VARIANTS = {"SAP": {}, "fixed": {"particle_update": "none", "resampling": "none"}}


def run(variant: str, seed: int) -> tuple[float, float]:
    params = load_hyperparams("Pendulum-v1")
    n_timesteps = params.pop("n_timesteps")
    model = SAP(env=make_vec_env("Pendulum-v1", seed=seed), seed=seed, device="cpu", **params, **VARIANTS[variant])
    start = time.perf_counter()
    model.learn(n_timesteps)
    elapsed = time.perf_counter() - start
    mean_return, _ = evaluate_policy(model, make_vec_env("Pendulum-v1", seed=seed + 1000), n_eval_episodes=10)
    return float(mean_return), elapsed


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/pendulum.md"))
    args = parser.parse_args()
    lines = [
        "# Pendulum-v1: SAP with hyperparams/sap.yml, against fixed particles",
        "",
        f"Command: `python {' '.join(sys.argv)}`  ",
        f"Machine: {platform.processor() or platform.machine()}, {th.get_num_threads()} torch threads, "
        f"torch {th.__version__}, Python {platform.python_version()}  ",
        "Budget: sap.yml's n_timesteps; return: mean of 10 deterministic evaluation episodes (eval seed = seed + 1000).",
        "",
        "| variant | " + " | ".join(f"seed {s}" for s in args.seeds) + " | mean | train time (s) |",
        "|---|" + "---|" * (len(args.seeds) + 2),
    ]
    for variant in VARIANTS:
        results = [run(variant, seed) for seed in args.seeds]
        returns = [r for r, _ in results]
        lines.append(
            f"| {variant} | " + " | ".join(f"{r:.1f}" for r in returns) + f" | {np.mean(returns):.1f} | "
            f"{np.mean([t for _, t in results]):.0f} |"
        )
        print(lines[-1], flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
