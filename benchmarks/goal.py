"""Issue 8's goal: SAP's mean deterministic return at a short budget against SB3 SAC's, per task and seed.

Both come from :mod:`benchmarks.run` records made with the same budget and the same ``learning_starts`` rule; SAP
takes ``hyperparams/sap.yml`` and SAC rl-zoo3's settings::

    python -m benchmarks.run --algos sap sac --envs HalfCheetah-v4 Hopper-v4 Swimmer-v4 Walker2d-v4 \\
        --seeds 0 10 20 --budget 50000 --eval-freq 5000

and at 100k steps on HalfCheetah-v4, in a folder of its own (a folder holds one run per task and seed)::

    python -m benchmarks.run --algos sap sac --envs HalfCheetah-v4 --seeds 0 10 20 --budget 100000 \\
        --eval-freq 5000 -f benchmarks/results/records-100k
    python -m benchmarks.goal --folder benchmarks/results/records-100k --budget 100000 --envs HalfCheetah-v4

Usage: ``python -m benchmarks.goal [--folder benchmarks/results/records] [--budget 50000]``. The bar: SAP's mean over
seeds is at least ``RATIO`` times SAC's. A ratio of two means only says something where SAC's mean is positive; the
table also gives the difference, and the normalised scores ``(score - random) / (SAC - random)`` where the
random policy's runs exist.
"""

import argparse
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, provenance, shown, write_results
from benchmarks.records import Run, load_runs, random_score
from sb3_sap.hyperparams import load_hyperparams

RATIO = 0.9
# The three tasks, and Walker2d-v4: a task that sap.yml's default entry was not tuned on.
ENVS = ("HalfCheetah-v4", "Hopper-v4", "Swimmer-v4", "Walker2d-v4")
# The optuna study behind sap.yml's default entry ran on HalfCheetah-v4 alone (benchmarks/tuning.py), and its
# alpha learned ("auto") was chosen on Swimmer-v4 (benchmarks/results/swimmer.md); on every other task, the
# entry's values are untuned.
TUNED_ON = {"HalfCheetah-v4": "tuned on this task", "Swimmer-v4": "default entry, its alpha rule chosen on this task"}


def entry_kind(env_id: str) -> str:
    """:return: where SAP's values for the task come from, in words"""
    if env_id in TUNED_ON:
        return TUNED_ON[env_id]
    if load_hyperparams(env_id) == load_hyperparams("default"):
        return "default entry, not tuned on this task"
    return "its own entry"


def at_budget(runs: list[Run], budget: int) -> list[Run]:
    """:return: the runs made with exactly this budget"""
    return [run for run in runs if run.record.get("n_timesteps") == budget]


def finals(runs: list[Run]) -> dict[int, float]:
    """:return: the final return of each seed's run"""
    return {run.record["seed"]: run.final for run in runs}


def table(
    folder: Path,
    budget: int,
    sap_folder: str = "sap",
    envs: tuple[str, ...] = ENVS,
    sac_records: Path | None = None,
    label: str | None = None,
) -> list[str]:
    """
    :param folder: the records of SAP's runs
    :param budget: the runs' training steps
    :param sap_folder: SAP's algorithm folder in them
    :param envs: the tasks, one row each
    :param sac_records: the records of SAC's and the random policy's runs (default: ``folder``)
    :param label: what the "SAP's values" column says (default: where sap.yml's values for the task come from)
    :return: the Markdown table, one row per task, and what is missing
    """
    groups = load_runs(folder)
    if sac_records is not None:
        groups = {**load_runs(sac_records), **{key: runs for key, runs in groups.items() if key[0] == sap_folder}}
    lines = [
        "| task | SAP's values | SAC per seed | SAP per seed | SAC mean | SAP mean | SAP - SAC | SAP / SAC "
        f"| normalised SAP | at least {RATIO}x |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    missing = []
    for env_id in envs:
        sap_runs = at_budget(groups.get((sap_folder, env_id), []), budget)
        sac, sap = finals(at_budget(groups.get(("sac", env_id), []), budget)), finals(sap_runs)
        if not sac or not sap:
            missing.append(f"{env_id}: " + ", ".join(name for name, runs in (("SAC", sac), ("SAP", sap)) if not runs))
            continue
        sac_mean, sap_mean = float(np.mean(list(sac.values()))), float(np.mean(list(sap.values())))
        ratio = f"{sap_mean / sac_mean:.2f}" if sac_mean > 0 else "n/a (SAC's mean <= 0)"
        random = random_score(groups, env_id)
        normalised = f"{(sap_mean - random) / (sac_mean - random):.2f}" if random is not None and sac_mean != random else "n/a"
        verdict = "yes" if sac_mean > 0 and sap_mean >= RATIO * sac_mean else "no"
        per_seed = [", ".join(f"{seed}: {value:.0f}" for seed, value in sorted(runs.items())) for runs in (sac, sap)]
        overrides = sorted({f"{key}={value!r}" for run in sap_runs for key, value in run.record["hyperparams"].items()})
        values = label or entry_kind(env_id) + (f", with {', '.join(overrides)}" if overrides else "")
        lines.append(
            f"| {env_id} | {values} | {per_seed[0]} | {per_seed[1]} | {sac_mean:.0f} | {sap_mean:.0f} "
            f"| {sap_mean - sac_mean:+.0f} | {ratio} | {normalised} | {verdict} |"
        )
    if missing:
        lines += ["", f"Missing at {budget} steps: " + "; ".join(missing) + "."]
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, default=RESULTS / "records")
    parser.add_argument("--budget", type=int, default=50_000)
    parser.add_argument("--sap-folder", default="sap", help="SAP's folder in the records (a variant's, say)")
    parser.add_argument("--envs", nargs="+", default=list(ENVS))
    parser.add_argument("--sac-records", type=Path, default=None, help="SAC's records, if not in --folder")
    parser.add_argument("--label", default=None, help='the "SAP\'s values" column (default: from sap.yml)')
    parser.add_argument("--section", default=None, help="the results section's name (default: <sap-folder>-<budget>)")
    parser.add_argument("--out", type=Path, default=RESULTS / "goal.md")
    args = parser.parse_args(argv)
    sac_records = "" if args.sac_records is None else f" (SAC's and the random policy's: `{shown(args.sac_records)}`)"
    extra = (
        f"Records: `{shown(args.folder)}`{sac_records}, runs of {args.budget} steps; final return = the last "
        "evaluation's mean over its deterministic episodes; `learning_starts` capped at a tenth of the budget for both."
    )
    extra += (
        " SAP's values: sap.yml's entry for the task, with the command's -params if any (the column says which). The "
        "entries of these tasks are SAP's defaults, tuned on HalfCheetah-v4 alone, with their alpha rule (learned) "
        "chosen on Swimmer-v4."
    )
    lines = [
        *provenance(extra),
        "",
        *table(args.folder, args.budget, args.sap_folder, tuple(args.envs), args.sac_records, args.label),
    ]
    section = args.section or f"{args.sap_folder}-{args.budget}"
    write_results(args.out, lines, section=section, title="SAP against SB3 SAC at short budgets")
    print(args.out.read_text())


if __name__ == "__main__":
    main()
