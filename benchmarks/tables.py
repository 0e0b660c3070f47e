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
import optuna
import torch as th
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm

from benchmarks.common import RESULTS, shown
from benchmarks.figures import iqm_and_mean, long_run_curves
from benchmarks.protocol import (
    AUTHORS_SEEDS,
    BASELINES,
    BUDGET_RULE,
    CHEETAH,
    PAPER_STEPS,
    PAPER_TASKS,
    PAPER_VARIANTS,
    flat_config,
    variant_spec,
)
from benchmarks.records import Run, describe, label, load_runs, n_particles, random_score
from benchmarks.training import count_parameters
from sb3_sap import PAPER_HYPERPARAMS, SAP
from sb3_sap.hyperparams import PAPER_HYPERPARAMS_PATH, load_hyperparams, parse_policy_kwargs
from sb3_sap.sap.particles import ActionParticles
from sb3_sap.sap.policies import POLICY_SETTINGS
from sb3_sap.zoo import convert_sap_params

RATIO = 0.9  # the bar of the comparison with SAC: SAP's mean over seeds at least this times SAC's
# Where sap.yml's values for a task come from: its default entry was tuned on HalfCheetah-v4 (benchmarks/results/
# tuning.md), its alpha rule (learned) chosen on Swimmer-v4 (swimmer.md).
TUNED_ON = {CHEETAH: "tuned on this task", "Swimmer-v4": "default entry, its alpha rule chosen on this task"}
AUTHORS_ENTRY = "HalfCheetah-v4"  # of hyperparams/sap_paper.yml: the authors' HalfCheetah settings
DIAGNOSTICS = ("train/q_mean", "train/policy_entropy", "train/particle_on_bound", "train/particle_mean_rms")
# Kang, Lee and Oh, IROS 2019, Table I: pi, Q, V, total (None: the paper has no such network).
PAPER_PARAMETERS = {
    "SAP": (1_536, 220_201, None, 221_737),
    "DDPG": (129_306, 130_201, None, 259_507),
    "TD3": (129_306, 260_402, None, 389_708),
    "SAC": (131_112, 260_402, 127_801, 519_315),
}


def records_of(runs: list[Run]) -> str:
    """:return: where ``runs`` lie, for a caption"""
    return ", ".join(sorted({f"`{shown(run.path.parents[1])}`" for run in runs}))


def measured(record: str) -> list[str]:
    """
    :param record: a measurement record (``measurements/*.json``): a table as the measurement printed it
    :return: its lines, the table between what the measurement said before and after it
    """
    data = json.loads((RESULTS / record).read_text())
    rows = [data["columns"], ["---"] * len(data["columns"]), *data["rows"]]
    table = ["| " + " | ".join(row) + " |" for row in rows]
    table[1] = "|" + "---|" * len(data["columns"])
    return [*data["before"], *table, *data["after"]]


def sap_beside(records: str, others: str | list[str]) -> dict[tuple[str, str], list[Run]]:
    """:return: SAP's runs from ``records`` and every other algorithm's (SAC, random) from ``others`` (one or more folders)"""
    groups: dict[tuple[str, str], list[Run]] = {}
    for folder in [others] if isinstance(others, str) else others:
        for key, runs in load_runs(RESULTS / folder).items():
            if key[0] != "sap":
                groups.setdefault(key, []).extend(runs)
    return groups | {key: runs for key, runs in load_runs(RESULTS / records).items() if key[0] == "sap"}


def entry_kind(env_id: str) -> str:
    """:return: where SAP's values for the task come from, in words"""
    if env_id in TUNED_ON:
        return TUNED_ON[env_id]
    if load_hyperparams(env_id) == load_hyperparams("default"):
        return "default entry, not tuned on this task"
    return "its own entry"


