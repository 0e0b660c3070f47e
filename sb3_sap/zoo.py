"""rl-zoo3 integration: SAP in ``ALGOS``, its default ``sap.yml``, rl-zoo3's schedules for its particle learning rate,
and an optuna sampler.

rl-zoo3 has no plugin mechanism, so :func:`register` fills in its module-level tables and wraps two methods of its
``ExperimentManager``, by itself when ``rl_zoo3`` is imported (``sb3_sap_zoo_hook``); calling it again changes nothing.
"""

import inspect
from typing import Any

import optuna
from torch import nn

from sb3_sap.hyperparams import HYPERPARAMS_PATH
from sb3_sap.sap.policies import POLICY_SETTINGS
from sb3_sap.sap.sap import SAP

NET_ARCH = {"small": [64, 64], "medium": [256, 256], "big": [400, 300], "paper": [400, 300, 300]}


def sample_sap_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna sampler for SAP, in rl-zoo3's signature (``n_actions``, ``n_envs`` and ``additional_args`` unused). Its
    ranges hold the paper's and the authors' values (batches are powers of two) and SAP's defaults (for alpha and
    d_min, which follow rules, their values on a 6-D task).

    :param trial: the Optuna trial that samples the values
    :param n_actions: the action dimension (unused)
    :param n_envs: the number of environments (unused)
    :param additional_args: rl-zoo3's extra arguments (unused)
    :return: keyword arguments of :class:`sb3_sap.SAP`
    """
    sampled: dict[str, Any] = {
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.03, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 3e-3, log=True),
        "particle_learning_rate": trial.suggest_float("particle_learning_rate", 1e-4, 1e-1, log=True),
        # Up to 256 (SAC's): the soft target evaluates batch x N rows, so 512 x 128 would take hours at a short budget.
        "batch_size_pow": trial.suggest_int("batch_size_pow", 5, 8),
        "tau": trial.suggest_float("tau", 0.0005, 0.05, log=True),
        "ent_coef": trial.suggest_float("ent_coef", 1e-3, 1.0, log=True),
        "n_particles_pow": trial.suggest_int("n_particles_pow", 3, 7),
        # Holds the authors' 0.316 and 0.548 (their squared min_d 0.1 and 0.3) and reaches about the median
        # nearest-neighbour distance of N = 8 to 128 uniform means in 6 dimensions (1.2 to 0.7); 0 turns resampling off.
        "d_min": trial.suggest_float("d_min", 0.0, 1.0),
        "sigma_max": trial.suggest_float("sigma_max", 0.01, 0.5, log=True),
        "particle_update_interval": trial.suggest_categorical("particle_update_interval", [1, 5, 10, 50, 100, 200]),
        "particle_init_range": trial.suggest_float("particle_init_range", 0.1, 1.0),
        "refine_steps": trial.suggest_categorical("refine_steps", [0, 1, 2, 5, 10]),
        "net_arch": trial.suggest_categorical("net_arch", list(NET_ARCH)),
        "n_critics": trial.suggest_categorical("n_critics", [1, 2]),
    }
    trial.set_user_attr("gamma", 1 - sampled["one_minus_gamma"])
    trial.set_user_attr("batch_size", 2 ** sampled["batch_size_pow"])
    trial.set_user_attr("n_particles", 2 ** sampled["n_particles_pow"])
    return convert_sap_params(sampled)


def convert_sap_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    :return: SAP's keyword arguments, the policy's settings in ``policy_kwargs``, from the raw values of
        :func:`sample_sap_params` (as an optuna study stores them), for rl-zoo3's ``--trial-id`` and best-trial report
    """
    hyperparams = dict(sampled_params)
    hyperparams["gamma"] = 1 - hyperparams.pop("one_minus_gamma")
    hyperparams["batch_size"] = 2 ** hyperparams.pop("batch_size_pow")
    policy_kwargs = {name: hyperparams.pop(name) for name in POLICY_SETTINGS if name in hyperparams}
    policy_kwargs["n_particles"] = 2 ** hyperparams.pop("n_particles_pow")
    hyperparams["policy_kwargs"] = dict(net_arch=NET_ARCH[hyperparams.pop("net_arch")], activation_fn=nn.ReLU, **policy_kwargs)
    return hyperparams


def register() -> None:
    """Add SAP to rl-zoo3: ``ALGOS["sap"]``, the default ``--conf-file`` for ``--algo sap``, ``lin_<x>`` for
    ``particle_learning_rate`` and the samplers."""
    from rl_zoo3 import exp_manager, hyperparams_opt, utils

    utils.ALGOS["sap"] = SAP
    hyperparams_opt.HYPERPARAMS_SAMPLER["sap"] = sample_sap_params
    hyperparams_opt.HYPERPARAMS_CONVERTER["sap"] = convert_sap_params

    manager_cls = exp_manager.ExperimentManager
    if getattr(manager_cls.__init__, "_sb3_sap", False):
        return
    original_init, original_schedules = manager_cls.__init__, manager_cls._preprocess_schedules
    signature = inspect.signature(original_init)

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        original_init(self, *args, **kwargs)
        # rl-zoo3 looks for hyperparams/<algo>.yml inside its own package; ours ships with sb3-sap.
        given = signature.bind(self, *args, **kwargs).arguments
        if given.get("algo") == "sap" and given.get("config") is None:
            self.config = str(HYPERPARAMS_PATH)

    def _preprocess_schedules(hyperparams: dict[str, Any]) -> dict[str, Any]:
        # SAP's second learning rate takes rl-zoo3's schedules too (``particle_learning_rate: lin_1.9e-3``), read as
        # rl-zoo3 reads ``learning_rate``.
        particle_learning_rate = hyperparams.pop("particle_learning_rate", None)
        hyperparams = original_schedules(hyperparams)
        if particle_learning_rate is not None:
            schedule = original_schedules({"learning_rate": particle_learning_rate})["learning_rate"]
            hyperparams["particle_learning_rate"] = schedule
        return hyperparams

    # The class is patched in place: mypy rightly flags these lines.
    __init__._sb3_sap = True  # type: ignore[attr-defined]
    manager_cls.__init__ = __init__  # type: ignore[method-assign]
    manager_cls._preprocess_schedules = staticmethod(_preprocess_schedules)  # type: ignore[method-assign]
