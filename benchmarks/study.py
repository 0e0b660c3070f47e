"""A study's results as data: two tidy tables in its folder under ``benchmarks/results/``.

- ``runs.csv``: one row a run: ``run``, ``algo``, ``env_id``, ``seed``, ``budget``, ``status``, ``config`` (the
  hyperparameters it trained with, as JSON), ``commit`` (of the code that ran it), ``machine``, ``wall_seconds``,
  then the rest of its record (steps/s, parameters, the command, the evaluation settings, ...).
- ``evaluations.csv``: one row an evaluation: ``run``, ``timesteps``, ``mean_return``, ``std_return`` (over the
  evaluation's deterministic episodes).
- ``logs.tar.xz``: SB3's training log of each finished run, ``<run>/progress.csv``, which the particle figures read.

:mod:`benchmarks.run` ``--study`` writes a run's rows as it finishes, and those of a run that checkpoints at each
checkpoint (status ``running``); ``python -m benchmarks.study <log-folder> <study>`` adds the runs of an rl-zoo3 log
folder made elsewhere (Ray, another machine). The runs' own folders stay outside git.
"""

import argparse
import csv
import io
import json
import tarfile
from pathlib import Path
from typing import Any

import numpy as np
from filelock import FileLock

from benchmarks.common import RESULTS

RUNS, EVALUATIONS, LOGS, LOCK = "runs.csv", "evaluations.csv", "logs.tar.xz", ".runs.lock"
RUN_COLUMNS = ["run", "algo", "env_id", "seed", "budget", "status", "config", "commit", "machine", "wall_seconds"]
EVALUATION_COLUMNS = ["run", "timesteps", "mean_return", "std_return"]
INTEGERS = {"seed", "budget", "eval_freq", "eval_episodes", "n_timesteps", "timesteps", "resumes"}
STRINGS = {"run", "algo", "env_id", "status", "commit", "machine", "folder", "variant", "command", "host"}
STRINGS |= {"finished_at", "updated_at"}
# The bytes of a run's files are not a column.
LEFT_OUT = {"files"}


def study_folder(study: str | Path) -> Path:
    """:return: a study's folder: a name under ``benchmarks/results``, or a path"""
    path = Path(study)
    return path if path.is_absolute() or len(path.parts) > 1 else RESULTS / path


def run_id(record: dict[str, Any]) -> str:
    """:return: the run's name in its study: algorithm folder, task and seed"""
    return f"{record['folder']}_{record['env_id']}_seed{record['seed']}"


def cell(key: str, value: Any) -> str:
    if value is None:
        return ""
    if key in STRINGS:
        return str(value)
    return json.dumps(value, sort_keys=True) if key not in INTEGERS else str(int(value))


def parsed(key: str, text: str) -> Any:
    if key in STRINGS:
        return text
    return int(text) if key in INTEGERS else json.loads(text)


def read_runs(study: str | Path) -> dict[str, dict[str, Any]]:
    """:return: every run's record in the study, by run name (an empty cell: a key the record does not have)"""
    path = study_folder(study) / RUNS
    if not path.exists():
        return {}
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {row["run"]: {key: parsed(key, text) for key, text in row.items() if text != ""} for row in rows}


