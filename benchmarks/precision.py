"""target_precision="auto" against "float32": does the default lose return? A table from two record folders.

The runs come from :mod:`benchmarks.run`, the same grid twice, the second forcing the exact path::

    python -m benchmarks.run --algos sap --envs Hopper-v4 HalfCheetah-v4 --seeds 0 10 20 --budget 20000 \\
        --eval-freq 5000 --eval-episodes 10 -f benchmarks/results/precision/auto
    python -m benchmarks.run ... -f benchmarks/results/precision/float32 -params "target_precision:'float32'"

At SAP's defaults (N = 8, alpha learned), 50k steps, where the auto runs are the default entry's own::

    python -m benchmarks.run --algos sap --envs HalfCheetah-v4 Hopper-v4 --seeds 0 10 20 --budget 50000 \\
        --eval-freq 5000 -f benchmarks/results/precision-defaults/float32 -params "target_precision:'float32'"
    python -m benchmarks.precision --folder benchmarks/results/precision-defaults --section precision-defaults \\
        --auto-folder benchmarks/results/defaults/ent_coef-auto --heading "## The defaults (N = 8, alpha learned), 50k steps"

Usage: ``python -m benchmarks.precision [--folder benchmarks/results/precision] [--section precision]``. Each folder
is one section of ``precision.md``. The bar: the mean of "auto" over seeds lies within the float32 runs' seed
spread, mean ± one standard deviation.
"""

import argparse
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, provenance, shown, write_results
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
    parser.add_argument("--auto-folder", type=Path, default=None, help="the auto runs, if not in --folder's auto/")
    parser.add_argument("--section", default="precision", help="the section of --out that these records make")
    parser.add_argument("--heading", default=None, help="the heading before a new section")
    args = parser.parse_args(argv)
    folders = {"auto": args.auto_folder or args.folder / "auto", "float32": args.folder / "float32"}
    groups = {name: load_runs(folder) for name, folder in folders.items()}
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
                side = "above" if mean > mean32 else "below"
                verdict = "yes" if abs(mean - mean32) <= std32 else f"no: {abs(mean - mean32) - std32:.0f} {side} it"
            seeds = ", ".join(f"{run.record['seed']}: {final:.0f}" for run, final in zip(runs, finals, strict=True))
            table.append(
                f"| {env_id} | {n_particles(runs[0])} | {name} | {seeds} | {mean:.0f} | {std:.0f} | {speed:.1f} | {verdict} |"
            )
    seeds = sorted({seed for _, seed in budgets})
    steps = sorted({steps for steps, _ in budgets if steps is not None})
    lines = [
        *provenance(
            f"Records: {shown(folders['auto'])} and {shown(folders['float32'])} (python -m benchmarks.run, the same config "
            "for both but "
            f"target_precision, learning_starts capped at a tenth of the budget). Budget {steps} steps, seeds {seeds}; "
            "final return = mean of 10 deterministic evaluation episodes at the end. Runs two side by side, one torch "
            "thread each, so steps/s are indicative only. On this machine (AMX) auto resolves to bfloat16."
        ),
        "",
        *table,
    ]
    write_results(
        args.out, lines, section=args.section, title='target_precision="auto" against "float32"', heading=args.heading
    )


if __name__ == "__main__":
    main()
