"""The figures of the paper study's report from its runs: learning curves, particle diversity, rliable's aggregate.

Each function draws what the records hold and says what they lack; :mod:`benchmarks.report` puts the sections
together. Nothing here trains.
"""

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on a cluster node or in CI
import numpy as np
import pandas as pd
from matplotlib import pyplot as plt
from rliable import library as rly
from rliable import metrics, plot_utils

from benchmarks.common import REGENERATE
from benchmarks.protocol import (
    ABLATION,
    BASELINES,
    CHEETAH,
    PARTICLE_COUNTS,
    PROTOCOL,
    entry_values,
    flat_config,
    variant_spec,
)
from benchmarks.records import (
    REFERENCE_SOURCE,
    Run,
    curve,
    describe,
    diagnostics_curve,
    label,
    n_particles,
    normalised_scores,
    random_score,
    reference,
    sap_folders,
)

Groups = dict[tuple[str, str], list[Run]]
# Fig. 3c and 3d of the paper: SAP against the baselines on these two tasks.
FIG3CD = {"Swimmer-v4": "fig3c", CHEETAH: "fig3d"}


def save_figure(fig: plt.Figure, path: Path, runs: list[Run], shade: str = "± 1 std over seeds") -> None:
    steps = sorted({run.record["n_timesteps"] for run in runs if run.record["n_timesteps"]})
    seeds = sorted({run.record["seed"] for run in runs})
    footer = f"budget {', '.join(f'{s:,}' for s in steps)} steps; seeds {seeds}; shade: {shade}; {REGENERATE}"
    fig.text(0.01, -0.06, footer, fontsize=7, ha="left", va="top")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def plot_curves(
    ax: plt.Axes, groups: Groups, folders: list[str], env_id: str, labels: dict[str, str] | None = None
) -> list[Run]:
    """
    Each folder's evaluation return over training: mean over seeds, shaded ± one std.

    :param labels: legend names that replace ``records.label``'s for some folders
    """
    labels = labels or {}
    used = []
    for folder in dict.fromkeys(folders):
        runs = groups.get((folder, env_id))
        if not runs:
            continue
        steps, mean, std = curve(runs)
        ax.plot(steps, mean, label=f"{labels.get(folder, label(folder))} ({len(runs)})")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        used += runs
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(env_id)
    if used:
        ax.legend(fontsize=7, title="algorithm (seeds)", title_fontsize=7)
    return used


def curves_figure(
    groups: Groups, folders: list[str], env_id: str, path: Path, title: str = "", labels: dict[str, str] | None = None
) -> list[Run]:
    fig, ax = plt.subplots(figsize=(6, 4))
    runs = plot_curves(ax, groups, folders, env_id, labels)
    ax.set_title(f"{title}: {env_id}")
    if runs:
        save_figure(fig, path, runs)
    plt.close(fig)
    return runs


def long_run_curves(groups: Groups, envs: list[str], path: Path) -> None:
    """The paper's Fig. 3c/d for long runs: each run's evaluation return, as far as it went, and the random policy's."""
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4), squeeze=False)
    runs = []
    for ax, env_id in zip(axes[0], envs, strict=True):
        for folder in (*sap_folders(groups, [env_id]), "sac"):
            color = long_run_color(folder)
            for index, run in enumerate(groups.get((folder, env_id), [])):
                name = f"{label(folder)}, seed {run.record['seed']}"
                ax.plot(run.timesteps, run.returns, color=color, alpha=1.0 - 0.25 * index, label=name)
                runs.append(run)
        low = random_score(groups, env_id)
        if low is not None:
            ax.axhline(low, color="grey", linestyle="--", label="random policy")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("evaluation return")
        ax.set_title(env_id)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    save_figure(fig, path, runs, shade="none, one line per run")


def long_run_color(folder: str) -> str:
    """:return: a long run's colour: SAP's defaults blue, a variant of them green, SAC orange"""
    return {"sap": "tab:blue", "sac": "tab:orange"}.get(folder, "tab:green")