def against_sac(
    records: str,
    budget: int,
    envs: list[str],
    sac_records: str | None = None,
    label: str | None = None,
    decimals: int = 0,
) -> list[str]:
    """
    SAP's mean final return against SB3 SAC's, with the same budget and budget rule, per task, on the seeds that
    both have.

    :param records: the folder of SAP's runs
    :param budget: the runs' training steps
    :param envs: the tasks, one row each
    :param sac_records: the folder of SAC's and the random policy's runs (default: ``records``)
    :param label: what the "SAP's values" column says (default: where sap.yml's values for the task come from)
    :param decimals: decimals of the returns
    """
    groups = sap_beside(records, sac_records or records)
    lines = [
        "| task | SAP's values | SAC per seed | SAP per seed | SAC mean | SAP mean | SAP - SAC | SAP / SAC "
        f"| normalised SAP | at least {RATIO}x |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    missing, used = [], []
    for env_id in envs:
        sap_runs, sac_runs, lacking = paired_runs(groups, env_id, budget)
        if lacking:
            missing.append(f"{env_id}: " + ", ".join(lacking))
            continue
        used += sac_runs + sap_runs
        sac_mean, sap_mean = (float(np.mean([run.final for run in runs])) for runs in (sac_runs, sap_runs))
        ratio = f"{sap_mean / sac_mean:.2f}" if sac_mean > 0 else "n/a (SAC's mean <= 0)"
        random = random_score(groups, env_id)
        normalised = f"{(sap_mean - random) / (sac_mean - random):.2f}" if random is not None and sac_mean != random else "n/a"
        verdict = ("yes" if sap_mean >= RATIO * sac_mean else "no") if sac_mean > 0 else "n/a"
        per_seed = [
            ", ".join(f"{run.record['seed']}: {run.final:.{decimals}f}" for run in runs) for runs in (sac_runs, sap_runs)
        ]
        overrides = sorted({f"{key}={value!r}" for run in sap_runs for key, value in run.record["hyperparams"].items()})
        values = label or entry_kind(env_id) + (f", with {', '.join(overrides)}" if overrides else "")
        lines.append(
            f"| {env_id} | {values} | {per_seed[0]} | {per_seed[1]} | {sac_mean:.{decimals}f} | {sap_mean:.{decimals}f} "
            f"| {sap_mean - sac_mean:+.{decimals}f} | {ratio} | {normalised} | {verdict} |"
        )
    if missing:
        lines += ["", f"Missing at {budget} steps: " + "; ".join(missing) + "."]
    caption = (
        f"Records: {records_of(used)}; final return = the last evaluation's mean over its deterministic episodes. "
        f"{BUDGET_RULE}, for both.  "
    )
    return [caption, describe(used), "", *lines] if used else lines


def paired_runs(groups: dict[tuple[str, str], list[Run]], env_id: str, budget: int) -> tuple[list[Run], list[Run], list[str]]:
    """:return: SAP's and SAC's runs of ``budget`` steps on the task, on the seeds both have, and which of the two
    has no run at all (or, where both have runs but no seed in common, that)"""
    sap, sac = (
        [run for run in groups.get((algo, env_id), []) if run.record["n_timesteps"] == budget] for algo in ("sap", "sac")
    )
    seeds = {run.record["seed"] for run in sap} & {run.record["seed"] for run in sac}
    lacking = [name for name, runs in (("SAC", sac), ("SAP", sap)) if not runs] or ([] if seeds else ["no seed in common"])
    return [run for run in sap if run.record["seed"] in seeds], [run for run in sac if run.record["seed"] in seeds], lacking


def suite(
    records: str,
    budgets: dict[str, int],
    sac_records: str | list[str] = "records",
    reps: int = 10_000,
    runs_of: dict[str, str] | None = None,
    entry_runs: dict[str, list[str]] | None = None,
) -> list[str]:
    """
    SAP's runs on a suite of tasks, each normalised by SAC's mean on the same seeds and budget and the random policy's
    mean: ``(SAP - random) / (SAC - random)``, with the bar of :data:`RATIO` on each task, rliable's IQM over runs x tasks
    (95% stratified bootstrap interval; a task with more runs than another gives only its first seeds to it) and the
    trained parameters of both (target networks not counted).

    :param records: the folder of SAP's runs
    :param budgets: the tasks and each one's training steps
    :param sac_records: the folder, or folders, of SAC's and the random policy's runs
    :param reps: bootstrap samples of the IQM's interval
    :param runs_of: tasks whose SAP runs also come from another folder, by task: where a candidate's settings resolve
        to those of runs already made (the spec says why); a seed that ``records`` has is taken from there
    :param entry_runs: tasks whose SAP runs come from these folders instead of ``records``, by task: where a task's
        own sap.yml entry differs from the entry that ``records`` was run with
    """
    groups = sap_beside(records, sac_records)
    borrowed = {folder: load_runs(RESULTS / folder) for folder in set((runs_of or {}).values())}
    for env_id, folder in (runs_of or {}).items():
        own = groups.get(("sap", env_id), [])
        seeds = {run.record["seed"] for run in own}
        extra = [run for run in borrowed[folder].get(("sap", env_id), []) if run.record["seed"] not in seeds]
        groups[("sap", env_id)] = sorted(own + extra, key=lambda run: run.record["seed"])
    for env_id, folders in (entry_runs or {}).items():
        runs = [run for folder in folders for run in load_runs(RESULTS / folder).get(("sap", env_id), [])]
        groups[("sap", env_id)] = sorted(runs, key=lambda run: run.record["seed"])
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


def last_values(run: Run) -> dict[str, float]:
    """:return: the last logged value of each of ``DIAGNOSTICS`` and the training return (NaN where not logged)"""
    progress = run.progress()
    values = {}
    for column in (*DIAGNOSTICS, "rollout/ep_rew_mean"):
        series = progress[column].dropna() if progress is not None and column in progress else []
        values[column] = float(series.iloc[-1]) if len(series) else math.nan
    return values


def changes(run: Run) -> str:
    """:return: where the run's config differs from the authors' HalfCheetah settings (the warm-up aside)"""
    ignored = ("n_timesteps", "learning_starts")

    def flat(entry: dict[str, Any]) -> dict[str, Any]:
        # The policy's settings at the top level, where the older records hold them; policy_kwargs keeps the rest.
        values = flat_config(parse_policy_kwargs({key: value for key, value in entry.items() if key not in ignored}))
        if isinstance(values.get("policy_kwargs"), dict):
            values["policy_kwargs"] = {k: v for k, v in values["policy_kwargs"].items() if k not in POLICY_SETTINGS}
        return values

    authors = flat(load_hyperparams(AUTHORS_ENTRY, PAPER_HYPERPARAMS_PATH))
    config = flat(run.record.get("config", {}))
    differing = {key: value for key, value in config.items() if authors.get(key) != value}
    return ", ".join(f"{key} {value}" for key, value in sorted(differing.items())) or "(the authors' settings)"


def overrides(run: Run) -> str:
    """:return: the run's overrides of its hyperparameter file's entry (``-params``)"""
    return ", ".join(f"{key} {value}" for key, value in sorted(run.record["hyperparams"].items())) or "(the entry)"


def diagnosis(records: str, against: str = "the authors' HalfCheetah settings") -> list[str]:
    """
    One row per run of each configuration (a folder of records under ``records``): its evaluations and, from SB3's
    csv log, the diagnostics at the last particle step and the training episodes' return.

    :param against: what the changes column compares each run with: the authors' HalfCheetah settings, or
        ``"sap.yml's entry"`` (the run's own overrides of it)
    """
    lines = [
        f"| configuration | changes to {against} | task | seed | evaluations (every 5k steps) | final "
        "| Q mean | entropy (exp H) | on surface | mean RMS | training return | steps/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = []
    for config in sorted(path for path in (RESULTS / records).iterdir() if path.is_dir()):
        rows += [(run.final, config.name, env_id, run) for (_, env_id), runs in load_runs(config).items() for run in runs]
    kinds = {"the authors' HalfCheetah settings": changes, "sap.yml's entry": overrides}
    if against not in kinds:
        raise ValueError(f"against must be one of {list(kinds)}, got {against!r}")
    describe_changes = kinds[against]
    for final, name, env_id, run in sorted(rows, key=lambda row: (row[2], row[0])):
        values = last_values(run)
        q, entropy, on_bound, rms = (values[key] for key in DIAGNOSTICS)
        curve = " ".join(f"{value:.0f}" for value in run.returns)
        lines.append(
            f"| {name} | {describe_changes(run)} | {env_id} | {run.record['seed']} | {curve} | {final:.0f} | {q:.1f} "
            f"| {entropy:.2f} ({np.exp(entropy):.0f}) | {on_bound:.2f} | {rms:.2f} "
            f"| {values['rollout/ep_rew_mean']:.0f} | {run.record['steps_per_second']:.0f} |"
        )
    caption = f"Records: `{shown(RESULTS / records)}/<configuration>`; deterministic evaluation, 10 episodes.  "
    return [caption, describe([row[3] for row in rows]), "", *lines]


def precision(auto: str, float32: str) -> list[str]:
    """
    ``target_precision="auto"`` against ``"float32"``: the same grid twice. The bar: the mean of "auto" over seeds
    lies within the float32 runs' mean ± one standard deviation.

    :param auto: the folder of the "auto" runs
    :param float32: the folder of the float32 runs
    """
    groups = {"auto": load_runs(RESULTS / auto), "float32": load_runs(RESULTS / float32)}
    table = [
        "| task | N | precision | final return per seed | mean | std | steps/s (median) | auto within float32's mean ± std |",
        "|---|---|---|---|---|---|---|---|",
    ]
    used = []
    for env_id in sorted({env for group in groups.values() for _, env in group}):
        results = {}
        for name, group in groups.items():
            runs = group.get(("sap", env_id), [])
            if runs:
                finals = [run.final for run in runs]
                speed = float(np.median([run.record["steps_per_second"] for run in runs]))
                results[name] = (runs, finals, float(np.mean(finals)), float(np.std(finals)), speed)
                used += runs
        for name, (runs, finals, mean, std, speed) in results.items():
            verdict = ""
            if name == "auto" and "float32" in results:
                mean32, std32 = results["float32"][2:4]
                side = "above" if mean > mean32 else "below"
                verdict = "yes" if abs(mean - mean32) <= std32 else f"no: {abs(mean - mean32) - std32:.0f} {side} it"
            seeds = ", ".join(f"{run.record['seed']}: {final:.0f}" for run, final in zip(runs, finals, strict=True))
            table.append(
                f"| {env_id} | {n_particles(runs[0])} | {name} | {seeds} | {mean:.0f} | {std:.0f} | {speed:.1f} | {verdict} |"
            )
    caption = (
        f"Records: `{shown(RESULTS / auto)}` and `{shown(RESULTS / float32)}`, the same config for both but "
        "target_precision. Runs two side by side, one torch thread each, so steps/s are indicative only; on their "
        "machine (AMX) auto resolves to bfloat16.  "
    )
    return [caption, describe(used), "", *table]


def redrawn_from_uniform(n_particles: int, action_dim: int, d_min: float, draws: int = 200, seed: int = 0) -> float:
    """
    :return: how many of ``n_particles`` uniform means one random resampling redraws, averaged over ``draws`` sets:
        what the churn would be if the particle update never moved a mean
    """
    th.manual_seed(seed)
    counts = [int(ActionParticles(n_particles, action_dim, sigma_max=0.1).resample_("random", d_min)) for _ in range(draws)]
    return float(np.mean(counts))


def particles(folder: str, rows: dict[str, str], action_dim: int) -> list[str]:
    """
    A variant's churn: final and best return, means redrawn per particle update and their spread, per run.

    :param folder: the variant's algorithm folder (``sap-n128``)
    :param rows: what each folder of records is, by folder; each row shows its runs' own d_min
    :param action_dim: the task's action dimension, for the uniform draws of the last line
    """
    table = [
        "| d_min | seed | final return | best evaluation | means redrawn per update | final mean distance | steps/s |",
        "|---|---|---|---|---|---|---|",
    ]
    used: list[Run] = []
    for records, what in rows.items():
        for run in load_runs(RESULTS / records).get((folder, CHEETAH), []):
            progress = run.progress()
            assert progress is not None, f"{run.path} has no progress.csv"
            distance = progress["train/particle_mean_distance"].dropna().iloc[-1]
            table.append(
                f"| {run.record['config']['d_min']} ({what}) | {run.record['seed']} | {run.final:.0f} | "
                f"{run.returns.max():.0f} | {progress['train/n_resampled'].mean():.1f} | {distance:.2f} | "
                f"{run.record['steps_per_second']:.0f} |"
            )
            used.append(run)
    n = n_particles(used[0])
    d_mins = dict.fromkeys(float(run.record["config"]["d_min"]) for run in used)
    uniform = [f"{redrawn_from_uniform(n, action_dim, d_min):.1f} of them at d_min {d_min}" for d_min in d_mins]
    return [
        f"Records: {records_of(used)}, {CHEETAH}.  ",
        describe(used),
        "",
        *table,
        "",
        f"Means redrawn per update: the mean of `train/n_resampled` over the run. One random resampling of {n} uniform "
        f"means (SAP's own `resample_`, 200 draws) redraws {' and '.join(uniform)}.",
    ]


def tuning(journal: str, study: str, shown_trials: int = 10) -> list[str]:
    """
    The trials of an rl-zoo3 optuna study, best first, from its journal file.

    :param journal: the study's journal file
    :param study: the study's name
    :param shown_trials: how many of the best finished trials the table shows
    """
    storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(RESULTS / journal)))
    trials = optuna.load_study(study_name=study, storage=storage).get_trials(deepcopy=False)
    counts = {state.name.lower(): sum(trial.state == state for trial in trials) for state in optuna.trial.TrialState}
    finished = sorted((t for t in trials if t.state == optuna.trial.TrialState.COMPLETE), key=lambda t: -float(t.value or 0))
    lines = [
        f"Study `{study}` in `{shown(RESULTS / journal)}`, rl-zoo3's optimizer with `sb3_sap.zoo.sample_sap_params`. "
        "Value: the last deterministic evaluation's mean over 5 episodes, one unseeded run per trial.",
        "",
        "Trials: " + ", ".join(f"{count} {state}" for state, count in counts.items() if count),
        "",
        "| trial | value | evaluations | minutes | parameters (SAP's keyword arguments) |",
        "|---|---|---|---|---|",
    ]
    for trial in finished[:shown_trials]:
        curve = " ".join(f"{value:.0f}" for _, value in sorted(trial.intermediate_values.items()))
        assert trial.datetime_start is not None and trial.datetime_complete is not None, "a complete trial has both"
        minutes = (trial.datetime_complete - trial.datetime_start).total_seconds() / 60
        converted = convert_sap_params(trial.params)
        policy_kwargs = converted.pop("policy_kwargs")
        net_arch = policy_kwargs["net_arch"]
        # The policy's settings among the others, by name, as the sampler draws them.
        converted.update({key: value for key, value in policy_kwargs.items() if key in POLICY_SETTINGS})
        kwargs = sorted(converted.items())
        cells = [
            f"{key} {value:.3g}" if isinstance(value, float) else f"{key} {value}"
            for key, value in kwargs
            if key != "policy_kwargs"
        ]
        described = ", ".join([*cells, f"net_arch {net_arch}"])
        lines.append(f"| {trial.number} | {trial.value:.0f} | {curve} | {minutes:.0f} | {described} |")
    return lines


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


