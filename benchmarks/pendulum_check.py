"""Seeded Pendulum-v1 check of hyperparams/sap.yml: SAP against its fixed-particle ablation.

Usage: ``python -m benchmarks.pendulum_check [--seeds 0 1 2] [--out benchmarks/results/pendulum.md]``
Each run trains with sap.yml's Pendulum-v1 entry and reports the mean deterministic return over 10
evaluation episodes. The "fixed" rows use the same values with ``particle_update="none"`` and
``resampling="none"`` (the "Fixed particles" variant of the paper's Fig. 2).
"""

import argparse
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, marked, provenance, write_results
from sb3_sap.evaluation import EVAL_SEED_OFFSET, EvaluationResult, sap_hyperparams, train_and_evaluate

VARIANTS = {"SAP": {}, "fixed": {"particle_update": "none", "resampling": "none"}}


def run(variant: str, seed: int) -> EvaluationResult:
    params, n_timesteps = sap_hyperparams("Pendulum-v1", **VARIANTS[variant])
    return train_and_evaluate("Pendulum-v1", params, n_timesteps, seed=seed, n_eval_episodes=10)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, default=RESULTS / "pendulum.md")
    args = parser.parse_args()
    table = [
        "| variant | " + " | ".join(f"seed {s}" for s in args.seeds) + " | mean | train time (s) |",
        "|---|" + "---|" * (len(args.seeds) + 2),
    ]
    for variant in VARIANTS:
        results = [run(variant, seed) for seed in args.seeds]
        returns = [r.mean_return for r in results]
        table.append(
            f"| {variant} | " + " | ".join(f"{r:.1f}" for r in returns) + f" | {np.mean(returns):.1f} | "
            f"{np.mean([r.train_seconds for r in results]):.0f} |"
        )
        print(table[-1], flush=True)
    lines = [
        "# Pendulum-v1: SAP with hyperparams/sap.yml, against fixed particles",
        "",
        *provenance(
            "Budget: sap.yml's n_timesteps; return: mean of 10 deterministic evaluation episodes "
            f"(eval seed = seed + {EVAL_SEED_OFFSET})."
        ),
        "",
        *marked("pendulum", table),
    ]
    write_results(args.out, lines)


if __name__ == "__main__":
    main()