def read_evaluations(study: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:return: each run's evaluation steps, mean and std of the return, by run name, in the order of the steps"""
    path = study_folder(study) / EVALUATIONS
    found: dict[str, list[tuple[int, float, float]]] = {}
    if path.exists():
        with path.open(newline="") as handle:
            for row in csv.DictReader(handle):
                found.setdefault(row["run"], []).append(
                    (int(row["timesteps"]), float(row["mean_return"]), float(row["std_return"]))
                )
    return {name: tuple(np.array(column) for column in zip(*sorted(rows), strict=True)) for name, rows in found.items()}


def write_tables(folder: Path, runs: dict[str, dict[str, Any]], evaluations: dict[str, tuple[Any, Any, Any]]) -> None:
    """Write both tables whole, sorted by run name, each replaced at once (a kill leaves the previous one)."""
    folder.mkdir(parents=True, exist_ok=True)
    keys = sorted({key for record in runs.values() for key in record} - set(RUN_COLUMNS) - LEFT_OUT - {"run"})
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(RUN_COLUMNS + keys)
    for name in sorted(runs):
        record = {**runs[name], "run": name}
        writer.writerow([cell(key, record.get(key)) for key in RUN_COLUMNS + keys])
    replace_text(folder / RUNS, text.getvalue())
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(EVALUATION_COLUMNS)
    for name in sorted(evaluations):
        for steps, mean, std in zip(*evaluations[name], strict=True):
            writer.writerow([name, int(steps), repr(float(mean)), repr(float(std))])
    replace_text(folder / EVALUATIONS, text.getvalue())


def replace_text(path: Path, text: str) -> None:
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(text)
    temporary.replace(path)


def add_run(
    study: str | Path, record: dict[str, Any], evaluations_npz: bytes | None, progress_csv: bytes | None = None
) -> str:
    """
    Put one run into its study, in place of an earlier row of the same run (a running run's record so far).

    :param study: the study's name or folder
    :param record: the run's record (:mod:`benchmarks.training`)
    :param evaluations_npz: the run's ``evaluations.npz`` (SB3's EvalCallback), or None for none yet
    :param progress_csv: its SB3 log, kept in the study's log archive
    :return: the run's name in the study
    """
    folder = study_folder(study)
    name = run_id(record)
    folder.mkdir(parents=True, exist_ok=True)
    # Runs side by side write into one study: one at a time.
    with FileLock(str(folder / LOCK)):
        runs, evaluations = read_runs(folder), read_evaluations(folder)
        runs[name] = {key: value for key, value in record.items() if key not in LEFT_OUT}
        if evaluations_npz is not None:
            data = np.load(io.BytesIO(evaluations_npz))
            results = np.asarray(data["results"], dtype=float).reshape(len(data["timesteps"]), -1)
            evaluations[name] = (np.asarray(data["timesteps"]), results.mean(axis=1), results.std(axis=1))
        write_tables(folder, runs, evaluations)
        if progress_csv is not None:
            add_logs(folder, {name: progress_csv})
    return name


def read_log(study: str | Path, name: str) -> bytes | None:
    """:return: a run's ``progress.csv`` from its study's log archive, or None"""
    path = study_folder(study) / LOGS
    if not path.exists():
        return None
    with tarfile.open(path, "r:xz") as archive:
        try:
            member = archive.extractfile(f"{name}/progress.csv")
        except KeyError:
            return None
        return member.read() if member is not None else None


def add_logs(folder: Path, logs: dict[str, bytes]) -> None:
    """Write the study's log archive again with ``logs`` (run name to ``progress.csv``) in place of theirs."""
    kept: dict[str, bytes] = {}
    path = folder / LOGS
    if path.exists():
        with tarfile.open(path, "r:xz") as archive:
            for member in archive.getmembers():
                handle = archive.extractfile(member)
                if handle is not None:
                    kept[member.name.split("/")[0]] = handle.read()
    kept |= logs
    temporary = path.with_name(path.name + ".tmp")
    with tarfile.open(temporary, "w:xz") as archive:
        for name in sorted(kept):
            info = tarfile.TarInfo(f"{name}/progress.csv")
            info.size, info.mtime = len(kept[name]), 0  # no dates: the same logs give the same bytes
            archive.addfile(info, io.BytesIO(kept[name]))
    temporary.replace(path)


def add_log_folder(log_folder: Path, study: str | Path, logs: bool = True) -> list[str]:
    """
    Add every run of an rl-zoo3 log folder that :mod:`benchmarks.run` wrote (finished, and running ones' records so
    far) to a study.

    :param logs: keep the runs' ``progress.csv`` in the study's log archive
    :return: the runs' names
    """
    names, archive = [], {}
    for path in sorted([*log_folder.glob("*/*/record.json"), *log_folder.glob("running/*/record.json")]):
        record = json.loads(path.read_text())
        if record.get("status", "finished") not in ("finished", "running"):
            continue
        evaluations = path.parent / "evaluations.npz"
        progress = path.parent / "progress.csv"
        name = add_run(study, record, evaluations.read_bytes() if evaluations.exists() else None)
        if logs and progress.exists():
            archive[name] = progress.read_bytes()
        names.append(name)
    if archive:
        add_logs(study_folder(study), archive)
    return names


def parser() -> argparse.ArgumentParser:
    """:return: the command line of ``python -m benchmarks.study``"""
    parser = argparse.ArgumentParser(description="Add the runs of an rl-zoo3 log folder to a study's tables.")
    parser.add_argument("log_folder", type=Path, help="the folder that `python -m benchmarks.run -f` wrote")
    parser.add_argument("study", help="the study: a folder name under benchmarks/results, or a path")
    parser.add_argument("--no-logs", action="store_true", help="leave the runs' progress.csv out of the study's logs.tar.xz")
    return parser


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    names = add_log_folder(args.log_folder, args.study, not args.no_logs)
    print(f"{len(names)} runs in {study_folder(args.study) / RUNS}")


if __name__ == "__main__":
    main()
