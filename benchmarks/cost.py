"""What the paper's protocol would cost, in core-hours, from the measured steps/s of each kind of run it makes.

Usage: ``python -m benchmarks.cost measure [--rounds 3] [--seconds 3]``, then ``python -m benchmarks.cost``.

``measure`` times every kind of run of the protocol on HalfCheetah-v4, built as ``benchmarks.run`` builds it:
rl-zoo3's ExperimentManager with each baseline's zoo entry, sap.yml's entry for SAP, and the Fig. 2/3a-b
variants' overrides on it. All models live in one process with one torch thread, as each run of
``benchmarks.run`` has (locally and as a Ray task of one CPU). Each is first run past
``learning_starts`` (lowered to ``--learning-starts``: it only delays the timed part), then the models take
turns: in each round every model trains for at least ``--seconds``, in whole slices (50 steps off-policy, one
rollout and its update on-policy), timed. A model's figure is the median over rounds. It writes the
``cost-rates`` section of ``benchmarks/results/cost.md``.

The default command prices the protocol from that section (1M steps, the authors' five seeds, Swimmer-v4 and
HalfCheetah-v4 for every algorithm, HalfCheetah-v4 for the variants) and writes the ``cost`` section. An
estimate, not a measurement of the runs themselves: HalfCheetah-v4's rates stand in for Swimmer-v4's, and
evaluation time is left out.
"""

import argparse
import re
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from benchmarks.common import RESULTS, command_line, marked_sections, provenance, shown, timed_rounds, write_results
from benchmarks.run import variant_spec
from benchmarks.training import RunSpec, zoo_manager

ENV_ID = "HalfCheetah-v4"
STEPS = 1_000_000
SEEDS = 5
TASKS = 2  # Swimmer-v4 and HalfCheetah-v4
BASELINES = ("sac", "td3", "ddpg", "tqc", "crossq", "ppo", "trpo")
# The Fig. 2 ablation and the Fig. 3a/b particle counts run on HalfCheetah-v4 alone.
PROTOCOL_VARIANTS = ("fixed", "grad", "grad+res", "sap", "n16", "n64", "n128")
OFF_POLICY_SLICE = 50
# A run takes one core, as in benchmarks.run's pool and its Ray tasks.
CORES_PER_RUN = 1
HEADINGS = {"cost-rates": "## Steps per second of each kind of run", "cost": "## The protocol's cost"}


def run_kinds() -> dict[str, tuple[str, dict[str, Any], int]]:
    """
    :return: each kind of run of the protocol, by its folder in the records: its algorithm, its overrides of
        the hyperparameter file, and how many runs of it the protocol makes
    """
    kinds: dict[str, tuple[str, dict[str, Any], int]] = {"sap": ("sap", {}, TASKS * SEEDS)}
    kinds.update({algo: (algo, {}, TASKS * SEEDS) for algo in BASELINES})
    for variant in PROTOCOL_VARIANTS:
        folder, overrides = variant_spec(ENV_ID, variant)
        if folder != "sap":  # a variant that is sap.yml's entry as it is runs once, as ``sap``
            kinds[folder] = ("sap", overrides, SEEDS)
    return kinds


def build_model(folder: str, algo: str, overrides: dict[str, Any], learning_starts: int, workdir: Path) -> BaseAlgorithm:
    """:return: the model that ``benchmarks.run`` would train for this kind of run, seed 0, warm-up lowered"""
    from rl_zoo3.utils import ALGOS

    hyperparams = dict(overrides)
    if issubclass(ALGOS[algo], OffPolicyAlgorithm):
        hyperparams["learning_starts"] = learning_starts
    spec = RunSpec(algo, ENV_ID, 0, budget=None, eval_freq=10**9, eval_episodes=1, folder=folder, hyperparams=hyperparams)
    model, _ = zoo_manager(spec, workdir / folder).setup_experiment()
    return model


def slice_steps(model: BaseAlgorithm) -> int:
    """:return: the steps of one timed slice: whole rollouts for an on-policy model, so that its update is timed"""
    if isinstance(model, OffPolicyAlgorithm):
        return OFF_POLICY_SLICE
    return model.n_steps * model.n_envs  # type: ignore[attr-defined]


def timed_rate(model: BaseAlgorithm, seconds: float) -> float:
    """:return: steps/s over whole slices, for at least ``seconds``"""
    per_slice = slice_steps(model)
    steps, start = 0, time.perf_counter()
    while True:
        model.learn(per_slice, reset_num_timesteps=False)
        steps += per_slice
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps / elapsed


