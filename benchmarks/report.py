"""Tables and figures from the runs' records: the comparison table, rliable's aggregate, the paper's Figs. 1-3.

Usage: ``python -m benchmarks.report [-f benchmarks/results/records] [--out benchmarks/results]``

Writes ``<out>/benchmark.md`` and ``<out>/figures/*.png``. Nothing is trained: what the records lack, the
report lists instead of a figure.
"""

import argparse
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on a cluster node or in CI
import numpy as np
from matplotlib import pyplot as plt
from rliable import library as rly
from rliable import metrics, plot_utils

from benchmarks.common import RESULTS, command_line, machine_description, marked, shown, write_results
from benchmarks.records import (
    BASELINES,
    PROTOCOL,
    REFERENCE_SOURCE,
    Run,
    curve,
    diagnostics_curve,
    label,
    load_runs,
    missing,
    n_particles,
    normalised_scores,
    random_score,
    reference,
)
from benchmarks.run import RECORDS, entry_values, variant_spec

Groups = dict[tuple[str, str], list[Run]]
ABLATION = ("fixed", "grad", "grad+res", "sap")
PARTICLE_COUNTS = ("n16", "n64", "n128")
# Fig. 3c and 3d of the paper: SAP against the baselines on these two tasks.
FIG3CD = {"Swimmer-v4": "fig3c", "HalfCheetah-v4": "fig3d"}


def describe(runs: list[Run]) -> str:
    """:return: budget, seeds, machine and command of a set of runs, for a caption"""
    steps = sorted({run.record["n_timesteps"] for run in runs if run.record["n_timesteps"]})
    seeds = sorted({run.record["seed"] for run in runs})
    machines = sorted({run.record["machine"] for run in runs})
    commands = sorted({run.record["command"] for run in runs})
    # Pendulum-v1 is evaluated more often than the MuJoCo tasks, so one caption can cover several settings.
    eval_freqs = sorted({run.record["eval_freq"] for run in runs})
    eval_episodes = sorted({run.record["eval_episodes"] for run in runs})
    return (
        f"Budget: {', '.join(f'{s:,}' for s in steps) or '-'} steps; seeds {seeds}; "
        f"evaluation every {' or '.join(f'{f:,}' for f in eval_freqs)} steps, "
        f"{' or '.join(str(e) for e in eval_episodes)} episodes.  \n"
        f"Machine: {'; '.join(machines)} (1 thread per run).  \nRuns made by: " + "; ".join(f"`{c}`" for c in commands)
    )


def budget_rule(runs: list[Run]) -> str:
    changes = {f"{key} {old:,} -> {new:,}" for run in runs for key, (old, new) in run.record["budget_rule"].items()}
    return ", ".join(sorted(changes)) or "-"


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
            rows.append(
                f"| {env_id} | {label(folder)} | {np.mean(finals):.1f} ± {np.std(finals):.1f} | {len(runs)} | "
                f"{np.mean(rates):.0f} | {f'{size:,}' if size else '-'} | {budget_rule(runs)} |"
                if rates
                else f"| {env_id} | {label(folder)} | {np.mean(finals):.1f} ± {np.std(finals):.1f} | {len(runs)} | - | - | - |"
            )
    return rows


def save_figure(fig: plt.Figure, path: Path, runs: list[Run], shade: str = "± 1 std over seeds") -> None:
    steps = sorted({run.record["n_timesteps"] for run in runs if run.record["n_timesteps"]})
    seeds = sorted({run.record["seed"] for run in runs})
    footer = f"budget {', '.join(f'{s:,}' for s in steps)} steps; seeds {seeds}; shade: {shade}; {command_line()}"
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


