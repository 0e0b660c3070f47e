"""The kinds of table that :mod:`benchmarks.specs` names, each drawn from committed records; nothing here trains.

Each kind takes its spec's options (folders relative to ``benchmarks/results``) and returns the lines of one marked
section. :mod:`benchmarks.report` calls them and writes the sections.
"""

import json
import math
from functools import cache
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm

from benchmarks.common import RESULTS, shown
from benchmarks.figures import iqm_and_mean, long_run_curves, long_run_diagnostics
from benchmarks.protocol import (
    BUDGET_RULE,
    CHEETAH,
)
from benchmarks.records import Run, describe, label, load_runs, machines_line, random_score, sap_folders
from benchmarks.training import count_parameters
from sb3_sap import PAPER_HYPERPARAMS, SAP

RATIO = 0.9  # the suite's bar: SAP's normalised score on each task at least this
# Kang, Lee and Oh, IROS 2019, Table I: pi, Q, V, total (None: the paper has no such network).
PAPER_PARAMETERS = {
    "SAP": (1_536, 220_201, None, 221_737),
    "DDPG": (129_306, 130_201, None, 259_507),
    "TD3": (129_306, 260_402, None, 389_708),
    "SAC": (131_112, 260_402, 127_801, 519_315),
}


def records_of(runs: list[Run]) -> str:
    """:return: where ``runs`` lie, for a caption"""
    return ", ".join(sorted({f"`{shown(run.study)}`" for run in runs}))


def measured(record: str) -> list[str]:
    """
    :param record: a measurement record (``<study>/<section>.json``): a table as the measurement printed it
    :return: its lines, the table between what the measurement said before and after it
    """
    data = json.loads((RESULTS / record).read_text())
    rows = [data["columns"], ["---"] * len(data["columns"]), *data["rows"]]
    table = ["| " + " | ".join(row) + " |" for row in rows]
    table[1] = "|" + "---|" * len(data["columns"])
    return [*data["before"], *table, *data["after"]]


def paired_runs(groups: dict[tuple[str, str], list[Run]], env_id: str, budget: int) -> tuple[list[Run], list[Run], list[str]]:
    """:return: SAP's and SAC's runs of ``budget`` steps on the task, on the seeds both have, and which of the two
    has no run at all (or, where both have runs but no seed in common, that)"""
    sap, sac = (
        [run for run in groups.get((algo, env_id), []) if run.record["n_timesteps"] == budget] for algo in ("sap", "sac")
    )
    seeds = {run.record["seed"] for run in sap} & {run.record["seed"] for run in sac}
    lacking = [name for name, runs in (("SAC", sac), ("SAP", sap)) if not runs] or ([] if seeds else ["no seed in common"])
    return [run for run in sap if run.record["seed"] in seeds], [run for run in sac if run.record["seed"] in seeds], lacking


