"""Every table of ``benchmarks/results``, declared once: which study's file and section, which kind, from which runs.

:mod:`benchmarks.report` reads this list and writes each section; a file's text outside its sections (headings,
written findings) is kept as it is. To add a table: make its runs (``python -m benchmarks.run ... --study <study>``,
or ``python -m benchmarks.measure ...`` for a timing), add a :class:`Table` here, run ``python -m benchmarks all``.
A kind is a function of :mod:`benchmarks.tables` (``benchmark`` is the report itself); its options are that
function's keyword arguments, with studies relative to ``benchmarks/results``.
"""

from dataclasses import dataclass, field
from typing import Any

from benchmarks.protocol import CHEETAH, SUITE


@dataclass(frozen=True)
class Table:
    """
    One marked section of a results file.

    :param file: the results file, relative to ``benchmarks/results``
    :param section: the section's name (its markers ``<!-- section -->``)
    :param kind: the function that draws it
    :param options: that function's keyword arguments
    :param note: a sentence after the table
    """

    file: str
    section: str
    kind: str
    options: dict[str, Any] = field(default_factory=dict)
    note: str = ""


def measured(study: str, section: str, measure: str | None = None) -> Table:
    """
    :param study: the study's folder, which holds the measurement record and the section's file (``README.md``)
    :param measure: the subcommand of ``python -m benchmarks.measure`` that re-measures it (None: a measurement made
        by a script of its own, kept as it printed it)
    :return: a table kept as its measurement printed it, in ``<study>/<section>.json``
    """
    note = f"Re-measured by `python -m benchmarks.measure {measure}`." if measure else PAST_MEASUREMENT
    return Table(f"{study}/README.md", section, "measured", {"record": f"{study}/{section}.json"}, note)


PAST_MEASUREMENT = (
    "Measured by a script of its own, before every study that trains went through `python -m benchmarks.run`; the "
    "table is kept as it printed it. A re-run is a grid of `benchmarks.run`, with `-params` for the settings compared."
)


def suite(study: str, budgets: dict[str, int] = SUITE) -> Table:
    """:return: the section of a study's README that normalises its SAP runs by its SAC and random-policy runs"""
    return Table(f"{study}/README.md", study, "suite", {"records": study, "budgets": budgets})


# The steps whose evaluations the table of the long-run screens shows.
SCREENS = [50_000, 100_000, 150_000, 200_000, 300_000]
# Item 4 of the suite, "does the particle update matter?": the defaults with fixed particles.
FIXED_TASKS = {task: SUITE[task] for task in ("Reacher-v4", CHEETAH)}
TABLES = [
    # The report: SAP against SB3's and sb3-contrib's algorithms, rliable's aggregate and the paper's figures.
    Table("paper/README.md", "", "benchmark", {"records": "paper"}),
    # The defaults on the seven tasks of the suite, on its seeds and on the held-out seeds 30 and 40.
    suite("suite"),
    suite("held-out"),
    # The suite's SAP runs again, acting deterministically by the target critic (training is the same).
    Table(
        "suite/README.md", "target-critic", "suite", {"records": "suite/target-critic", "budgets": SUITE, "baseline": "suite"}
    ),
    suite("fixed-particles", FIXED_TASKS),
    suite("humanoid", {"Humanoid-v4": 50_000}),
    # learn(1e6): the defaults against SAC at the paper's budget, finished or as far as the runs went.
    Table("million/README.md", "million", "long_runs", {"records": "million", "envs": [CHEETAH, "Swimmer-v4"]}),
    # Screens of one setting each at up to 300k steps, beside the long runs of the same task and seed.
    Table(
        "long-run-screens/README.md",
        "screens",
        "screens",
        {"records": "long-run-screens", "baseline": "million", "steps": SCREENS},
    ),
    # Whether acting holds a long run back: its particles against the argmax of its Q over the action box, at one checkpoint.
    measured("long-run-screens", "greedy-gamma-0.9999", "greedy"),
    measured("long-run-screens", "greedy-lr-3e-4", "greedy"),
    measured("long-run-screens", "greedy-entry-410k", "greedy"),
    measured("long-run-screens", "greedy-entry-780k", "greedy"),
    measured("long-run-screens", "greedy-entry-990k", "greedy"),
    measured("long-run-screens", "greedy-halfcheetah-s10-990k", "greedy"),
    measured("long-run-screens", "greedy-halfcheetah-s20-990k", "greedy"),
    # Whether acting by the target critic plays better: every kept checkpoint of a run, by each critic.
    measured("long-run-screens", "target-acting-swimmer-s0", "target-acting"),
    measured("long-run-screens", "target-acting-halfcheetah-s10", "target-acting"),
    measured("long-run-screens", "target-acting-sigma-0.2-s30", "target-acting"),
    measured("long-run-screens", "target-acting-entry-s30", "target-acting"),
    # Speed: the defaults beside SAC at one thread and at two, then with each set of torch's kernels in one session,
    # acting by N, each fast path, a gradient step by phase.
    measured("speed", "speed", "speed"),
    measured("speed", "speed-2-threads", "speed"),
    measured("speed", "speed-avx512", "speed"),
    measured("speed", "speed-avx2", "speed"),
    measured("speed", "acting", "acting"),
    measured("speed", "fast-paths", "fast-paths"),
    measured("speed", "profile", "profile"),
    # The package: parameters against the paper's Table I and SB3's, and the exported graphs against predict.
    Table("package/README.md", "params", "parameters"),
    measured("package", "export", "export"),
    # A learned alpha against the authors' grid of fixed values.
    measured("entropy", "ent-coef-Pendulum-v1"),
    measured("entropy", "ent-coef-InvertedDoublePendulum-v4"),
]
