"""ent_coef="auto" against the authors' fixed grid of alpha, and the choice of target_entropy's default.

Usage: ``python -m benchmarks.ent_coef_auto [--seeds 0 1 2] [--workers 2]``

Every run uses sap.yml's Pendulum-v1 entry (N = 16, 10k steps; on InvertedPendulum-v4 too) and changes only
ent_coef / target_entropy. The return is the mean of 10 deterministic evaluation episodes (eval seed =
seed + 1000). Part 1 picks the default fraction of log N for target_entropy="auto"; part 2 compares
ent_coef="auto" at that default with each alpha of the authors' grid {0.5, 0.1, 0.01}.
"""

import argparse
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch as th

from benchmarks.common import RESULTS, marked, provenance, write_results
from sb3_sap.evaluation import sap_hyperparams, train_and_evaluate
from sb3_sap.sap.sap import TARGET_ENTROPY_FRACTION

FRACTIONS = (0.25, 0.5, 0.75)
GRID = (0.5, 0.1, 0.01)
TASKS = ("Pendulum-v1", "InvertedPendulum-v4")


def run(task: str, ent_coef: float | str, fraction: float | None, seed: int) -> float:
    th.set_num_threads(1)
    params, n_timesteps = sap_hyperparams("Pendulum-v1", ent_coef=ent_coef)
    if fraction is not None:
        params["target_entropy"] = fraction * math.log(params["n_particles"])
    return train_and_evaluate(task, params, n_timesteps, seed=seed, n_eval_episodes=10).mean_return


def row(label: str, returns: list[float]) -> str:
    return f"| {label} | {', '.join(f'{r:.0f}' for r in returns)} | {np.mean(returns):.0f} | {np.std(returns):.0f} |"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), help="tasks of part 2")
    parser.add_argument("--no-fraction-sweep", action="store_true", help="skip part 1")
    parser.add_argument("--out", type=Path, default=RESULTS / "ent_coef_auto.md")
    args = parser.parse_args()

    jobs = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for fraction in () if args.no_fraction_sweep else FRACTIONS:
            for seed in args.seeds:
                jobs[("fraction", fraction, seed)] = pool.submit(run, "Pendulum-v1", "auto", fraction, seed)
        for task in args.tasks:
            for seed in args.seeds:
                jobs[(task, "auto", seed)] = pool.submit(run, task, "auto", None, seed)
                for alpha in GRID:
                    jobs[(task, alpha, seed)] = pool.submit(run, task, alpha, None, seed)
        results = {key: job.result() for key, job in jobs.items()}

    header = ["| setting | return per seed | mean | std |", "|---|---|---|---|"]
    lines = [
        '# ent_coef="auto" against the authors\' grid of alpha',
        "",
        *provenance(
            f"1 thread per run; budget: sap.yml's Pendulum-v1 entry (N = 16, 10k steps) on each task; seeds {args.seeds}; "
            "mean of 10 deterministic evaluation episodes."
        ),
        "",
    ]
    if not args.no_fraction_sweep:
        lines += [
            '## 1. Default of target_entropy: a fraction of log N (Pendulum-v1, ent_coef="auto")',
            "",
            *marked(
                "ent-coef-fraction",
                [*header, *[row(f"{f} log N", [results[("fraction", f, s)] for s in args.seeds]) for f in FRACTIONS]],
            ),
            "",
            f"Chosen default: TARGET_ENTROPY_FRACTION = {TARGET_ENTROPY_FRACTION}.",
        ]
    for task in args.tasks:
        table = [*header, row(f"auto ({TARGET_ENTROPY_FRACTION} log N)", [results[(task, "auto", s)] for s in args.seeds])]
        table += [row(f"alpha = {alpha}", [results[(task, alpha, s)] for s in args.seeds]) for alpha in GRID]
        lines += ["", f"## 2. {task}: auto against fixed alpha", "", *marked(f"ent-coef-{task}", table)]
    write_results(args.out, lines)


if __name__ == "__main__":
    main()