def suite(records: str, budgets: dict[str, int], reps: int = 10_000, baseline: str | None = None) -> list[str]:
    """
    A study's SAP runs on a suite of tasks, each normalised by the study's SAC mean on the same seeds and budget and
    its random policy's mean: ``(SAP - random) / (SAC - random)``, with the bar of :data:`RATIO` on each task, rliable's
    IQM over runs x tasks (95% stratified bootstrap interval; a task with more runs than another gives only its first
    seeds to it) and the trained parameters of both (target networks not counted).

    :param records: the study, relative to ``benchmarks/results``
    :param budgets: the tasks and each one's training steps
    :param reps: bootstrap samples of the IQM's interval
    :param baseline: another study whose SAC and random-policy runs normalise this one's SAP runs (None: this study's)
    """
    groups = load_runs(RESULTS / records)
    if baseline is not None:
        others = load_runs(RESULTS / baseline)
        groups = {key: runs for key, runs in groups.items() if key[0] == "sap"}
        groups |= {key: runs for key, runs in others.items() if key[0] != "sap"}
    lines = [
        f"| task | steps | SAP per seed | SAC mean | random | normalised SAP | at least {RATIO} | SAP params | SAC params |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    scores, used, missing = {}, [], []
    for env_id, budget in budgets.items():
        sap, sac, lacking = paired_runs(groups, env_id, budget)
        random = random_score(groups, env_id)
        sac_mean = float(np.mean([run.final for run in sac])) if sac else math.nan
        lacking += ["random"] if random is None else ["SAC at the random score"] if sac_mean == random else []
        if lacking:
            missing.append(f"{env_id} ({', '.join(lacking)})")
            continue
        assert random is not None
        used += sap + sac
        scores[env_id] = [(run.final - random) / (sac_mean - random) for run in sap]
        normalised = float(np.mean(scores[env_id]))
        per_seed = ", ".join(f"{run.record['seed']}: {run.final:.1f}" for run in sap)
        counts = [f"{runs[0].record['parameters'].get('total', 0):,}" for runs in (sap, sac)]
        lines.append(
            f"| {env_id} | {budget:,} | {per_seed} | {sac_mean:.1f} | {random:.1f} | {normalised:.2f} "
            f"| {'yes' if normalised >= RATIO else 'no'} | {counts[0]} | {counts[1]} |"
        )
    if scores:
        n_runs = min(map(len, scores.values()))
        points, intervals = iqm_and_mean({"SAP": np.array([task[:n_runs] for task in scores.values()]).T}, reps)
        (iqm, mean), ((low, _), (high, _)) = points["SAP"], intervals["SAP"]
        lines += ["", f"IQM of the normalised scores: {iqm:.2f} [{low:.2f}, {high:.2f}]; mean {mean:.2f} ({n_runs} runs x "]
        lines[-1] += f"{len(scores)} tasks, 95% intervals from {reps:,} stratified bootstrap samples)."
    if missing:
        lines += ["", "Missing: " + "; ".join(missing) + "."]
    caption = f"Records: {records_of(used)}. {BUDGET_RULE}, for both.  "
    return [caption, describe(used), "", *lines] if used else lines


@cache
def table_models() -> dict[str, tuple[str, BaseAlgorithm]]:
    """:return: the models of Table I by row name, with the networks each row describes (HalfCheetah-v4's sizes)"""
    env = gym.make(CHEETAH)
    small = {"buffer_size": 1, "learning_starts": 0, "device": "cpu"}  # the buffer changes no parameter count

    def paper() -> dict[str, Any]:
        # A new dict for each model: DDPG writes n_critics=1 into the policy_kwargs it is given.
        return {"policy_kwargs": {"net_arch": [400, 300]}}

    def arch(model: BaseAlgorithm) -> str:
        return "-".join(map(str, model.policy.net_arch))

    sap = SAP(env=env, **{"policy": "MlpPolicy", **PAPER_HYPERPARAMS, **small})
    default = SAP("MlpPolicy", env, **small)
    models: dict[str, tuple[str, BaseAlgorithm]] = {
        "SAP": (f"N = {sap.policy.n_particles}, Q {arch(sap)} (paper, PAPER_HYPERPARAMS)", sap),
        "DDPG": ("400-300 (paper)", DDPG("MlpPolicy", env, **small, **paper())),
        "TD3": ("400-300 (paper)", TD3("MlpPolicy", env, **small, **paper())),
        "SAC": ("400-300 (paper)", SAC("MlpPolicy", env, **small, **paper())),
        "SAP, default": (
            f"N = {default.policy.n_particles}, {default.policy.n_critics} x Q {arch(default)} (SAP's defaults)",
            default,
        ),
    }
    for algo in (DDPG, TD3, SAC):
        model = algo("MlpPolicy", env, **small)
        models[f"{algo.__name__}, SB3 default"] = (f"{arch(model)} (SB3's default)", model)
    return models


def parameter_counts() -> dict[str, dict[str, int]]:
    """:return: :func:`benchmarks.training.count_parameters` of each model of Table I"""
    return {name: count_parameters(model) for name, (_, model) in table_models().items()}


def parameters() -> list[str]:
    """The paper's Table I (trained parameters on HalfCheetah), counted from the models, beside the paper's figures."""

    def fmt(value: int | None) -> str:
        return "-" if value is None else f"{value:,}"

    rows = [
        "| algorithm | networks | pi | Q | V | total | paper pi | paper Q | paper V | paper total |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, count in parameter_counts().items():
        paper = PAPER_PARAMETERS.get(name, (None, None, None, None))
        ours = [count["pi"], count["Q"], count["V"] or None, count["total"]]
        rows.append(f"| {name} | {table_models()[name][0]} | " + " | ".join(map(fmt, [*ours, *paper])) + " |")
    return rows


def long_runs(records: str, envs: list[str], out: Path | None = None, last: int = 5) -> list[str]:
    """
    Long runs, finished or as far as they went: each run's score (the mean of its last ``last`` evaluations, and the
    last one), SAP's normalised against SAC's of the same seed at the steps both reached, speed and wall time; and
    the learning curves (the paper's Fig. 3c/d) as ``curves.png`` in the study's folder under ``out``.

    :param records: the study, relative to ``benchmarks/results``
    :param envs: the tasks, in order
    :param out: the results folder the figure goes in (None: no figure)
    :param last: how many of the last evaluations the score averages
    :return: the lines of the section
    """
    groups = load_runs(RESULTS / records, running=True)
    runs = [run for (_, env_id), group in groups.items() if env_id in envs for run in group]
    if not runs:
        return [f"Missing: no runs in `{records}` yet (`python -m benchmarks.run ... --study {records}`)."]
    rows = [
        f"| task | algorithm | seed | status | steps | score (mean of last {last}) | last | normalised | steps/s | hours | "
        "resumes |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env_id in envs:
        low = random_score(groups, env_id)
        sac_runs = {run.record["seed"]: run for run in groups.get(("sac", env_id), [])}
        for folder in (*sap_folders(groups, [env_id]), "sac", "random"):
            for run in groups.get((folder, env_id), []):
                sac = sac_runs.get(run.record["seed"])
                normalised = "-"
                if folder.startswith("sap") and sac is not None and low is not None:
                    # At the evaluations both runs have: one that is still going is compared where it is.
                    length = min(len(run.returns), len(sac.returns))
                    sap_score, sac_score = run.returns[:length][-last:].mean(), sac.returns[:length][-last:].mean()
                    normalised = f"{(sap_score - low) / (sac_score - low):.2f} at {run.timesteps[length - 1]:,}"
                record = run.record
                seconds = record.get("learn_seconds", 0.0) - record.get("eval_seconds", 0.0)
                seconds -= record.get("checkpoint_seconds", 0.0)
                # A run still in its warm-up of random actions has no training speed to show yet.
                warming_up = run.timesteps[-1] <= int(record.get("config", {}).get("learning_starts", 0))
                rate = f"{run.timesteps[-1] / seconds:.0f}" if folder != "random" and seconds > 0 and not warming_up else "-"
                hours = f"{record['wall_seconds'] / 3600:.1f}" if "wall_seconds" in record else "-"
                rows.append(
                    f"| {env_id} | {label(folder)} | {record['seed']} | {record['status']} | {run.timesteps[-1]:,} | "
                    f"{run.returns[-last:].mean():.1f} | {run.final:.1f} | {normalised} | {rate} | {hours} | "
                    f"{record.get('resumes', 0)} |"
                )
    machines = sorted({run.record["machine"] for run in runs})
    commits = sorted({commit for run in runs for commit in run.record.get("commits", [run.record.get("commit", "?")])})
    lines = [
        *rows,
        "",
        f"Records: `{shown(RESULTS / records)}`; evaluation every {runs[0].record['eval_freq']:,} steps over "
        f"{runs[0].record['eval_episodes']} episodes (deterministic). steps/s: environment steps per second of training, "
        "evaluations and checkpoints excluded and the warm-up included (none shown for a run still in it), one torch "
        "thread each, beside up to five other runs on the machine's two cores: a record of the runs, not a comparison "
        "of speeds (the speed study is). Normalised: (SAP - random) / (SAC - random) of the scores, SAC of the same "
        "seed.  ",
        f"{machines_line(machines)}.  ",
        f"Code: {', '.join(f'`{commit[:7]}{commit[40:]}`' for commit in commits)}.",
    ]
    if out is not None:
        lines += ["", "![Learning curves](curves.png)"]
        long_run_curves(groups, envs, out / records / "curves.png")
        for env_id in envs:
            if long_run_diagnostics(groups, env_id, out / records / f"diagnostics_{env_id}.png"):
                lines += ["", f"![Training log, {env_id}](diagnostics_{env_id}.png)"]
    return lines


def screens(records: str, baseline: str, steps: list[int], last: int = 5) -> list[str]:
    """
    Screens of one setting each, as far as each went: one study per screen under ``records``, its SAP runs beside the
    ``baseline`` study's SAP runs (``hyperparams/sap.yml``'s entry for the task) and SAC runs of the same task and seed.

    :param records: the folder of the screens' studies, relative to ``benchmarks/results``
    :param baseline: the study of SAP's and SAC's long runs
    :param steps: the steps whose evaluation the table shows
    :param last: how many evaluations a score averages, up to the screen's last one
    :return: the lines of the section
    """
    long_runs = load_runs(baseline, running=True)

    def score(run: Run, end: int) -> float | None:
        """:return: the mean of the run's last ``last`` evaluations up to step ``end``, None if it did not reach it"""
        reached = run.returns[run.timesteps <= end]
        return float(reached[-last:].mean()) if end in run.timesteps else None

    def cell(value: float | None) -> str:
        return "-" if value is None else f"{value:.1f}"

    header = ["screen", "task", "seed", "setting", "status", "steps", *(f"{step // 1000}k" for step in steps)]
    header += [f"mean of last {last}", "entry", "SAC"]
    rows = [header, ["---"] * len(header)]
    runs = []
    for folder in sorted(path for path in (RESULTS / records).iterdir() if path.is_dir()):
        for (algo, env_id), group in load_runs(folder, running=True).items():
            for run in group if algo.startswith("sap") else []:
                runs.append(run)
                seed, end = run.record["seed"], int(run.timesteps[-1])
                peers = [
                    next((peer for peer in long_runs.get((name, env_id), []) if peer.record["seed"] == seed), None)
                    for name in ("sap", "sac")
                ]
                changed = run.record.get("hyperparams", {})
                setting = ", ".join(f"{key} {value}" for key, value in changed.items()) or "(the entry)"
                row = [f"`{folder.name}`", env_id, str(seed), setting, run.record["status"], f"{end:,}"]
                row += [
                    cell(float(run.returns[run.timesteps == step][0]) if step in run.timesteps else None) for step in steps
                ]
                row += [cell(score(run, end)), *(cell(None if peer is None else score(peer, end)) for peer in peers)]
                rows.append(row)
    if not runs:
        return [f"Missing: no screens in `{records}` yet."]
    machines = sorted({run.record["machine"] for run in runs})
    return [
        *("| " + " | ".join(row) + " |" for row in rows),
        "",
        f"Records: `{shown(RESULTS / records)}`, a study per screen; entry and SAC: `{shown(RESULTS / baseline)}`. "
        f"Evaluation every {runs[0].record['eval_freq']:,} steps over {runs[0].record['eval_episodes']} episodes "
        "(deterministic). Setting: what the screen's `-params` change from `hyperparams/sap.yml`'s entry for the task "
        "(none: the entry itself). "
        f"Mean of last {last}: the screen's last {last} evaluations; entry and SAC: the long runs' SAP and SAC of the same "
        f"seed, their last {last} evaluations up to the same step (- where the run did not reach it).  ",
        f"{machines_line(machines)}.",
    ]
