"""Checks of SAP's arguments: each bad value raises a ValueError that names the parameter, when the model is built."""

import math
from collections.abc import Callable
from typing import Any, cast

import numpy as np
from gymnasium import spaces

from sb3_sap.sap.fast import TARGET_PRECISIONS

# The range that alpha is kept in, learned or fixed. The particle softmax's entropy cannot fall below log k when k
# particles give the same action, so a learned log alpha chasing a lower target would fall until alpha underflowed and
# the soft target turned inf/NaN. Inside these bounds Q / alpha and the soft value stay in float32's range for a task's
# Q-values, and at the lower bound the policy is greedy to within float32's resolution.
ENT_COEF_BOUNDS = (1e-6, 1e6)


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _is_finite(value: object) -> bool:
    return _is_number(value) and math.isfinite(cast(float, value))


# What a value must be, and how the error says it.
Rule = tuple[Callable[[Any], bool], str]


def _integer(low: int, none: bool = False) -> Rule:
    def valid(value: Any) -> bool:
        return (none and value is None) or (_is_finite(value) and value == int(value) and value >= low)

    return valid, ("None or " if none else "") + f"an integer >= {low}"


POSITIVE: Rule = (lambda value: _is_finite(value) and value > 0), "a finite float > 0"
UNIT_INTERVAL: Rule = (lambda value: _is_number(value) and 0 <= value <= 1), "a float in [0, 1]"
LEARNING_RATE: Rule = (
    (lambda value: callable(value) or (_is_finite(value) and value >= 0)),
    "a float >= 0 or a schedule (a callable of the progress remaining)",
)


def _one_of(choices: tuple[str, ...]) -> Rule:
    return (lambda value: value in choices), f"one of {choices}"


# SAP's arguments, and SB3's that SAP checks (SB3 leaves them unchecked). ent_coef is checked by parse_ent_coef,
# target_entropy's range where it is known (it depends on n_particles).
HYPERPARAMETER_RULES: dict[str, Rule] = {
    "learning_rate": LEARNING_RATE,
    "particle_learning_rate": LEARNING_RATE,
    "batch_size": _integer(1),
    "learning_starts": _integer(0),
    "tau": UNIT_INTERVAL,
    "gamma": UNIT_INTERVAL,
    "target_update_interval": _integer(1),
    "warmup_steps": _integer(0, none=True),
    "target_entropy": ((lambda value: value == "auto" or _is_finite(value)), "'auto' or a float"),
    "d_min": ((lambda value: value == "auto" or (_is_finite(value) and value >= 0)), "a finite float >= 0 or 'auto'"),
    "particle_update_interval": _integer(1),
    "particle_update": _one_of(("weighted", "naive", "none")),
    "resampling": _one_of(("random", "dpp", "none")),
    "target_precision": _one_of(TARGET_PRECISIONS),
}
# The policy's settings of the method (policies.POLICY_SETTINGS), given in policy_kwargs.
POLICY_SETTING_RULES: dict[str, Rule] = {
    "n_particles": _integer(1),
    "sigma_max": POSITIVE,
    "n_critics": _integer(1),
    "refine_steps": _integer(0),
    "refine_step_size": POSITIVE,
    "particle_init_range": ((lambda value: _is_number(value) and 0 < value <= 1), "a float in (0, 1]"),
    "deterministic_critic": _one_of(("critic", "target")),
}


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
    if not _is_number(ent_coef) or not low <= ent_coef <= high:
        raise ValueError(f"ent_coef (alpha) must be a float in [{low:g}, {high:g}] (ENT_COEF_BOUNDS), got {ent_coef!r}")
    return float(ent_coef), False


def check_hyperparameters(model: Any, policy_kwargs: dict[str, Any]) -> None:
    """
    Raise a ValueError that names the parameter for each value SAP cannot run with.

    :param model: the SAP model, whose attributes hold ``HYPERPARAMETER_RULES``' values and ``ent_coef``
    :param policy_kwargs: its ``policy_kwargs``, for ``POLICY_SETTING_RULES`` (a setting left out takes its default)
    """
    for name, (valid, what) in HYPERPARAMETER_RULES.items():
        if not valid(getattr(model, name)):
            raise ValueError(f"{name} must be {what}, got {getattr(model, name)!r}")
    parse_ent_coef(model.ent_coef)
    for name, (valid, what) in POLICY_SETTING_RULES.items():
        if name in policy_kwargs and not valid(policy_kwargs[name]):
            raise ValueError(f"policy_kwargs[{name!r}] must be {what}, got {policy_kwargs[name]!r}")
    if model.particle_update == "none" and model.resampling != "none":
        raise ValueError(
            f"particle_update='none' (fixed particles) cannot be combined with resampling={model.resampling!r}: "
            "fixed particles are never re-drawn, so pass resampling='none' too"
        )


def check_policy_kwargs(policy_kwargs: dict[str, Any], **own: Any) -> None:
    """Raise a ValueError for a key of the caller's ``policy_kwargs`` that SAP gives the policy from its own argument
    (``own``: ``ent_coef``, ``particle_learning_rate``), unless it repeats SAP's value, as a model's ``policy_kwargs`` do."""
    for name, value in own.items():
        if name in policy_kwargs and policy_kwargs[name] != value:
            raise ValueError(
                f"policy_kwargs[{name!r}]={policy_kwargs[name]!r}: {name} is an argument of SAP, so give it as "
                f"SAP({name}=...) and leave it out of policy_kwargs"
            )


def check_action_space(action_space: spaces.Space | None) -> None:
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"SAP needs a continuous (Box) action space, got action_space={action_space}")
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(f"SAP needs a bounded action space: action_space={action_space} has infinite bounds")


def non_finite(name: str, value: np.ndarray | dict[str, np.ndarray]) -> tuple[str, np.ndarray] | None:
    """:return: the first float array of ``value`` (an array, or a dict of them) that holds a NaN or an infinity,
    named ``name`` or ``name[key]``, or None where there is none"""
    for key, array in value.items() if isinstance(value, dict) else [(None, value)]:
        array = np.asarray(array)
        if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
            return (name if key is None else f"{name}[{key!r}]"), array
    return None
