"""Reading a study's runs back: final returns, learning curves, particle diagnostics, normalised scores.

The runs are a study's tables (:mod:`benchmarks.study`); nothing here trains.
"""

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from benchmarks.protocol import BASELINES, PROTOCOL, flat_config, variant_spec
from benchmarks.study import read_evaluations, read_log, read_runs, study_folder
from sb3_sap.sap.policies import POLICY_SETTING_DEFAULTS

# Normalisation: (score - random) / (reference - random). rl-zoo3 has none for MuJoCo, so the reference is
# SB3's SAC in rl-zoo3's own benchmark table (rl-baselines3-zoo, benchmark.md: 1M steps on the v3 MuJoCo
# tasks, 20k on Pendulum-v1; mean over its evaluation episodes). The v4 tasks run the same model as v3 on
# the newer mujoco bindings; the reference is the v3 figure, as published.
REFERENCE = {
    "HalfCheetah": (9535.451, "SB3 SAC on HalfCheetah-v3, 1M steps"),
    "Swimmer": (345.568, "SB3 SAC on Swimmer-v3, 1M steps"),
    "Pendulum": (-156.995, "SB3 SAC on Pendulum-v1, 20k steps"),
}
REFERENCE_SOURCE = "rl-baselines3-zoo's benchmark.md (DLR-RM/rl-baselines3-zoo), the `sac` rows"
LABELS = {
    "sap": "SAP",
    "sap-fixed": "Fixed particles",
    "sap-grad": "Grad",
    "sap-grad-res": "Grad + Res",
    "sap-weighted-res": "SAP (weighted + random res.)",
    "sap-gamma-0.9995": "SAP, gamma 0.9995",
    "random": "random policy",
    "crossq": "CrossQ",
}


def sap_folders(groups: dict[tuple[str, str], list["Run"]], envs: list[str]) -> list[str]:
    """:return: the SAP algorithm folders of the tasks' runs: ``sap`` (the defaults) first, then its variants"""
    found = {folder for folder, env_id in groups if env_id in envs and folder.startswith("sap")}
    return sorted(found, key=lambda folder: (folder != "sap", folder))


def label(folder: str) -> str:
    """:return: the name a table or a legend gives an algorithm folder"""
    if folder.startswith("sap-n"):
        return f"SAP N={folder[5:]}"
    return LABELS.get(folder, folder.upper())


@dataclass
class Run:
    """
    One run of a study.

    :param study: the study's folder
    :param name: the run's name in it (``runs.csv``'s ``run``)
    :param record: its row of ``runs.csv``
    :param timesteps: steps of each evaluation
    :param returns: mean return of each evaluation
    """

    study: Path
    name: str
    record: dict[str, Any]
    timesteps: np.ndarray
    returns: np.ndarray

    @property
    def final(self) -> float:
        return float(self.returns[-1])

    def progress(self) -> pd.DataFrame | None:
        """:return: SB3's csv log of the run (from the study's ``logs.tar.xz``), or None if the study keeps none"""
        log = read_log(self.study, self.name)
        return pd.read_csv(io.BytesIO(log)) if log is not None else None


def load_runs(study: str | Path, running: bool = False) -> dict[tuple[str, str], list[Run]]:
    """
    :param study: the study's name or folder (:mod:`benchmarks.study`)
    :param running: also the runs still going and those given up (status ``stopped``), as far as they went
        (:mod:`benchmarks.run` with checkpoints)
    :return: every finished run with evaluations, by (algorithm folder, env), sorted by seed
    """
    folder = study_folder(study)
    evaluations = read_evaluations(folder)
    groups: dict[tuple[str, str], list[Run]] = {}
    statuses = ("finished", "running", "stopped") if running else ("finished",)
    for name, record in read_runs(folder).items():
        if record.get("status") not in statuses or name not in evaluations:
            continue
        timesteps, means, _ = evaluations[name]
        groups.setdefault((record["folder"], record["env_id"]), []).append(Run(folder, name, record, timesteps, means))
    return {key: sorted(runs, key=lambda run: run.record["seed"]) for key, runs in sorted(groups.items())}