# What a long run's training log shows beside its returns: SAP's and SAC's critic loss and alpha; SAP's Q, its
# particles (the paper's Fig. 1 spread, the bounds) and what acting's refinement adds.
LONG_RUN_DIAGNOSTICS = (
    ("train/critic_loss", "critic loss (log)", ("sap", "sac"), True),
    ("train/ent_coef", "alpha (log)", ("sap", "sac"), True),
    ("train/q_mean", "SAP: mean Q of the batch; dashed, what its returns predict", ("sap",), False),
    ("train/particle_mean_distance", "SAP: mean distance between particle means", ("sap",), False),
    ("train/particle_on_bound", "SAP: particles with a mean on a bound", ("sap",), False),
    ("train/refine_gain", "SAP: Q that refinement adds to the best particle", ("sap",), False),
)
# The figure's panels per row: the returns, then the diagnostics.
DIAGNOSTICS_COLUMNS = 4


def predicted_soft_value(progress: pd.DataFrame, gamma: float) -> pd.DataFrame:
    """
    :return: the soft value that a run's training episodes predict, ``(r + alpha H) / (1 - gamma)`` with ``r`` the mean
        reward per step of the recent episodes and ``alpha H`` the entropy bonus of the soft target at each step
        (``alpha * logsumexp(Q / alpha) = E_pi[Q] + alpha H(pi)``), against the steps
    """
    keys = ["time/total_timesteps", "rollout/ep_rew_mean", "rollout/ep_len_mean", "train/ent_coef", "train/policy_entropy"]
    rows = progress[keys].dropna()
    reward = rows["rollout/ep_rew_mean"] / rows["rollout/ep_len_mean"]
    bonus = rows["train/ent_coef"] * rows["train/policy_entropy"]
    return pd.DataFrame({"steps": rows["time/total_timesteps"], "value": (reward + bonus) / (1 - gamma)})


def long_run_diagnostics(groups: Groups, env_id: str, path: Path) -> list[Run]:
    """A long run's training log over its steps (one point per logged episode): what to read where its returns fall."""
    # Each run's log read once: it comes out of the study's archive.
    folders = (*sap_folders(groups, [env_id]), "sac")
    logs = {id(run): (run, run.progress()) for folder in folders for run in groups.get((folder, env_id), [])}
    runs = [run for run, progress in logs.values() if progress is not None]
    if not runs:
        return []
    n_rows = math.ceil((1 + len(LONG_RUN_DIAGNOSTICS)) / DIAGNOSTICS_COLUMNS)
    fig, grid = plt.subplots(n_rows, DIAGNOSTICS_COLUMNS, figsize=(4.2 * DIAGNOSTICS_COLUMNS, 3.4 * n_rows), squeeze=False)
    axes = list(grid.flat)[: 1 + len(LONG_RUN_DIAGNOSTICS)]
    for unused in list(grid.flat)[len(axes) :]:
        unused.axis("off")
    for run in runs:
        folder, name = run.record["folder"], f"{label(run.record['folder'])}, seed {run.record['seed']}"
        algo, color = ("sap" if folder.startswith("sap") else folder), long_run_color(folder)
        axes[0].plot(run.timesteps, run.returns, color=color, label=name)
        progress = logs[id(run)][1]
        assert progress is not None
        for ax, (key, title, algos, log) in zip(axes[1:], LONG_RUN_DIAGNOSTICS, strict=True):
            if algo in algos and key in progress:
                rows = progress[["time/total_timesteps", key]].dropna()
                ax.plot(rows["time/total_timesteps"], rows[key], color=color, linewidth=0.8)
                ax.set_yscale("log" if log else "linear")
                if key == "train/q_mean" and "gamma" in run.record["config"]:
                    predicted = predicted_soft_value(progress, float(run.record["config"]["gamma"]))
                    ax.plot(predicted["steps"], predicted["value"], color=color, linewidth=0.8, linestyle="--")
            ax.set_title(title, fontsize=9)
    axes[0].set_title(f"evaluation return, {env_id}", fontsize=9)
    axes[0].legend(fontsize=7)
    for ax in axes:
        ax.set_xlabel("environment steps", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    save_figure(fig, path, runs, shade="none, one line per run")
    return runs


def particles_figure(groups: Groups, env_id: str, path: Path) -> list[Run]:
    """Fig. 1: mean distance between particles and close pairs (% of pairs) over training."""
    folders = sap_folders(groups, [env_id])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    used = []
    for folder in folders:
        runs = groups[(folder, env_id)]
        resampling = runs[0].record["config"].get("resampling", "random")
        name = f"{label(folder)} (resampling: {resampling}, {len(runs)})"
        n_pairs = n_particles(runs[0]) * (n_particles(runs[0]) - 1) / 2
        for ax, key, scale in zip(axes, ("particle_mean_distance", "particle_close_pairs"), (1.0, 100 / n_pairs), strict=True):
            found = diagnostics_curve(runs, f"train/{key}")
            if found is None:
                continue
            steps, mean, std = found
            ax.plot(steps, mean * scale, label=name)
            ax.fill_between(steps, (mean - std) * scale, (mean + std) * scale, alpha=0.2)
            used += runs if key == "particle_mean_distance" else []
    axes[0].set_ylabel("mean distance between particle means")
    axes[1].set_ylabel("close pairs (% of pairs, distance < d_min)")
    for ax in axes:
        ax.set_xlabel("environment steps")
        if ax.get_lines():
            ax.legend(fontsize=7)
    fig.suptitle(f"Particle diversity over training: {env_id}")
    if used:
        save_figure(fig, path, used)
    plt.close(fig)
    return used


@contextmanager
def global_numpy_seed(seed: int) -> Iterator[None]:
    """
    Seed numpy's global generator for the block, then put back the caller's state.

    rliable's ``StratifiedBootstrap`` draws its resamples from the global generator and ignores its ``random_state``,
    so only this keeps the committed intervals the same from one regeneration to the next.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def iqm_and_mean(scores: dict[str, np.ndarray], reps: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """:return: rliable's IQM and mean of each (runs x tasks) score matrix, and their 95% stratified bootstrap intervals"""
    with global_numpy_seed(0):
        return rly.get_interval_estimates(
            scores, lambda x: np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)]), reps=reps
        )


