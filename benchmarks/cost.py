"""What the paper's protocol would cost, in core-hours, estimated from the measured steps/s of throughput.md.

Usage: ``python -m benchmarks.cost``. It reads the speed table of ``benchmarks/results/throughput.md``
(one process, 2 threads, on this machine) and writes ``benchmarks/results/cost.md``. An estimate, not a
measurement of the runs themselves: HalfCheetah-v4's rates stand in for Swimmer-v4 too, and the Fixed, Grad
and Grad + Res variants are taken at the rate of SAP's defaults, on which they are built. The N = 16, 64 and 128
variants of Fig. 3a/b, built on the same entry, have no measured rate and are left out, as PPO, TRPO, TQC and CrossQ are.
"""

import argparse
import re
from pathlib import Path

from benchmarks.common import RESULTS, marked, marked_sections, provenance, shown, write_results

STEPS = 1_000_000
SEEDS = 5
TASKS = 2  # Swimmer-v4 and HalfCheetah-v4
# Each row of the protocol: the speed table's model, how many tasks it runs on, and what it stands for.
PROTOCOL = (
    ("SAC", TASKS, "SAC"),
    ("TD3", TASKS, "TD3"),
    ("DDPG", TASKS, "DDPG"),
    # SAP takes sap.yml, whose entries for both tasks are SAP's defaults; the variants are built on them.
    ("SAP defaults (", TASKS, "SAP (sap.yml: its defaults)"),
    ("SAP defaults (", 3, "Fixed, Grad, Grad + Res on HalfCheetah-v4"),
)
# Machine-hours of a run count as core-hours times this: each measured run used both cores.
CORES_PER_RUN = 2


def speeds(throughput: Path) -> dict[str, float]:
    """:return: the median steps/s of each model of the speed section"""
    section = marked_sections(throughput.read_text())["speed"]
    rows = re.findall(r"^\| ([^|]+?) \| ([0-9.]+) \|", section, flags=re.M)
    return {name: float(rate) for name, rate in rows}


def rate(table: dict[str, float], prefix: str) -> float:
    matches = [value for name, value in table.items() if name.startswith(prefix)]
    if len(matches) != 1:
        raise KeyError(f"expected one model named {prefix!r}... in the speed table, found {len(matches)}")
    return matches[0]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--throughput", type=Path, default=RESULTS / "throughput.md")
    parser.add_argument("--out", type=Path, default=RESULTS / "cost.md")
    args = parser.parse_args(argv)
    table = speeds(args.throughput)
    rows = ["| runs | steps/s | hours per run | runs (tasks x seeds) | core-hours |", "|---|---|---|---|---|"]
    total = 0.0
    for model, tasks, label in PROTOCOL:
        steps_per_second = rate(table, model)
        hours = STEPS / steps_per_second / 3600
        core_hours = hours * tasks * SEEDS * CORES_PER_RUN
        total += core_hours
        rows.append(f"| {label} | {steps_per_second:.1f} | {hours:.1f} | {tasks * SEEDS} | {core_hours:.0f} |")
    rows.append(f"| all | | | | {total:.0f} |")
    lines = [
        "# The paper's protocol: an estimate of its cost",
        "",
        *provenance(
            f"From the speed table of {shown(args.throughput)} ({CORES_PER_RUN} threads per run): {STEPS:,} steps, "
            f"{SEEDS} seeds, Swimmer-v4 and HalfCheetah-v4 (HalfCheetah's rates for both). PPO, TRPO, TQC and CrossQ "
            "and SAP's N = 16, 64 and 128 variants have no measured rate and are left out, so the total is a lower bound."
        ),
        "",
        *marked("cost", rows),
    ]
    write_results(args.out, lines)


if __name__ == "__main__":
    main()
