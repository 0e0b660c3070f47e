"""Checks of SAP's arguments: each bad value raises a ValueError that names the parameter."""

import math
from collections.abc import Callable
from typing import Any, cast

import numpy as np
from gymnasium import spaces

from sb3_sap.sap.ent_coef import ENT_COEF_BOUNDS
from sb3_sap.sap.policies import POLICY_SETTING_DEFAULTS, POLICY_SETTINGS
from sb3_sap.sap.precision import TARGET_PRECISIONS

PARTICLE_UPDATE_MODES = ("weighted", "naive", "none")
RESAMPLING_MODES = ("random", "dpp", "none")
WARMUP_ACTIONS = ("particles", "uniform")
# Which softmax's entropy ent_coef="auto" drives towards target_entropy (see SAP's ent_coef_entropy).
ENT_COEF_ENTROPIES = ("acting", "target", "visited")


def parse_ent_coef(ent_coef: float | str) -> tuple[float, bool]:
    """
    :param ent_coef: a float in ``ENT_COEF_BOUNDS``, ``"auto"`` or ``"auto_<initial value>"``
    :return: the (initial) value of alpha, and whether it is learned
    """
    low, high = ENT_COEF_BOUNDS
    if isinstance(ent_coef, str):
        if ent_coef == "auto":
            return 1.0, True
        if ent_coef.startswith("auto_"):
            try:
                initial_value = float(ent_coef[len("auto_") :])
            except ValueError:
                initial_value = math.nan
            if low <= initial_value <= high:
                return initial_value, True
        raise ValueError(f"ent_coef must be a float in [{low:g}, {high:g}], 'auto' or 'auto_<such a float>', got {ent_coef!r}")
    # Outside the range that a learned alpha is kept in, Q / alpha or the soft value leave float32's range.
    if not _is_number(ent_coef) or not low <= ent_coef <= high:
        raise ValueError(f"ent_coef (alpha) must be a float in [{low:g}, {high:g}] (ENT_COEF_BOUNDS), got {ent_coef!r}")
    return float(ent_coef), False


def resolve_policy_settings(policy_kwargs: dict[str, Any], settings: dict[str, Any], **own_arguments: Any) -> dict[str, Any]:
    """
    Settings that reach the policy by two routes: an argument of ``SAP`` and a key of ``policy_kwargs``
    (where SAC and TQC users, and rl-zoo3 files, put ``n_critics``). Each of ``settings`` (``POLICY_SETTINGS``)
    is read from whichever route gives it; an argument left at ``None`` gives nothing, and a setting that neither
    gives takes the policy's default (``POLICY_SETTING_DEFAULTS``, from its signature). ``own_arguments`` always
    have a value of SAP's, which ``policy_kwargs`` may only repeat. Two routes that disagree raise, naming both.

    :param policy_kwargs: the caller's ``policy_kwargs``
    :param settings: SAP's arguments for ``POLICY_SETTINGS`` (``None``: not given)
    :param own_arguments: SAP's values of other policy arguments (``ent_coef``, ``particle_learning_rate``)
    :return: the one value of each of ``settings``
    """
    if set(settings) != set(POLICY_SETTINGS):
        raise ValueError(f"settings must name {POLICY_SETTINGS}, got {tuple(settings)}")
    resolved = {}
    for name, argument in own_arguments.items():
        if name in policy_kwargs and policy_kwargs[name] != argument:
            raise ValueError(
                f"policy_kwargs[{name!r}]={policy_kwargs[name]!r} differs from SAP's {name} (the argument, or its default): "
                f"{name} is an argument of SAP, so give it as SAP({name}=...) and leave it out of policy_kwargs"
            )
    for name, argument in settings.items():
        if name in policy_kwargs and argument is not None and policy_kwargs[name] != argument:
            raise ValueError(
                f"{name}={argument!r} and policy_kwargs[{name!r}]={policy_kwargs[name]!r} disagree: give {name} in one place"
            )
        value = argument if argument is not None else policy_kwargs.get(name)
        resolved[name] = POLICY_SETTING_DEFAULTS.get(name) if value is None else value
    return resolved


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _is_finite(value: object) -> bool:
    return _is_number(value) and math.isfinite(cast(float, value))


def _is_whole_number(value: object) -> bool:
    return _is_number(value) and float(cast(float, value)) == int(cast(float, value))


# What a value must be, and how the error says it.
Rule = tuple[Callable[[Any], bool], str]


def _integer(low: int, none: bool = False) -> Rule:
    def valid(value: Any) -> bool:
        return (none and value is None) or (_is_whole_number(value) and value >= low)

    return valid, ("None or " if none else "") + f"an integer >= {low}"


def _positive() -> Rule:
    return (lambda value: _is_finite(value) and value > 0), "a finite float > 0"


def _unit_interval() -> Rule:
    return (lambda value: _is_number(value) and 0 <= value <= 1), "a float in [0, 1]"


def _one_of(choices: tuple[str, ...]) -> Rule:
    return (lambda value: value in choices), f"one of {choices}"


