"""Fig. 3a/b's N = 128 and d_min: how much of N = 128's deficit comes from the d_min it keeps from N = 8's entry.

The Fig. 3a/b variants change ``n_particles`` alone, so N = 128 keeps the d_min that sap.yml's HalfCheetah-v4 entry
tuned for N = 8. This diagnosis reruns N = 128 with the authors' HalfCheetah min_d (0.3, compared with the squared
distance, so d_min 0.548), in a folder that :mod:`benchmarks.report` does not read::

    python -m benchmarks.run --algos sap --variants n128 --envs HalfCheetah-v4 --seeds 0 --budget 50000 \\
        --eval-freq 5000 --workers 1 -f benchmarks/results/particles/n128-d_min-0.548 -params d_min:0.548

and writes ``benchmarks/results/particles.md`` from those records and the Fig. 3a/b ones:
``python -m benchmarks.particles``.
"""

import argparse
from pathlib import Path

import numpy as np
import torch as th

from benchmarks.common import RESULTS, provenance, shown, write_results
from benchmarks.records import Run, load_runs
from sb3_sap.hyperparams import load_hyperparams
from sb3_sap.sap.particles import ActionParticles

ENV_ID = "HalfCheetah-v4"
ACTION_DIM = 6
FOLDER = "sap-n128"
DIAGNOSIS = RESULTS / "particles" / "n128-d_min-0.548"
AUTHORS_D_MIN = 0.548


def redrawn_from_uniform(n_particles: int, d_min: float, draws: int = 200, seed: int = 0) -> float:
    """
    :return: how many of ``n_particles`` uniform means one random resampling redraws, averaged over ``draws`` sets:
        what the churn would be if the particle update never moved a mean
    """
    th.manual_seed(seed)
    counts = []
    for _ in range(draws):
        particles = ActionParticles(n_particles, ACTION_DIM, sigma_max=0.1)
        counts.append(int(particles.resample_("random", d_min)))
    return float(np.mean(counts))


def row(d_min_label: str, run: Run) -> str:
    progress = run.progress()
    assert progress is not None, f"{run.path} has no progress.csv"
    redrawn = progress["train/n_resampled"].mean()
    distance = progress["train/particle_mean_distance"].dropna().iloc[-1]
    return (
        f"| {d_min_label} | {run.record['seed']} | {run.final:.0f} | {run.returns.max():.0f} | {redrawn:.1f} | "
        f"{distance:.2f} | {run.record['steps_per_second']:.0f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--records", type=Path, default=RESULTS / "records", help="the Fig. 3a/b records")
    parser.add_argument("--diagnosis", type=Path, default=DIAGNOSIS, help="the records made with the authors' d_min")
    parser.add_argument("--out", type=Path, default=RESULTS / "particles.md")
    args = parser.parse_args()

    entry_d_min = float(load_hyperparams(ENV_ID)["d_min"])
    runs = {
        f"{entry_d_min} (sap.yml's entry; the Fig. 3a/b runs)": load_runs(args.records).get((FOLDER, ENV_ID), []),
        f"{AUTHORS_D_MIN} (the authors' min_d 0.3, squared)": load_runs(args.diagnosis).get((FOLDER, ENV_ID), []),
    }
    uniform = {d_min: redrawn_from_uniform(128, d_min) for d_min in (entry_d_min, AUTHORS_D_MIN)}
    lines = [
        *provenance(
            f"Records: `{shown(args.records)}/{FOLDER}` and `{shown(args.diagnosis)}/{FOLDER}`, {ENV_ID}, runs of 50,000 "
            "steps, evaluation every 5,000 steps (10 episodes), `learning_starts` 10,000 -> 5,000 (the budget rule)."
        ),
        "",
        "| d_min | seed | final return | best evaluation | means redrawn per update | final mean distance | steps/s |",
        "|---|---|---|---|---|---|---|",
        *(row(label, run) for label, group in runs.items() for run in group),
        "",
        "Means redrawn per update: the mean of `train/n_resampled` over the run. One random resampling of 128 uniform "
        f"means (SAP's own `resample_`, 200 draws) redraws {uniform[entry_d_min]:.1f} of them at d_min {entry_d_min} "
        f"and {uniform[AUTHORS_D_MIN]:.1f} at {AUTHORS_D_MIN}.",
    ]
    write_results(args.out, lines, section="n128-d_min", title="Fig. 3a/b's N = 128 and d_min")


if __name__ == "__main__":
    main()
