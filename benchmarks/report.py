"""The one report stage: every table of ``benchmarks/results`` from the committed records, as ``specs.TABLES`` says.

Usage: ``python -m benchmarks all`` (or ``python -m benchmarks.report``) rewrites every table's section and the
figures; ``python -m benchmarks all --check`` rewrites them into a copy and fails where a committed file differs.
``python -m benchmarks.report --study <study> --out <folder>`` writes the report alone (``README.md`` and its
figures) from another study's tables. Nothing is trained: what the study lacks, the report lists.
"""

import argparse
import inspect
import shutil
import tempfile
from pathlib import Path

import numpy as np

from benchmarks import tables
from benchmarks.common import REGENERATE, RESULTS, marked, shown, write_section
from benchmarks.figures import Groups, aggregate, figures
from benchmarks.protocol import BASELINES, BUDGET_RULE, PROTOCOL
from benchmarks.records import budget_rule, describe, label, load_runs, missing
from benchmarks.specs import TABLES, Table
from benchmarks.study import study_folder


def table(groups: Groups, folders: list[str], envs: list[str]) -> list[str]:
    """:return: final return (mean ± std over seeds), steps/s and parameters of each folder on each task"""
    rows = [
        "| task | algorithm | final return (mean ± std) | seeds | steps/s | parameters | changed by the budget rule |",
        "|---|---|---|---|---|---|---|",
    ]
    for env_id in envs:
        for folder in folders:
            runs = groups.get((folder, env_id))
            if not runs:
                continue
            finals = [run.final for run in runs]
            rates = [run.record["steps_per_second"] for run in runs if "steps_per_second" in run.record]
            size = runs[0].record["parameters"].get("total")
            # The random policy trains nothing: no rate, no parameters, no warm-up to cap.
            trained = f"{np.mean(rates):.0f} | {f'{size:,}' if size else '-'} | {budget_rule(runs)}" if rates else "- | - | -"
            rows.append(
                f"| {env_id} | {label(folder)} | {np.mean(finals):.1f} ± {np.std(finals):.1f} | {len(runs)} | {trained} |"
            )
    return rows


def benchmark(records: str | Path, out: Path, reps: int = 10_000) -> list[str]:
    """
    The report: the main table, the SAP variants, rliable's aggregate, the paper's figures and what is missing.

    :param records: the study: a folder name under ``benchmarks/results``, or a path
    :param out: the folder of the report, where its ``figures/`` go
    :param reps: bootstrap samples of rliable's intervals
    :return: the lines of the report
    """
    log_folder = study_folder(records)
    groups = load_runs(log_folder)
    envs = sorted({env for _, env in groups}, key=lambda env: (env not in PROTOCOL, env))
    all_runs = [run for runs in groups.values() for run in runs]
    variants = sorted(folder for folder, _ in groups if folder.startswith("sap-"))
    lines = [
        "# Benchmark: SAP against SB3's and sb3-contrib's algorithms, with rl-zoo3's settings",
        "",
        f"Made by `{REGENERATE}` from the tables of `{shown(log_folder)}` (`runs.csv`, `evaluations.csv`).",
        "",
        "Final return: the mean over evaluation episodes of each run's last evaluation (rl-zoo3's EvalCallback, "
        "deterministic actions), then mean ± std over seeds. steps/s: training steps per second of wall time, "
        "evaluations excluded, one torch thread per run. Parameters: trained parameters, target networks not counted "
        f"(`benchmarks/results/package`). {BUDGET_RULE}; the last column says what that changed.",
        "",
    ]
    if not all_runs:
        empty = [f"Missing: no finished runs in `{shown(log_folder)}`. Run `python -m benchmarks.run --study` first."]
        lines += ["## Main table", "", *marked("main-table", empty), "", "## Aggregate (rliable)", ""]
        lines += [*marked("aggregate", empty), ""]
    else:
        # Each record's steps/s is its own run's, made two side by side on a shared VM whose speed changes by up to
        # 4x between phases: it does not compare algorithms, the one-process measurement of the speed study does.
        caveat = (
            "steps/s: each run's own, two runs side by side, at whatever speed this shared VM had then (it changes by "
            "up to 4x): not a comparison of speeds, which `benchmarks/results/speed` makes in one process."
        )
        main = [describe(all_runs), "", *table(groups, ["sap", *BASELINES, "random"], envs), "", caveat]
        lines += ["## Main table", "", *marked("main-table", main), ""]
        if variants:
            lines += ["## SAP variants", "", *table(groups, ["sap", *variants], envs), ""]
        lines += ["## Aggregate (rliable)", "", *marked("aggregate", aggregate(groups, envs, out, reps)), ""]
        lines += ["## Figures", "", *figures(groups, envs, out)]
    gaps = missing(groups)
    return [*lines, "## Missing from the short protocol", "", *(gaps or ["Nothing: every run of the protocol has a record."])]