def run_kinds() -> dict[str, tuple[str, dict[str, Any], int]]:
    """
    :return: each kind of run of the paper's protocol, by its folder in the records: its algorithm, its overrides
        of the hyperparameter file, and how many runs of it the protocol makes
    """
    runs = len(PAPER_TASKS) * len(AUTHORS_SEEDS)
    kinds: dict[str, tuple[str, dict[str, Any], int]] = {"sap": ("sap", {}, runs)}
    kinds.update({algo: (algo, {}, runs) for algo in BASELINES})
    for variant in PAPER_VARIANTS:
        folder, overrides = variant_spec(CHEETAH, variant)
        if folder != "sap":  # a variant that is sap.yml's entry as it is runs once, as ``sap``
            kinds[folder] = ("sap", overrides, len(AUTHORS_SEEDS))
    return kinds


def measured_rates(record: str) -> dict[str, float]:
    """:return: the median steps/s of each kind of run in a rates record (:func:`benchmarks.measure.cost_rates`)"""
    data = json.loads((RESULTS / record).read_text())
    column = data["columns"].index("steps/s (median)")
    return {row[0]: float(row[column]) for row in data["rows"]}


def cost(rates: str) -> list[str]:
    """
    What the paper's protocol would cost in core-hours (one core a run), priced from measured steps/s. An estimate:
    HalfCheetah-v4's rates stand in for Swimmer-v4's, and evaluation time is left out.

    :param rates: the rates record
    """
    measured_at = measured_rates(rates)
    rows = ["| runs | steps/s | hours per run | runs (tasks x seeds) | core-hours |", "|---|---|---|---|---|"]
    total, missing = 0.0, []
    for name, (_, _, runs) in run_kinds().items():
        if name not in measured_at:
            missing.append(name)
            continue
        hours = PAPER_STEPS / measured_at[name] / 3600
        total += hours * runs
        tasks = "both tasks" if runs > len(AUTHORS_SEEDS) else CHEETAH
        rows.append(f"| {name} ({tasks}) | {measured_at[name]:.1f} | {hours:.1f} | {runs} | {hours * runs:,.0f} |")
    rows.append(f"| all | | | | {total:,.0f} |")
    left_out = f" Not measured, so left out of the total: {', '.join(missing)}." if missing else ""
    return [
        f"From `{shown(RESULTS / rates)}` (1 core per run): {PAPER_STEPS:,} steps, {len(AUTHORS_SEEDS)} seeds, "
        f"{' and '.join(PAPER_TASKS)} for every algorithm (HalfCheetah's rates for both), {CHEETAH} for the "
        f"variants. Evaluation time is not counted.{left_out}",
        "",
        *rows,
    ]