def _flag() -> Rule:
    return (lambda value: isinstance(value, bool)), "True or False"


# SAP's hyperparameters and SB3's that SAP checks, each with its rule. ent_coef and target_subset are checked
# after them (their rules need parse_ent_coef and n_particles), then the combinations.
HYPERPARAMETER_RULES: dict[str, Rule] = {
    "batch_size": _integer(1),
    "learning_starts": _integer(0),
    "tau": _unit_interval(),
    "gamma": _unit_interval(),
    "target_update_interval": _integer(1),
    "warmup_steps": _integer(0, none=True),
    "warmup_actions": _one_of(WARMUP_ACTIONS),
    "n_particles": _integer(1),
    "target_entropy": ((lambda value: value == "auto" or _is_finite(value)), "'auto' or a float"),
    "ent_coef_entropy": _one_of(ENT_COEF_ENTROPIES),
    "ent_coef_states": _integer(1),
    "d_min": ((lambda value: value == "auto" or (_is_finite(value) and value >= 0)), "a finite float >= 0 or 'auto'"),
    "sigma_max": _positive(),
    "particle_update_interval": _integer(1),
    "particle_update": _one_of(PARTICLE_UPDATE_MODES),
    "resampling": _one_of(RESAMPLING_MODES),
    "use_target_particles": _flag(),
    "n_critics": _integer(1),
    "refine_steps": _integer(0),
    "refine_step_size": _positive(),
    "particle_init_range": ((lambda value: _is_number(value) and 0 < value <= 1), "a float in (0, 1]"),
    "target_precision": _one_of(TARGET_PRECISIONS),
    "compile_target": _flag(),
}
CHECKED_HYPERPARAMETERS = (*HYPERPARAMETER_RULES, "ent_coef", "target_subset")


def check_hyperparameters(values: dict[str, Any]) -> None:
    """
    Raise a ValueError that names the parameter for each value SAP cannot run with.

    :param values: the value of each of ``CHECKED_HYPERPARAMETERS``
    """
    for name, (valid, what) in HYPERPARAMETER_RULES.items():
        if not valid(values[name]):
            raise ValueError(f"{name} must be {what}, got {values[name]!r}")
    learned = parse_ent_coef(values["ent_coef"])[1]
    n_particles, target_subset = values["n_particles"], values["target_subset"]
    if target_subset is not None and (not _is_whole_number(target_subset) or not 1 <= target_subset <= n_particles):
        raise ValueError(f"target_subset must be None or an integer in [1, n_particles={n_particles}], got {target_subset!r}")
    # alpha's rule only matters where alpha is learned.
    entropy_rule = values["ent_coef_entropy"] if learned else None
    _check_combinations(values["particle_update"], values["resampling"], entropy_rule, target_subset, n_particles)


def _check_combinations(
    particle_update: str, resampling: str, entropy_rule: str | None, target_subset: int | None, n_particles: int
) -> None:
    """Raise a ValueError that names both settings for each pair of valid values that contradict each other."""
    if particle_update == "none" and resampling != "none":
        # "none" is the authors' Fixed ablation: no particle step, no re-draw and no target-particle update.
        raise ValueError(
            f"particle_update='none' (fixed particles) cannot be combined with resampling={resampling!r}: "
            "fixed particles are never re-drawn, so pass resampling='none' too"
        )
    if entropy_rule == "target" and target_subset is not None and target_subset < n_particles:
        # The subset's softmax spans K particles: its entropy cannot pass log K, which may lie below the target.
        raise ValueError(
            f"ent_coef_entropy='target' cannot be combined with target_subset={target_subset} while ent_coef is "
            f"learned: the soft target's softmax then spans {target_subset} of the {n_particles} particles, so alpha "
            "would track the entropy of a policy that never acts. Pass ent_coef_entropy='acting' or 'visited' with "
            "target_subset, or a fixed ent_coef"
        )


def check_action_space(action_space: spaces.Space | None) -> None:
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"SAP needs a continuous (Box) action space, got action_space={action_space}")
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(f"SAP needs a bounded action space: action_space={action_space} has infinite bounds")


def check_finite(name: str, value: np.ndarray | dict[str, np.ndarray] | None, step: int) -> None:
    """
    Raise a ValueError when an observation or a reward from the environment holds a NaN or an infinity.

    :param name: what the value is, for the message (``"reward"``, ``"observation"``)
    :param value: an array with one row per env, or a dict of them (Dict observations)
    :param step: the model's ``num_timesteps``, for the message
    """
    if value is None:
        return
    for key, array in value.items() if isinstance(value, dict) else [(None, value)]:
        array = np.asarray(array)
        if not np.issubdtype(array.dtype, np.floating) or np.isfinite(array).all():
            continue
        what = name if key is None else f"{name}[{key!r}]"
        raise ValueError(
            f"The environment returned a non-finite {what} at step {step}: {array.tolist()}. "
            "SAP would learn a NaN Q from it. Wrap the environment in SB3's VecCheckNan(env, raise_exception=True) "
            "to find the step and action that produced it"
        )
