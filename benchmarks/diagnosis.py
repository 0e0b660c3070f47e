"""Issue 8's diagnosis: what holds SAP back at short budgets. A table from the diagnostic runs' records.

Each configuration is a folder of :mod:`benchmarks.run` records, named for what it changes::

    python -m benchmarks.run --algos sap --envs HalfCheetah-v4 --seeds 0 --budget 30000 --eval-freq 5000 \\
        -f benchmarks/results/diagnosis/<name> -params learning_rate:3e-4 ...

Usage: ``python -m benchmarks.diagnosis [--folder benchmarks/results/diagnosis]``. For each run the table shows the
evaluations over training and, from SB3's csv log, the diagnostics at the last particle step: the mean Q, the
acting policy's entropy (also as ``exp(H)``, the number of particles it effectively picks from), the fraction of
means on the box's surface and their RMS, and the training episodes' return.
"""

import argparse
import math
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, provenance, shown, write_results
from benchmarks.records import Run, load_runs
from sb3_sap.hyperparams import load_hyperparams, parse_policy_kwargs

# sap.yml keeps the authors' HalfCheetah settings (SAP's PAPER_HYPERPARAMS) on its Ant-v4 entry.
AUTHORS_ENTRY = "Ant-v4"
COLUMNS = ("train/q_mean", "train/policy_entropy", "train/particle_on_bound", "train/particle_mean_rms", "rollout/ep_rew_mean")


def last_values(run: Run) -> dict[str, float]:
    """:return: the last logged value of each of ``COLUMNS`` (NaN where the run did not log it)"""
    progress = run.progress()
    values = {}
    for column in COLUMNS:
        series = progress[column].dropna() if progress is not None and column in progress else []
        values[column] = float(series.iloc[-1]) if len(series) else math.nan
    return values


def changes(run: Run) -> str:
    """:return: where the run's config differs from the authors' HalfCheetah settings (the warm-up aside)"""
    ignored = ("n_timesteps", "learning_starts")
    authors = {key: value for key, value in load_hyperparams(AUTHORS_ENTRY).items() if key not in ignored}
    config = parse_policy_kwargs({key: value for key, value in run.record.get("config", {}).items() if key not in ignored})
    differing = {key: value for key, value in config.items() if authors.get(key) != value}
    return ", ".join(f"{key} {value}" for key, value in sorted(differing.items())) or "(the authors' settings)"


def table(folder: Path) -> list[str]:
    """:return: the Markdown table of every configuration under ``folder``"""
    lines = [
        "| configuration | changes to the authors' HalfCheetah settings | task | seed | evaluations (every 5k steps) | final "
        "| Q mean | entropy (exp H) | on surface | mean RMS | training return | steps/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = []
    for config in sorted(path for path in folder.iterdir() if path.is_dir()):
        for (_, env_id), runs in load_runs(config).items():
            for run in runs:
                rows.append((run.final, config.name, env_id, run))
    for final, name, env_id, run in sorted(rows, key=lambda row: (row[2], row[0])):
        values = last_values(run)
        entropy = values["train/policy_entropy"]
        curve = " ".join(f"{value:.0f}" for value in run.returns)
        lines.append(
            f"| {name} | {changes(run)} | {env_id} | {run.record['seed']} | {curve} | {final:.0f} "
            f"| {values['train/q_mean']:.1f} | {entropy:.2f} ({np.exp(entropy):.0f}) "
            f"| {values['train/particle_on_bound']:.2f} | {values['train/particle_mean_rms']:.2f} "
            f"| {values['rollout/ep_rew_mean']:.0f} | {run.record['steps_per_second']:.0f} |"
        )
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, default=RESULTS / "diagnosis")
    parser.add_argument("--out", type=Path, default=RESULTS / "diagnosis.md")
    args = parser.parse_args(argv)
    extra = (
        f"Records: `{shown(args.folder)}/<configuration>`. Deterministic evaluation, 10 episodes; `learning_starts` "
        "capped at a tenth of the budget. Single seeds: SB3 SAC's own seeds 0 and 10 differ by 760 at 30k steps."
    )
    # Only the marked section is rewritten: the findings written around it stay.
    lines = [*provenance(extra), "", *table(args.folder)]
    write_results(args.out, lines, section="diagnosis", title="Issue 8: what holds SAP back at short budgets")
    print(args.out.read_text())


if __name__ == "__main__":
    main()