def long_runs(records: str, envs: list[str], out: Path | None = None, last: int = 5) -> list[str]:
    """
    Long runs, finished or as far as they went: each run's score (the mean of its last ``last`` evaluations, and the
    last one), SAP's normalised against SAC's of the same seed at the steps both reached, speed and wall time; and
    the learning curves (the paper's Fig. 3c/d) as ``figures/<records' name>.png`` under ``out``.

    :param records: the runs' records, relative to ``benchmarks/results``
    :param envs: the tasks, in order
    :param out: the results folder the figure goes in (None: no figure)
    :param last: how many of the last evaluations the score averages
    :return: the lines of the section
    """
    groups = load_runs(RESULTS / records, running=True)
    runs = [run for (_, env_id), group in groups.items() if env_id in envs for run in group]
    if not runs:
        return [f"Missing: no runs in `{records}` yet (`python -m benchmarks.run ... -f benchmarks/results/{records}`)."]
    rows = [
        f"| task | algorithm | seed | status | steps | score (mean of last {last}) | last | normalised | steps/s | hours | "
        "resumes |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env_id in envs:
        low = random_score(groups, env_id)
        sac_runs = {run.record["seed"]: run for run in groups.get(("sac", env_id), [])}
        for folder in ("sap", "sac", "random"):
            for run in groups.get((folder, env_id), []):
                sac = sac_runs.get(run.record["seed"])
                normalised = "-"
                if folder == "sap" and sac is not None and low is not None:
                    # At the evaluations both runs have: one that is still going is compared where it is.
                    length = min(len(run.returns), len(sac.returns))
                    sap_score, sac_score = run.returns[:length][-last:].mean(), sac.returns[:length][-last:].mean()
                    normalised = f"{(sap_score - low) / (sac_score - low):.2f} at {run.timesteps[length - 1]:,}"
                record = run.record
                seconds = record.get("learn_seconds", 0.0) - record.get("eval_seconds", 0.0)
                seconds -= record.get("checkpoint_seconds", 0.0)
                rate = f"{run.timesteps[-1] / seconds:.0f}" if folder != "random" and seconds > 0 else "-"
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
        "evaluations and checkpoints excluded, two runs side by side with one torch thread each. Normalised: "
        "(SAP - random) / (SAC - random) of the scores, SAC of the same seed.  ",
        f"Machine: {'; '.join(machines)}.  ",
        f"Code: {', '.join(f'`{commit[:7]}{commit[40:]}`' for commit in commits)}.",
    ]
    if out is not None:
        lines += ["", f"![Learning curves](figures/{Path(records).name}.png)"]
        long_run_curves(groups, envs, out / "figures" / f"{Path(records).name}.png")
    return lines
