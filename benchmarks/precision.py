"""target_precision="auto" against "float32": does the default lose return? A table from two record folders.

The runs come from :mod:`benchmarks.run`, the same grid twice, the second forcing the exact path::

    python -m benchmarks.run --algos sap --envs Hopper-v4 HalfCheetah-v4 --seeds 0 10 20 --budget 20000 \\
        --eval-freq 5000 --eval-episodes 10 -f benchmarks/results/precision/auto
    python -m benchmarks.run ... -f benchmarks/results/precision/float32 -params "target_precision:'float32'"

Usage: ``python -m benchmarks.precision [--folder benchmarks/results/precision]``. The bar: the mean of
"auto" over seeds lies within the float32 runs' seed spread, mean ± one standard deviation.
"""

import argparse
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, marked, provenance, shown, write_results
from benchmarks.records import Run, load_runs, n_particles


def summary(runs: list[Run]) -> tuple[list[float], float, float, float]:
    """:return: final return per seed, their mean and std, and the median steps/s"""
    finals = [run.final for run in runs]
    speed = float(np.median([run.record["steps_per_second"] for run in runs]))
    return finals, float(np.mean(finals)), float(np.std(finals)), speed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, default=RESULTS / "precision", help="holds auto/ and float32/")
    parser.add_argument("--out", type=Path, default=RESULTS / "precision.md")
    args = parser.parse_args(argv)
    groups = {name: load_runs(args.folder / name) for name in ("auto", "float32")}
    envs = sorted({env for group in groups.values() for _, env in group})
    table = [
        "| task | N | precision | final return per seed | mean | std | steps/s (median) | auto within float32's mean ± std |",
        "|---|---|---|---|---|---|---|---|",
    ]
    budgets = set()
    for env_id in envs:
        results = {}
        for name, group in groups.items():
            runs = group.get(("sap", env_id), [])
            if runs:
                results[name] = (runs, summary(runs))
                budgets |= {(run.record.get("n_timesteps"), run.record["seed"]) for run in runs}
        for name, (runs, (finals, mean, std, speed)) in results.items():
            verdict = ""
            if name == "auto" and "float32" in results:
                _, (_, mean32, std32, _) = results["float32"]
                verdict = "yes" if abs(mean - mean32) <= std32 else f"no (by {abs(mean - mean32) - std32:.0f})"
            seeds = ", ".join(f"{run.record['seed']}: {final:.0f}" for run, final in zip(runs, finals, strict=True))
            table.append(
                f"| {env_id} | {n_particles(runs[0])} | {name} | {seeds} | {mean:.0f} | {std:.0f} | {speed:.1f} | {verdict} |"
            )
    seeds = sorted({seed for _, seed in budgets})
    steps = sorted({steps for steps, _ in budgets if steps is not None})
    lines = [
        '# target_precision="auto" against "float32"',
        "",
        *provenance(
            f"Records: {shown(args.folder)}/{{auto,float32}} (python -m benchmarks.run, sap.yml's entries, learning_starts "
            f"capped at a tenth of the budget for both). Budget {steps} steps, seeds {seeds}; final return = mean of "
            "10 deterministic evaluation episodes at the end. Runs two side by side, one torch thread each, so "
            "steps/s are indicative only. On this machine (AMX) auto resolves to bfloat16."
        ),
        "",
        *marked("precision", table),
    ]
    write_results(args.out, lines)


if __name__ == "__main__":
    main()