def aggregate(groups: Groups, envs: list[str], out: Path, reps: int) -> list[str]:
    """rliable's IQM and mean of normalised scores with 95% stratified bootstrap intervals, and the profile."""
    folders = [folder for folder in ("sap", *BASELINES) if any((folder, env) in groups for env in envs)]
    scores, tasks, notes = normalised_scores(groups, folders, envs)
    lines = [
        "Normalised score: (final return - random) / (reference - random). The random score is the mean return of "
        "the benchmark's own random-policy runs; the reference is " + REFERENCE_SOURCE + ":",
        "",
        "| task | random (measured) | reference | reference source |",
        "|---|---|---|---|",
    ]
    for env_id in envs:
        found, low = reference(env_id), random_score(groups, env_id)
        lines.append(
            f"| {env_id} | {'-' if low is None else f'{low:.1f}'} | {'-' if found is None else found[0]} | "
            f"{'-' if found is None else found[1]} |"
        )
    lines.append("")
    if not scores:
        return [*lines, "Missing: no algorithm has runs on a task with a random score and a reference.", *notes]

    points, intervals = iqm_and_mean(scores, reps)
    lines += [
        f"Tasks: {', '.join(tasks)}; {reps:,} stratified bootstrap samples.",
        "",
        "| algorithm | IQM [95% CI] | mean [95% CI] | runs x tasks |",
        "|---|---|---|---|",
    ]
    for name, point in points.items():
        low, high = intervals[name]
        lines.append(
            f"| {name} | {point[0]:.2f} [{low[0]:.2f}, {high[0]:.2f}] | {point[1]:.2f} [{low[1]:.2f}, {high[1]:.2f}] | "
            f"{scores[name].shape[0]} x {scores[name].shape[1]} |"
        )
    runs = [run for folder in folders for env in tasks for run in groups.get((folder, env), [])]
    fig, _ = plot_utils.plot_interval_estimates(points, intervals, metric_names=["IQM", "Mean"], algorithms=list(points))
    save_figure(fig, out / "figures" / "aggregate.png", runs, shade="95% stratified bootstrap CI")
    every = np.concatenate([s.ravel() for s in scores.values()])
    taus = np.linspace(min(0.0, every.min()), max(1.2, every.max()), 61)
    with global_numpy_seed(0):
        profiles, profile_cis = rly.create_performance_profile(scores, taus, reps=reps)
    fig, ax = plt.subplots(figsize=(7, 4))
    plot_utils.plot_performance_profiles(profiles, taus, performance_profile_cis=profile_cis, ax=ax)
    ax.legend(handles=ax.get_lines()[: len(profiles)], labels=list(profiles), fontsize=7)
    save_figure(fig, out / "figures" / "performance_profile.png", runs, shade="95% stratified bootstrap CI")
    return [*lines, *([""] + [f"Left out: {note}" for note in notes] if notes else [])]


