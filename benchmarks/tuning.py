"""The rl-zoo3 optuna study of SAP at a short budget: a table of its trials, from the study's journal file.

The study is rl-zoo3's own optimizer with ``sb3_sap.zoo.sample_sap_params``; its journal file is committed, so
that a later session adds trials to it (the same command again) instead of starting over::

    python -m rl_zoo3.train --algo sap --env HalfCheetah-v4 -n 30000 -optimize --n-trials 40 --sampler tpe \\
        --pruner median --n-startup-trials 5 --n-evaluations 3 --eval-episodes 5 --num-threads 1 \\
        --storage benchmarks/results/tuning/sap-HalfCheetah-v4-30k.log --study-name sap-HalfCheetah-v4-30k \\
        -params learning_starts:3000 -f logs --no-optim-plots --seed 1 --device cpu

Usage: ``python -m benchmarks.tuning [--journal ...] [--study-name ...]``. Each trial's value is rl-zoo3's: the
mean return of its last deterministic evaluation (5 episodes), from one unseeded run. Its minutes are wall time,
evaluations included, with another study worker or run on the second core.
"""

import argparse
from pathlib import Path

import optuna

from benchmarks.common import RESULTS, provenance, shown, write_results
from sb3_sap.zoo import convert_sap_params

STUDY = "sap-HalfCheetah-v4-30k"
JOURNAL = RESULTS / "tuning" / f"{STUDY}.log"
SHOWN = 10  # the best trials in the table


def load_study(journal: Path, study_name: str) -> optuna.Study:
    """:return: the study kept in a journal file"""
    storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(journal)))
    return optuna.load_study(study_name=study_name, storage=storage)


def described(params: dict) -> str:
    """:return: a trial's parameters as SAP's keyword arguments, in a table cell"""
    kwargs = convert_sap_params(params)
    net_arch = kwargs.pop("policy_kwargs")["net_arch"]
    cells = [f"{key} {value:.3g}" if isinstance(value, float) else f"{key} {value}" for key, value in sorted(kwargs.items())]
    return ", ".join([*cells, f"net_arch {net_arch}"])


def table(study: optuna.Study) -> list[str]:
    """:return: the counts of trials by state, and the best finished trials"""
    trials = study.get_trials(deepcopy=False)
    counts = {state.name.lower(): sum(trial.state == state for trial in trials) for state in optuna.trial.TrialState}
    finished = sorted((t for t in trials if t.state == optuna.trial.TrialState.COMPLETE), key=lambda t: -float(t.value or 0))
    lines = [
        "Trials: " + ", ".join(f"{count} {state}" for state, count in counts.items() if count),
        "",
        "| trial | value | evaluations | minutes | parameters (SAP's keyword arguments) |",
        "|---|---|---|---|---|",
    ]
    for trial in finished[:SHOWN]:
        curve = " ".join(f"{value:.0f}" for _, value in sorted(trial.intermediate_values.items()))
        assert trial.datetime_start is not None and trial.datetime_complete is not None, "a complete trial has both"
        minutes = (trial.datetime_complete - trial.datetime_start).total_seconds() / 60
        lines.append(f"| {trial.number} | {trial.value:.0f} | {curve} | {minutes:.0f} | {described(trial.params)} |")
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--journal", type=Path, default=JOURNAL)
    parser.add_argument("--study-name", default=STUDY)
    parser.add_argument("--out", type=Path, default=RESULTS / "tuning.md")
    args = parser.parse_args(argv)
    study = load_study(args.journal, args.study_name)
    extra = (
        f"Study `{args.study_name}` in `{shown(args.journal)}` (the study command is in `benchmarks/tuning.py`). "
        "Value: the last deterministic evaluation's mean over 5 episodes, one unseeded run per trial."
    )
    lines = [*provenance(extra), "", *table(study)]
    write_results(args.out, lines, section=args.study_name, title="SAP's rl-zoo3 optuna studies")
    print(args.out.read_text())


if __name__ == "__main__":
    main()
