"""Every table of ``benchmarks/results``, declared once: which file and section, which kind, from which records.

:mod:`benchmarks.report` reads this list and writes each section; a file's text outside its sections (headings,
written findings) is kept as it is. To add a table: make its records (``python -m benchmarks.run ... -f <folder>``,
or ``python -m benchmarks.measure ...`` for a timing), add a :class:`Table` here, run ``python -m benchmarks all``.
A kind is a function of :mod:`benchmarks.tables` (``benchmark`` is the report itself); its options are that
function's keyword arguments, with folders relative to ``benchmarks/results``.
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


def measured(file: str, section: str, measure: str | None = None) -> Table:
    """
    :param measure: the subcommand of ``python -m benchmarks.measure`` that re-measures it (None: a study trained by a
        script of its own before every run went through ``benchmarks.run``; a re-run of it is a grid of that runner)
    :return: a table kept as its measurement printed it, in ``measurements/<file's stem>.<section>.json``
    """
    note = f"Re-measured by `python -m benchmarks.measure {measure}`." if measure else PAST_STUDY
    return Table(file, section, "measured", {"record": f"measurements/{file.removesuffix('.md')}.{section}.json"}, note)


PAST_STUDY = (
    "Measured by a script of its own, before every study that trains went through `python -m benchmarks.run`; the "
    "table is kept as it printed it. A re-run is a grid of `benchmarks.run`, with `-params` for the settings compared."
)
ENTRY_NOTE = (
    "SAP's values: sap.yml's entry for the task, with the run's -params if any (the column says which); its default "
    "entry was tuned on HalfCheetah-v4 alone, and its alpha rule (learned) chosen on Swimmer-v4."
)


def against_sac(
    file: str, records: str, envs: list[str], label: str | None = None, section: str = "", budget: int = 50_000, **kind: Any
) -> Table:
    """:return: SAP's runs in ``records`` against SAC's in the main records at ``budget`` steps, as the section
    ``<file's stem>-<records' folder name>`` unless ``section`` names it; ``kind``: more options of the table"""
    options = {"records": records, "budget": budget, "envs": envs, "label": label}
    options |= ({"sac_records": "records"} if records != "records" else {}) | kind
    section = section or f"{file.removesuffix('.md')}-{records.rsplit('/', 1)[-1]}"
    return Table(file, section, "against_sac", options, ENTRY_NOTE)


def reacher(records: str, section: str, **kind: Any) -> Table:
    """:return: a screen of acting per state: SAP's runs in ``records`` against SAC's on Reacher-v4 at 20k steps"""
    return against_sac("per_state.md", records, ["Reacher-v4"], section=section, budget=20_000, decimals=1, **kind)


def suite(section: str, records: str, budgets: dict[str, int] = SUITE, **kind: Any) -> Table:
    """:return: the section ``suite-<section>`` of suite.md: SAP's runs in ``records`` normalised by SAC's"""
    return Table("suite.md", f"suite-{section}", "suite", {"records": records, "budgets": budgets, **kind})


SWIMMER, SHORT_TASKS = ["Swimmer-v4"], [CHEETAH, "Hopper-v4"]
# Item 4 of the suite, "does the particle update matter?": a candidate against itself with fixed particles.
FIXED_TASKS = {task: SUITE[task] for task in ("Reacher-v4", CHEETAH)}
# The runs of Ant-v4's sap.yml entry (the default entry with gamma 0.99): seed 0 from its screen, the others apart.
ANT_ENTRY, ANT_ENTRY_SCREEN = "suite/ant-gamma-0.99", "suite/screen/init-0.5-gamma-0.99"
REACHER_SCREENS = ("gamma-0.99", "refine-5", "d_min-auto", "refine-5-d_min-auto")
TABLES = [
    # The report: the main table, the variants, rliable's aggregate and the figures, from the main records.
    Table("benchmark.md", "", "benchmark", {"records": "records"}),
    # learn(1e6): the defaults against SAC at the paper's budget, finished or as far as the runs went.
    Table("million.md", "million", "long_runs", {"records": "million", "envs": [CHEETAH, "Swimmer-v4"]}),
    against_sac("goal.md", "records", [*SHORT_TASKS, "Swimmer-v4", "Walker2d-v4"], section="sap-50000"),
    against_sac("defaults.md", "defaults/ent_coef-0.073", SHORT_TASKS, "default entry, ent_coef 0.073"),
    against_sac("defaults.md", "defaults/ent_coef-auto", SHORT_TASKS, "default entry, ent_coef auto"),
    against_sac("swimmer.md", "swimmer/default-entry", SWIMMER, "default entry (ent_coef 0.073)"),
    against_sac("swimmer.md", "swimmer/ent_coef-0.01", SWIMMER, "default entry, ent_coef 0.01"),
    against_sac("swimmer.md", "swimmer/ent_coef-auto", SWIMMER, "default entry, ent_coef auto (now the Swimmer-v4 entry)"),
    Table("diagnosis.md", "diagnosis", "diagnosis", {"records": "diagnosis"}),
    Table("precision.md", "precision", "precision", {"auto": "precision/auto", "float32": "precision/float32"}),
    Table(
        "precision.md",
        "precision-defaults",
        "precision",
        {"auto": "defaults/ent_coef-auto", "float32": "precision-defaults/float32"},
    ),
    Table(
        "particles.md",
        "n128-d_min",
        "particles",
        {
            "folder": "sap-n128",
            "rows": {
                "records": "sap.yml's entry; the Fig. 3a/b runs",
                "particles/n128-d_min-0.548": "the authors' min_d 0.3, squared",
            },
            "action_dim": 6,
        },
    ),
    Table(
        "tuning.md",
        "sap-HalfCheetah-v4-30k",
        "tuning",
        {"journal": "tuning/sap-HalfCheetah-v4-30k.log", "study": "sap-HalfCheetah-v4-30k"},
    ),
    Table("params.md", "params", "parameters"),
    Table("cost.md", "cost", "cost", {"rates": "measurements/cost.cost-rates.json"}),
    # Timings (python -m benchmarks.measure re-measures them) and studies made before every run went through
    # benchmarks.run, kept as they were printed.
    # Screens for acting per state: the default entry with one change each, on Reacher-v4 (20k steps) and
    # HalfCheetah-v4 (50k steps).
    reacher("records", "reacher-default"),
    *(reacher(f"reacher/{name}", f"reacher-{name}") for name in REACHER_SCREENS),
    # Seeds 30 and 40, held out: SAC, the random policy and SAP's entry in reacher/held-out.
    reacher("reacher/held-out", "per_state-held-out", sac_records="reacher/held-out"),
    reacher("reacher/refine-5", "reacher-refine-5-held-out", sac_records="reacher/held-out"),
    against_sac("per_state.md", "halfcheetah/refine-5", [CHEETAH], section="halfcheetah-refine-5"),
    against_sac("per_state.md", "hopper/refine-5", ["Hopper-v4"], section="hopper-refine-5", decimals=1),
    # The suite against SAC, normalised by the random policy: the defaults before refinement (the main records), the
    # candidates, and the defaults they led to (suite/refine-5-d_min-auto-init-0.5).
    suite("defaults", "records"),
    suite("refine-5", "suite/refine-5"),
    # d_min "auto" is 0.95 exactly for N = 8 in 6 dimensions, so on the 6-D tasks the refine-5 runs are this candidate's.
    suite(
        "refine-5-d_min-auto", "suite/refine-5-d_min-auto", runs_of=dict.fromkeys([CHEETAH, "Walker2d-v4"], "suite/refine-5")
    ),
    # The defaults: the candidate with the means started in half the box; its Ant-v4 seed 0 is the screen's run.
    suite(
        "refine-5-d_min-auto-init-0.5",
        "suite/refine-5-d_min-auto-init-0.5",
        runs_of={"Ant-v4": "suite/screen/refine-5-init-range-0.5"},
    ),
    # A candidate for speed: the defaults with ent_coef_entropy "target" (alpha learned at no evaluation of its own).
    suite("ent-target", "suite/ent-target"),
    suite("held-out-ent-target", "suite/held-out-ent-target", {"Ant-v4": 50_000}, sac_records="suite/held-out"),
    # ent_coef_entropy "visited" (alpha from the softmaxes that acted), screened on Ant-v4, where "target" fell short.
    suite("ent-visited", "suite/ent-visited", {"Ant-v4": 50_000}),
    # ent_coef_states 8 (the acting rule on a quarter of its states): screened on Ant-v4 with its entry (gamma 0.99),
    # then run on the whole suite, task by task; the table lists what is still missing.
    suite("ent-states-8", "suite/ent-states-8"),
    suite("held-out-ent-states-8", "suite/held-out-ent-states-8", sac_records=["suite/held-out", "reacher/held-out"]),
    # Item 4 of the suite again, for the defaults with ent_coef_states 8: the same values with fixed particles.
    suite("fixed-ent-states-8", "suite/ent-states-8-fixed", FIXED_TASKS),
    # Beyond the suite: the default entry on Humanoid-v4 (17 action dimensions), SAC and the random policy beside it.
    suite("humanoid", "suite/humanoid", {"Humanoid-v4": 50_000}, sac_records="suite/humanoid"),
    suite("fixed-init-0.5", "suite/refine-5-d_min-auto-init-0.5-fixed", FIXED_TASKS),
    # The held-out seeds 30 and 40 of sap.yml: the default entry, and Ant-v4's own.
    suite(
        "held-out",
        "suite/held-out",
        {
            CHEETAH: 50_000,
            "Hopper-v4": 50_000,
            "Walker2d-v4": 50_000,
            "Ant-v4": 50_000,
            "Swimmer-v4": 50_000,
            "InvertedDoublePendulum-v4": 50_000,
            "Reacher-v4": 20_000,
        },
        sac_records=["suite/held-out", "reacher/held-out"],
        entry_runs={"Ant-v4": [ANT_ENTRY]},
    ),
    # Ant-v4's entry with gamma 0.99: seed 0 is the screen's run. Its held-out seeds, and the default entry's beside them.
    suite("ant-gamma-0.99", ANT_ENTRY, {"Ant-v4": 50_000}, runs_of={"Ant-v4": ANT_ENTRY_SCREEN}),
    suite("held-out-ant-gamma-0.99", ANT_ENTRY, {"Ant-v4": 50_000}, sac_records="suite/held-out"),
    suite("held-out-ant-default-entry", "suite/held-out", {"Ant-v4": 50_000}, sac_records="suite/held-out"),
    # sap.yml before ent_coef_states 8, on the suite's seeds: the default entry on six tasks and Ant-v4's own entry.
    suite(
        "sap-yml-ent-states-32",
        "suite/refine-5-d_min-auto-init-0.5",
        entry_runs={"Ant-v4": [ANT_ENTRY_SCREEN, ANT_ENTRY]},
    ),
    # Screens on Ant-v4 (seed 0): the candidate with one more change each.
    Table("suite.md", "suite-ant-screens", "diagnosis", {"records": "suite/screen", "against": "sap.yml's entry"}),
    # Item 4 of the suite: the candidate with fixed particles (no particle step, no resampling).
    suite("fixed", "suite/refine-5-fixed", FIXED_TASKS),
    measured("cost.md", "cost-rates", "cost-rates"),
    measured("throughput.md", "speed", "speed"),
    # The defaults under each rule for a learned alpha, timed on their own (speed --only) for more rounds.
    measured("throughput.md", "speed-alpha-rules", "speed"),
    # The defaults on a CPU without AVX-512 (AVX2 only), at one torch thread and at the two a user's process gets there.
    measured("throughput.md", "speed-avx2", "speed"),
    measured("throughput.md", "speed-avx2-2-threads", "speed"),
    # The acting entropy on 8 states (ent_coef_states) beside the defaults, on the AVX2-only CPU.
    measured("throughput.md", "speed-ent-states", "speed"),
    # After the one-state refinement in vectors: the defaults and 8 states, at one thread and at two, on a quiet machine.
    measured("throughput.md", "speed-vectors", "speed"),
    measured("throughput.md", "speed-vectors-2-threads", "speed"),
    # The defaults once ent_coef_states became 8, beside 32, at one thread and at two, on the AVX2-only CPU.
    measured("throughput.md", "speed-defaults-8", "speed"),
    measured("throughput.md", "speed-defaults-8-2-threads", "speed"),
    # The defaults once one state acts in numpy (the particles' Q-values as well as the refinement), at one thread.
    measured("throughput.md", "speed-numpy-acting", "speed"),
    # The defaults beside SAC once the library was six modules: the refactor kept the ratio.
    measured("throughput.md", "speed-six-modules", "speed"),
    # Where acting in numpy pays: one observation's latency by N, in numpy and through torch.
    measured("throughput.md", "acting", "acting"),
    # The same measurement on a CPU with AMX, before the defaults changed (its "SAP defaults" had no refinement).
    measured("throughput.md", "speed-amx", "speed"),
    measured("throughput.md", "returns"),
    measured("throughput.md", "profile", "profile"),
    # The paper's configuration phase by phase on a CPU with AMX, from a script since replaced by `measure profile`.
    measured("throughput.md", "profile-amx", "profile"),
    measured("export.md", "export", "export"),
    # What each fast path of sb3_sap/sap/fast.py buys, against its reference.
    measured("fast_paths.md", "fast-paths", "fast-paths"),
    measured("startup.md", "startup", "startup"),
    measured("ent_coef_auto.md", "ent-coef-fraction"),
    measured("ent_coef_auto.md", "ent-coef-Pendulum-v1"),
    measured("ent_coef_auto.md", "ent-coef-InvertedPendulum-v4"),
    measured("ent_coef_auto_double_pendulum.md", "ent-coef-InvertedDoublePendulum-v4"),
    measured("ent_coef_rule.md", "ent_coef_rule-Pendulum-v1"),
    measured("ent_coef_rule.md", "ent_coef_rule-InvertedDoublePendulum-v4"),
    measured("ent_coef_rule_seeds_3_5.md", "ent_coef_rule_seeds_3_5-InvertedDoublePendulum-v4"),
    measured("pendulum.md", "pendulum"),
    measured("resolution.md", "HalfCheetah-v4-30000-seed0"),
]