def figure_section(title: str, name: str, runs: list[Run], wanted: str) -> list[str]:
    if not runs:
        return [f"### {title}", "", f"Missing: no records of {wanted}.", ""]
    return [f"### {title}", "", f"![{title}](figures/{name}.png)", "", describe(runs), ""]


def figures(groups: Groups, envs: list[str], out: Path) -> list[str]:
    """:return: the report's figure sections; each figure is drawn from whatever records there are"""
    lines: list[str] = []

    def add(title: str, name: str, draw: Callable[[Path], list[Run]], wanted: str) -> None:
        lines.extend(figure_section(title, name, draw(out / "figures" / f"{name}.png"), wanted))

    for env_id in envs:
        add(
            f"Fig. 1: particle diversity, {env_id}",
            f"fig1_{env_id}",
            partial(particles_figure, groups, env_id),
            f"SAP on {env_id}",
        )
    variant_envs = [env for env, protocol in PROTOCOL.items() if protocol["variants"]]
    variant_envs += [
        env for env in envs if env not in variant_envs and any(f.startswith("sap-") for f, e in groups if e == env)
    ]
    for env_id in variant_envs:
        ablation = [variant_spec(env_id, variant)[0] for variant in ABLATION]
        counts = [variant_spec(env_id, variant)[0] for variant in PARTICLE_COUNTS]
        # Not the authors' settings: at a short budget those barely learn (benchmarks/results/diagnosis.md), and a
        # user's run starts from the entry.
        runs = groups.get(("sap", env_id), [])
        # The entry as the runs had it (their record's config), which a later change of sap.yml does not rewrite.
        entry = entry_values(env_id) | (flat_config(runs[0].record.get("config", {})) if runs else {})
        draw = partial(curves_figure, groups, ablation, env_id, title="Ablation")
        add(f"Fig. 2: ablation, {env_id}", f"fig2_{env_id}", draw, f"the ablation variants on {env_id}")
        # The entry's own N beside the paper's three counts shows the trend from the default, once there is one.
        shown_counts = [*counts, "sap"] if any(groups.get((folder, env_id)) for folder in counts) else counts
        entry_label = {"sap": f"SAP N={entry.get('n_particles')} (sap.yml)"}
        draw = partial(curves_figure, groups, shown_counts, env_id, title="Number of particles", labels=entry_label)
        add(f"Fig. 3a/b: number of particles, {env_id}", f"fig3ab_{env_id}", draw, f"SAP with N = 16, 64, 128 on {env_id}")
        lines += [
            f"The variants of Figs. 2 and 3a/b change only the settings they name in sap.yml's {env_id} entry as the "
            f"runs had it (N = {entry.get('n_particles')}, d_min {entry.get('d_min')}, "
            f"resampling {entry.get('resampling')!r}), "
            'so "sap" is the entry itself and every particle count keeps the entry\'s d_min.',
            "",
        ]
    for env_id in [*FIG3CD, *(env for env in envs if env not in FIG3CD)]:
        figure = FIG3CD.get(env_id)
        title = f"Fig. {figure[3:]}: SAP against the baselines" if figure else "SAP against the baselines"
        draw = partial(curves_figure, groups, ["sap", *BASELINES], env_id, title=title)
        add(f"{title}, {env_id}", f"{figure or 'curves'}_{env_id}", draw, f"SAP or a baseline on {env_id}")
    return lines
