"""The benchmark's protocol, defined once: tasks, seeds, algorithms, SAP's variants and the budget rule.

:mod:`benchmarks.run` builds its grids from it, :mod:`benchmarks.training` applies its budget rule, and the report
(:mod:`benchmarks.report`) lists what the records lack against it.
"""

import inspect
from typing import Any

from sb3_sap import SAP
from sb3_sap.hyperparams import load_hyperparams, parse_policy_kwargs
from sb3_sap.sap.policies import POLICY_SETTING_DEFAULTS, POLICY_SETTINGS

# The paper's task for the ablation, the particle counts and every timing of one process.
CHEETAH = "HalfCheetah-v4"
ALGOS = ("sap", "ddpg", "td3", "sac", "ppo", "trpo", "tqc", "crossq", "random")
BASELINES = tuple(algo for algo in ALGOS if algo not in ("sap", "random"))
AUTHORS_SEEDS = (0, 10, 20, 30, 40)
# The paper's Fig. 2 ablation and Fig. 3a/b particle counts; "default" is hyperparams/sap.yml as it is.
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "fixed": {"particle_update": "none", "resampling": "none"},
    "grad": {"particle_update": "naive", "resampling": "none"},
    "grad+res": {"particle_update": "naive", "resampling": "random"},
    "sap": {"particle_update": "weighted", "resampling": "random"},
    "n16": {"n_particles": 16},
    "n64": {"n_particles": 64},
    "n128": {"n_particles": 128},
}
VARIANT_FOLDERS = {"fixed": "sap-fixed", "grad": "sap-grad", "grad+res": "sap-grad-res", "sap": "sap-weighted-res"}
ABLATION = ("fixed", "grad", "grad+res", "sap")
PARTICLE_COUNTS = ("n16", "n64", "n128")
# The budget rule: below a task's n_timesteps, every off-policy algorithm's warm-up (learning_starts, and SAP's
# warmup_steps) is capped at a tenth of the budget.
LEARNING_STARTS_FRACTION = 10
BUDGET_RULE = (
    "Below a task's n_timesteps, every off-policy algorithm's learning_starts (and SAP's warmup_steps) is capped at "
    f"1/{LEARNING_STARTS_FRACTION} of the budget"
)
# The tasks, each with its budget (None: its entry's n_timesteps). The suite that SAP's defaults answer to is the
# seven MuJoCo tasks (its studies: seeds 0, 10 and 20, and the held-out 30 and 40).
TASKS: dict[str, int | None] = {
    "Pendulum-v1": None,
    CHEETAH: 50_000,
    "Hopper-v4": 50_000,
    "Walker2d-v4": 50_000,
    "Ant-v4": 50_000,
    "Swimmer-v4": 50_000,
    "InvertedDoublePendulum-v4": 50_000,
    "Reacher-v4": 20_000,
}
SUITE: dict[str, int] = {task: budget for task, budget in TASKS.items() if budget is not None}
# The paper study's protocol: its tasks' seeds and the SAP variants of Figs. 2 and 3a/b on HalfCheetah-v4.
PROTOCOL: dict[str, dict[str, Any]] = {
    "Pendulum-v1": {"seeds": AUTHORS_SEEDS, "budget": TASKS["Pendulum-v1"], "variants": ()},
    "Swimmer-v4": {"seeds": AUTHORS_SEEDS[:3], "budget": TASKS["Swimmer-v4"], "variants": ()},
    CHEETAH: {"seeds": AUTHORS_SEEDS[:3], "budget": TASKS[CHEETAH], "variants": tuple(v for v in VARIANTS if v != "default")},
}


def warm_up_cap(budget: int) -> int:
    """:return: the most warm-up steps the budget rule allows a run of ``budget`` steps"""
    return budget // LEARNING_STARTS_FRACTION


def flat_config(config: dict[str, Any]) -> dict[str, Any]:
    """
    :param config: SAP's hyperparameters (a run's record, an entry), ``policy_kwargs`` as a dict or in text form
    :return: them with the policy's settings (``n_particles``, ...) at the top level too, where records made before
        the settings moved into ``policy_kwargs`` hold them
    """
    try:
        kwargs = parse_policy_kwargs({"policy_kwargs": config.get("policy_kwargs") or {}})["policy_kwargs"]
    except (NameError, SyntaxError, TypeError):
        kwargs = {}  # a policy_kwargs with more than plain values (an activation class): no settings of the method
    return {**config, **{name: value for name, value in kwargs.items() if name in POLICY_SETTINGS}}


def entry_values(env_id: str) -> dict[str, Any]:
    """:return: SAP's settings for the task, flat: sap.yml's entry, and SAP's and its policy's defaults where it is silent"""
    defaults = {name: p.default for name, p in inspect.signature(SAP.__init__).parameters.items()}
    return {**defaults, **POLICY_SETTING_DEFAULTS, **flat_config(load_hyperparams(env_id))}


def variant_spec(env_id: str, variant: str) -> tuple[str, dict[str, Any]]:
    """
    :param env_id: the task
    :param variant: a key of ``VARIANTS``
    :return: the variant's algorithm folder and its overrides. A variant that changes nothing in sap.yml's
        entry for the task is the plain ``sap`` run (e.g. ``sap``, weighted with random resampling, on HalfCheetah-v4),
        so it runs once.
    """
    overrides = VARIANTS[variant]
    entry = entry_values(env_id)
    if all(entry.get(key) == value for key, value in overrides.items()):
        return "sap", {}
    return VARIANT_FOLDERS.get(variant, f"sap-{variant}"), dict(overrides)