def measure(args: argparse.Namespace) -> list[str]:
    kinds = {name: kind for name, kind in run_kinds().items() if not args.only or name in args.only}
    with tempfile.TemporaryDirectory() as workdir:
        models = {}
        for name, (algo, overrides, _) in kinds.items():
            models[name] = build_model(name, algo, overrides, args.learning_starts, Path(workdir))
            warm_up = args.learning_starts if isinstance(models[name], OffPolicyAlgorithm) else 0
            models[name].learn(warm_up + slice_steps(models[name]))
            print(f"warmed up {name}", flush=True)
        rates = timed_rounds(models, args.rounds, lambda model: timed_rate(model, args.seconds))
    reference = statistics.median(rates["sac"]) if "sac" in rates else None
    lines = [
        *provenance(
            f"{ENV_ID}, seed 0, one process, models in turn: {args.rounds} rounds of at least {args.seconds:g} s of "
            f"training per model, after a warm-up of {args.learning_starts} steps (off-policy) and one slice. "
            "Figures are medians over rounds."
        ),
        "",
        "| run | overrides of its file | steps/s (median) | min | max | / SAC |",
        "|---|---|---|---|---|---|",
    ]
    for name, (_, overrides, _) in kinds.items():
        median = statistics.median(rates[name])
        ratio = f"{median / reference:.2f}x" if reference else "-"
        shown_overrides = ", ".join(f"{key}={value}" for key, value in overrides.items()) or "-"
        lines.append(
            f"| {name} | {shown_overrides} | {median:.1f} | {min(rates[name]):.1f} | {max(rates[name]):.1f} | {ratio} |"
        )
    return lines


def measured_rates(path: Path) -> dict[str, float]:
    """:return: the median steps/s of each kind of run in the ``cost-rates`` section of ``path``"""
    sections = marked_sections(path.read_text()) if path.exists() else {}
    if "cost-rates" not in sections:
        raise SystemExit(f"{shown(path)} has no measured rates yet: run python -m benchmarks.cost measure first")
    section = sections["cost-rates"]
    rows = re.findall(r"^\| ([^|]+?) \| [^|]+ \| ([0-9.]+) \|", section, flags=re.M)
    return {name: float(rate) for name, rate in rows}


def price(args: argparse.Namespace) -> list[str]:
    source = args.rates or args.out
    rates = measured_rates(source)
    rows = ["| runs | steps/s | hours per run | runs (tasks x seeds) | core-hours |", "|---|---|---|---|---|"]
    total = 0.0
    missing = []
    for name, (_, _, runs) in run_kinds().items():
        if name not in rates:
            missing.append(name)
            continue
        hours = STEPS / rates[name] / 3600
        core_hours = hours * runs * CORES_PER_RUN
        total += core_hours
        tasks = "both tasks" if runs == TASKS * SEEDS else ENV_ID
        rows.append(f"| {name} ({tasks}) | {rates[name]:.1f} | {hours:.1f} | {runs} | {core_hours:,.0f} |")
    rows.append(f"| all | | | | {total:,.0f} |")
    left_out = f" Not measured, so left out of the total: {', '.join(missing)}." if missing else ""
    return [
        # Arithmetic on the rates: the machine that measured them is the one the rates section names.
        f"Command: `{command_line()}`  ",
        f"From the cost-rates section of {shown(source)} ({CORES_PER_RUN} core per run): "
        f"{STEPS:,} steps, {SEEDS} seeds, "
        f"Swimmer-v4 and HalfCheetah-v4 for every algorithm (HalfCheetah's rates for both), HalfCheetah-v4 for the "
        f"variants. Evaluation time is not counted.{left_out}",
        "",
        *rows,
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("part", nargs="?", choices=["measure", "price"], default="price")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--only", nargs="+", help="measure only these kinds of run (folder names, e.g. sac sap-n16)")
    parser.add_argument("--out", type=Path, default=RESULTS / "cost.md")
    parser.add_argument("--rates", type=Path, default=None, help="price from this file's rates (default: --out)")
    args = parser.parse_args(argv)
    section = "cost-rates" if args.part == "measure" else "cost"
    if args.part == "measure":
        threads = th.get_num_threads()
        # Two threads beside a busy core can run 50 times slower than one; benchmarks.run's runs have one each.
        th.set_num_threads(1)
        try:
            lines = measure(args)
        finally:
            th.set_num_threads(threads)
    else:
        lines = price(args)
    title = "The paper's protocol: an estimate of its cost"
    write_results(args.out, lines, section=section, title=title, heading=HEADINGS[section])
    if args.part == "measure":
        print(f"now run python -m benchmarks.cost --out {shown(args.out)}")


if __name__ == "__main__":
    main()