def curve(runs: list[Run]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:return: evaluation steps, mean and std over seeds of the return, cut to the shortest run"""
    length = min(len(run.returns) for run in runs)
    returns = np.stack([run.returns[:length] for run in runs])
    return runs[0].timesteps[:length], returns.mean(axis=0), returns.std(axis=0)


def diagnostics_curve(runs: list[Run], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """
    :param runs: SAP runs of one folder and env
    :param key: a column of progress.csv (``train/particle_mean_distance``, ``train/particle_close_pairs``)
    :return: steps, mean and std over seeds, each seed interpolated onto the first seed's steps; None if no
        run logged the key
    """
    series = []
    for run in runs:
        progress = run.progress()
        if progress is None or key not in progress:
            continue
        rows = progress[["time/total_timesteps", key]].dropna()
        if len(rows):
            series.append((rows["time/total_timesteps"].to_numpy(), rows[key].to_numpy()))
    if not series:
        return None
    end = min(steps[-1] for steps, _ in series)
    grid = series[0][0][series[0][0] <= end]
    values = np.stack([np.interp(grid, steps, value) for steps, value in series])
    return grid, values.mean(axis=0), values.std(axis=0)


def n_particles(run: Run) -> int:
    """:return: the run's number of particles (SAP's default where its config does not set it: no committed record)"""
    return int(flat_config(run.record.get("config", {})).get("n_particles", POLICY_SETTING_DEFAULTS["n_particles"]))


def reference(env_id: str) -> tuple[float, str] | None:
    """:return: the normalisation reference of a task and what it is, or None if there is none"""
    return REFERENCE.get(env_id.split("-v")[0])


def random_score(groups: dict[tuple[str, str], list[Run]], env_id: str) -> float | None:
    """:return: the random policy's mean return on a task, measured by the benchmark's ``random`` runs"""
    runs = groups.get(("random", env_id))
    return float(np.mean([run.final for run in runs])) if runs else None


def normalised_scores(
    groups: dict[tuple[str, str], list[Run]], folders: list[str], envs: list[str]
) -> tuple[dict[str, np.ndarray], list[str], list[str]]:
    """
    Final returns as normalised scores, in rliable's layout.

    :param groups: :func:`load_runs`
    :param folders: algorithm folders to aggregate
    :param envs: tasks to aggregate
    :return: (runs x tasks) matrix by algorithm label, the tasks used (those with a random score and a
        reference), and what was left out and why
    """
    notes = []
    tasks = []
    for env_id in envs:
        if reference(env_id) is None:
            notes.append(f"{env_id}: no cited reference score")
        elif random_score(groups, env_id) is None:
            notes.append(f"{env_id}: no random-policy record (`python -m benchmarks.run --algos random --envs {env_id}`)")
        elif not any(groups.get((folder, env_id)) for folder in folders):
            # rliable needs every algorithm on every task: a task no algorithm has run yet would leave out all.
            notes.append(f"{env_id}: no algorithm has runs on it yet")
        else:
            tasks.append(env_id)
    scores = {}
    for folder in folders:
        columns = []
        for env_id in tasks:
            runs = groups.get((folder, env_id), [])
            low, high = random_score(groups, env_id), reference(env_id)[0]
            columns.append([(run.final - low) / (high - low) for run in runs])
        if not tasks or min(map(len, columns)) == 0:
            notes.append(f"{label(folder)}: no runs on " + ", ".join(t for t, c in zip(tasks, columns, strict=True) if not c))
            continue
        # rliable wants the same number of runs on every task: the first n seeds of each.
        n_runs = min(map(len, columns))
        scores[label(folder)] = np.array([column[:n_runs] for column in columns]).T
    return scores, tasks, notes


def missing(groups: dict[tuple[str, str], list[Run]]) -> list[str]:
    """:return: what the short protocol (``PROTOCOL``) asks for and the records lack, one line per task and seeds"""
    lacking: dict[tuple[str, tuple[int, ...]], list[str]] = {}
    for env_id, protocol in PROTOCOL.items():
        wanted = [*BASELINES, "sap", "random"] + [variant_spec(env_id, v)[0] for v in protocol["variants"]]
        for folder in dict.fromkeys(wanted):
            seeds = {run.record["seed"] for run in groups.get((folder, env_id), [])}
            gap = tuple(seed for seed in protocol["seeds"] if seed not in seeds)
            if gap:
                lacking.setdefault((env_id, gap), []).append(label(folder))
    return [f"- {env_id}, seeds {', '.join(map(str, gap))}: {', '.join(names)}" for (env_id, gap), names in lacking.items()]


def describe(runs: list[Run]) -> str:
    """:return: budget, seeds and machines of a set of runs, for a caption"""
    steps = sorted({run.record["n_timesteps"] for run in runs if run.record["n_timesteps"]})
    seeds = sorted({run.record["seed"] for run in runs})
    machines = sorted({run.record["machine"] for run in runs})
    # Pendulum-v1 is evaluated more often than the MuJoCo tasks, so one caption can cover several settings.
    eval_freqs = sorted({run.record["eval_freq"] for run in runs})
    eval_episodes = sorted({run.record["eval_episodes"] for run in runs})
    return (
        f"Budget: {', '.join(f'{s:,}' for s in steps) or '-'} steps; seeds {seeds}; "
        f"evaluation every {' or '.join(f'{f:,}' for f in eval_freqs)} steps, "
        f"{' or '.join(str(e) for e in eval_episodes)} episodes.  \n"
        f"{machines_line(machines)} (1 thread per run).  \nEach run's command as it was typed: `command` in "
        "the study's `runs.csv`."
    )


def machines_line(machines: list[str]) -> str:
    """:return: a caption's line of the machines that made the runs; each machine's own fields are joined by "; "."""
    if len(machines) == 1:
        return f"Machine: {machines[0]}"
    return "Machines: " + " / ".join(f"({i}) {machine}" for i, machine in enumerate(machines, 1))


def budget_rule(runs: list[Run]) -> str:
    changes = {f"{key} {old:,} -> {new:,}" for run in runs for key, (old, new) in run.record["budget_rule"].items()}
    return ", ".join(sorted(changes)) or "-"