def particles_figure(groups: Groups, env_id: str, path: Path) -> list[Run]:
    """Fig. 1: mean distance between particles and close pairs (% of pairs) over training."""
    folders = [folder for folder, env in groups if env == env_id and folder.startswith("sap")]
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

    def iqm_and_mean(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    with global_numpy_seed(0):
        points, intervals = rly.get_interval_estimates(scores, iqm_and_mean, reps=reps)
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
        entry = entry_values(env_id)
        draw = partial(curves_figure, groups, ablation, env_id, title="Ablation")
        add(f"Fig. 2: ablation, {env_id}", f"fig2_{env_id}", draw, f"the ablation variants on {env_id}")
        # The entry's own N beside the paper's three counts shows the trend from the default, once there is one.
        shown_counts = [*counts, "sap"] if any(groups.get((folder, env_id)) for folder in counts) else counts
        entry_label = {"sap": f"SAP N={entry.get('n_particles')} (sap.yml)"}
        draw = partial(curves_figure, groups, shown_counts, env_id, title="Number of particles", labels=entry_label)
        add(f"Fig. 3a/b: number of particles, {env_id}", f"fig3ab_{env_id}", draw, f"SAP with N = 16, 64, 128 on {env_id}")
        lines += [
            f"The variants of Figs. 2 and 3a/b change only the settings they name in sap.yml's {env_id} entry "
            f"(N = {entry.get('n_particles')}, d_min {entry.get('d_min')}, resampling {entry.get('resampling')!r}), "
            'so "sap" is the entry itself and every particle count keeps the entry\'s d_min.',
            "",
        ]
    for env_id in [*FIG3CD, *(env for env in envs if env not in FIG3CD)]:
        figure = FIG3CD.get(env_id)
        title = f"Fig. {figure[3:]}: SAP against the baselines" if figure else "SAP against the baselines"
        draw = partial(curves_figure, groups, ["sap", *BASELINES], env_id, title=title)
        add(f"{title}, {env_id}", f"{figure or 'curves'}_{env_id}", draw, f"SAP or a baseline on {env_id}")
    return lines


def readme_figures(out: Path, runs: list[Run]) -> list[str]:
    """:return: Fig. 3c/d for the README, with image paths from the repository root"""
    found = [f"{name}_{env}" for env, name in FIG3CD.items() if (out / "figures" / f"{name}_{env}.png").exists()]
    body = [f"![{name}]({shown(out)}/figures/{name}.png)" for name in found]
    body = (
        [*body, "", describe(runs)]
        if found
        else ["Fig. 3c/d: missing (no records of SAP or a baseline on Swimmer-v4 or HalfCheetah-v4)."]
    )
    return ["## Fig. 3c/d for the README (paths from the repository root)", "", *marked("fig3cd", body)]


def report(log_folder: Path, out: Path, reps: int = 10_000) -> Path:
    """
    :param log_folder: the runs' records (rl-zoo3's ``-f`` folder)
    :param out: folder of ``benchmark.md`` and ``figures/``
    :param reps: bootstrap samples of rliable's intervals
    :return: the path of ``benchmark.md``
    """
    groups = load_runs(log_folder)
    envs = sorted({env for _, env in groups}, key=lambda env: (env not in PROTOCOL, env))
    all_runs = [run for runs in groups.values() for run in runs]
    main_folders = ["sap", *BASELINES, "random"]
    variants = sorted(folder for folder, _ in groups if folder.startswith("sap-"))
    lines = [
        "# Benchmark: SAP against SB3's and sb3-contrib's algorithms, with rl-zoo3's settings",
        "",
        f"Command: `{command_line()}` (from the records in `{shown(log_folder)}`)  ",
        f"Report made on: {machine_description()}",
        "",
        "Final return: the mean over evaluation episodes of each run's last evaluation (rl-zoo3's EvalCallback, "
        "deterministic actions), then mean ± std over seeds. steps/s: training steps per second of wall time, "
        "evaluations excluded, one torch thread per run. Parameters: trained parameters, target networks not counted "
        "(see params.md). Below a task's n_timesteps, every off-policy algorithm's learning_starts is capped at a "
        "tenth of the budget; the last column says what that changed.",
        "",
    ]
    if not all_runs:
        empty = [f"Missing: no finished runs in `{shown(log_folder)}`. Run `python -m benchmarks.run` first."]
        lines += ["## Main table", "", *marked("main-table", empty), "", "## Aggregate (rliable)", ""]
        lines += [*marked("aggregate", empty), "", *readme_figures(out, []), ""]
    else:
        # Each record's steps/s is its own run's, made two side by side on a shared VM whose speed changes by up to
        # 4x between phases: it does not compare algorithms, throughput.py's one-process measurement does.
        caveat = (
            "steps/s: each run's own, two runs side by side, at whatever speed this shared VM had then (it changes by "
            "up to 4x): not a comparison of speeds, which `benchmarks/results/throughput.md` makes in one process."
        )
        main = [describe(all_runs), "", *table(groups, main_folders, envs), "", caveat]
        lines += ["## Main table", "", *marked("main-table", main), ""]
        if variants:
            lines += ["## SAP variants", "", *table(groups, ["sap", *variants], envs), ""]
        lines += ["## Aggregate (rliable)", "", *marked("aggregate", aggregate(groups, envs, out, reps)), ""]
        lines += ["## Figures", "", *figures(groups, envs, out)]
        lines += [
            *readme_figures(out, [run for env in FIG3CD for f in ["sap", *BASELINES] for run in groups.get((f, env), [])]),
            "",
        ]
    gaps = missing(groups)
    lines += ["## Missing from the short protocol", "", *(gaps or ["Nothing: every run of the protocol has a record."])]
    path = out / "benchmark.md"
    write_results(path, lines)
    return path


def main(argv: list[str] | None = None) -> Path:
    """:param argv: command-line arguments"""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-f", "--log-folder", type=Path, default=RECORDS)
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--reps", type=int, default=10_000, help="bootstrap samples of the intervals")
    args = parser.parse_args(argv)
    return report(args.log_folder, args.out, args.reps)


if __name__ == "__main__":
    main()
