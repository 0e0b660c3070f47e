"""Checks of SAP's arguments: each bad value raises a ValueError that names the parameter."""

from typing import Any, cast

import numpy as np
from gymnasium import spaces

from sb3_sap.sap.policies import POLICY_SETTING_DEFAULTS, POLICY_SETTINGS
from sb3_sap.sap.precision import TARGET_PRECISIONS

PARTICLE_UPDATE_MODES = ("weighted", "naive", "none")
RESAMPLING_MODES = ("random", "dpp", "none")
WARMUP_ACTIONS = ("particles", "uniform")
# Which softmax's entropy ent_coef="auto" drives towards target_entropy (see SAP's ent_coef_entropy).
ENT_COEF_ENTROPIES = ("acting", "target", "visited")


def parse_ent_coef(ent_coef: float | str) -> tuple[float, bool]:
    """
    :param ent_coef: a float > 0, ``"auto"`` or ``"auto_<initial value>"``
    :return: the (initial) value of alpha, and whether it is learned
    """
    if isinstance(ent_coef, str):
        if ent_coef == "auto":
            return 1.0, True
        if ent_coef.startswith("auto_"):
            try:
                initial_value = float(ent_coef[len("auto_") :])
            except ValueError:
                initial_value = -1.0
            if initial_value > 0:
                return initial_value, True
        raise ValueError(f"ent_coef must be a float > 0, 'auto' or 'auto_<float > 0>', got {ent_coef!r}")
    if isinstance(ent_coef, bool) or not ent_coef > 0:
        raise ValueError(f"ent_coef (alpha) must be a float > 0, got {ent_coef!r}")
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


def _is_whole_number(value: object) -> bool:
    return _is_number(value) and float(cast(float, value)) == int(cast(float, value))


def check_hyperparameters(
    warmup_steps: int | None,
    warmup_actions: str,
    n_particles: int,
    target_entropy: float | str,
    ent_coef: float | str,
    ent_coef_entropy: str,
    ent_coef_states: int,
    d_min: float | str,
    sigma_max: float,
    particle_update_interval: int,
    particle_update: str,
    resampling: str,
    n_critics: int,
    refine_steps: int,
    refine_step_size: float,
    particle_init_range: float,
    target_precision: str,
    target_subset: int | None,
    compile_target: bool,
) -> None:
    """Raise a ValueError that names the parameter for each value SAP cannot run with."""
    for name, value in (
        ("n_particles", n_particles),
        ("particle_update_interval", particle_update_interval),
        ("n_critics", n_critics),
        ("ent_coef_states", ent_coef_states),
    ):
        if not _is_whole_number(value) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if warmup_steps is not None and (not _is_whole_number(warmup_steps) or warmup_steps < 0):
        raise ValueError(f"warmup_steps must be None or an integer >= 0, got {warmup_steps!r}")
    if not _is_whole_number(refine_steps) or refine_steps < 0:
        raise ValueError(f"refine_steps must be an integer >= 0, got {refine_steps!r}")
    if not _is_number(refine_step_size) or not refine_step_size > 0:
        raise ValueError(f"refine_step_size must be > 0, got {refine_step_size!r}")
    if not (target_entropy == "auto" or _is_number(target_entropy)):
        raise ValueError(f"target_entropy must be 'auto' or a float, got {target_entropy!r}")
    if not (d_min == "auto" or (_is_number(d_min) and cast(float, d_min) >= 0)):
        raise ValueError(f"d_min must be a float >= 0 or 'auto', got {d_min!r}")
    if not _is_number(particle_init_range) or not 0 < particle_init_range <= 1:
        raise ValueError(f"particle_init_range must lie in (0, 1], got {particle_init_range!r}")
    if not _is_number(sigma_max) or not sigma_max > 0:
        raise ValueError(f"sigma_max must be > 0, got {sigma_max!r}")
    for name, mode, modes in (
        ("warmup_actions", warmup_actions, WARMUP_ACTIONS),
        ("ent_coef_entropy", ent_coef_entropy, ENT_COEF_ENTROPIES),
        ("particle_update", particle_update, PARTICLE_UPDATE_MODES),
        ("resampling", resampling, RESAMPLING_MODES),
        ("target_precision", target_precision, TARGET_PRECISIONS),
    ):
        if mode not in modes:
            raise ValueError(f"{name} must be one of {modes}, got {mode!r}")
    if not isinstance(compile_target, bool):
        raise ValueError(f"compile_target must be True or False, got {compile_target!r}")
    if target_subset is not None and (not _is_whole_number(target_subset) or not 1 <= target_subset <= n_particles):
        raise ValueError(f"target_subset must be None or an integer in [1, n_particles={n_particles}], got {target_subset!r}")
    # alpha's rule only matters where alpha is learned.
    entropy_rule = ent_coef_entropy if parse_ent_coef(ent_coef)[1] else None
    _check_combinations(particle_update, resampling, entropy_rule, target_subset, n_particles)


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