def write_table(spec: Table, out: Path, reps: int) -> None:
    """Write one spec's section (or, for the report, its whole file) under ``out``."""
    path = out / spec.file
    if spec.kind == "benchmark":
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(benchmark(spec.options["records"], path.parent, reps)) + "\n")
        return
    # A kind is the function of benchmarks.tables of that name; one that draws a figure is told where.
    kind = getattr(tables, spec.kind)
    lines = kind(**spec.options, **({"out": out} if "out" in inspect.signature(kind).parameters else {}))
    write_section(path, spec.section, [*lines, *(["", spec.note] if spec.note else [])])


def regenerate(out: Path = RESULTS, reps: int = 10_000) -> list[Path]:
    """
    Write every table of ``TABLES`` from the committed records.

    :param out: where the results files go (the committed ones: ``benchmarks/results``); a file already there keeps
        its text outside the sections
    :param reps: bootstrap samples of rliable's intervals
    :return: the results files written
    """
    for spec in TABLES:
        write_table(spec, out, reps)
        print(f"{shown(out / spec.file)}: {spec.section or 'the report'}", flush=True)
    return sorted({out / spec.file for spec in TABLES})


def differences(reps: int = 10_000) -> list[str]:
    """:return: the committed results files (tables and figures) that differ from what :func:`regenerate` writes"""
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "results"
        shutil.copytree(RESULTS, copy, ignore=shutil.ignore_patterns("*.png"))
        written = [*regenerate(copy, reps), *sorted(copy.rglob("*.png"))]
        committed = [*(RESULTS / path.relative_to(copy) for path in written), *RESULTS.rglob("*.png")]
        pairs = {path: copy / path.relative_to(RESULTS) for path in committed}
        return sorted(
            shown(path)
            for path, new in pairs.items()
            if not (path.exists() and new.exists()) or new.read_bytes() != path.read_bytes()
        )


def parser() -> argparse.ArgumentParser:
    """:return: the command line of ``python -m benchmarks.report`` (and ``python -m benchmarks all``)"""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="change nothing; fail where a committed file differs")
    parser.add_argument("--study", type=Path, default=None, help="write the report alone, from this study's tables")
    parser.add_argument("--out", type=Path, default=RESULTS, help="with --study: the folder of README.md and figures/")
    parser.add_argument("--reps", type=int, default=10_000, help="bootstrap samples of the intervals")
    return parser


def main(argv: list[str] | None = None) -> int:
    """
    :param argv: command-line arguments
    :return: the exit status (1 with ``--check`` where a committed file differs)
    """
    args = parser().parse_args(argv)
    if args.study is not None:
        path = args.out / "README.md"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(benchmark(study_folder(args.study), args.out, args.reps)) + "\n")
        print(f"wrote {path}")
        return 0
    if args.check:
        behind = differences(args.reps)
        print(
            "\n".join(f"behind its records: {path} (run {REGENERATE})" for path in behind) or "every results file is current"
        )
        return int(bool(behind))
    regenerate(RESULTS, args.reps)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
