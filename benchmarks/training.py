"""One benchmark run: rl-zoo3's own ExperimentManager trains and evaluates; this module keeps the small record.

A run happens in a temporary folder and hands back its record as bytes, so that the same function serves a
local process and a Ray task on another machine; :mod:`benchmarks.run` writes the record into the log folder.
"""

import argparse
import contextlib
import functools
import inspect
import io
import json
import platform
import tempfile
import time
import traceback
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.utils import set_random_seed

from benchmarks.checkpoint import CheckpointOptions, RunCheckpoint, latest, npz_bytes, replace_bytes, restore
from benchmarks.common import code_commit, machine_description
from benchmarks.protocol import warm_up_cap
from sb3_sap.hyperparams import parse_policy_kwargs
from sb3_sap.sap.policies import POLICY_SETTINGS

RECORD = "record.json"
# What a run keeps: what the report and rl-zoo3's plots read. rl-zoo3's evaluations (all_plots) and monitor files
# (plot_train), SB3's csv log (Fig. 1, the diagnoses). No model files; no config.yml or args.yml, whose values the
# record holds (``config`` and the spec's settings).
KEPT = ("evaluations.npz", "*.monitor.csv", "progress.csv")
PACKAGES = ("stable_baselines3", "sb3_contrib", "rl_zoo3", "sb3-sap", "gymnasium", "mujoco", "torch", "numpy")
# Where a parameter's top-level module puts it (the paper's Table I). Targets (critic_target, actor_target) are left
# out, as in the paper: they are copies, not trained by a gradient.
PARAMETER_GROUPS = {"actor": "pi", "particles": "pi", "action_net": "pi", "log_std": "pi", "critic": "Q", "value_net": "V"}
EXTRACTOR_GROUPS = {"policy_net": "pi", "value_net": "V"}


@dataclass
class RunSpec:
    """
    One run of the grid. ``settings()`` is what a finished run must match to be skipped.

    :param algo: rl-zoo3's name of the algorithm, or ``random`` for the random policy's evaluation
    :param env_id: Gymnasium environment id
    :param seed: seed of the run
    :param budget: training steps (None: the hyperparameter file's ``n_timesteps``)
    :param eval_freq: steps between evaluations
    :param eval_episodes: episodes of each evaluation
    :param variant: name of the SAP variant (``default``: hyperparams/sap.yml as it is)
    :param folder: the algorithm's folder in rl-zoo3's layout (``sap-fixed`` for a variant)
    :param hyperparams: values that replace the hyperparameter file's (the variant's and the user's)
    """

    algo: str
    env_id: str
    seed: int
    budget: int | None
    eval_freq: int
    eval_episodes: int
    variant: str = "default"
    folder: str = ""
    hyperparams: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.folder = self.folder or self.algo

    def settings(self) -> dict[str, Any]:
        """:return: the spec as JSON-compatible values"""
        return json.loads(json.dumps(asdict(self), default=str))


def fold_policy_settings(hyperparams: dict[str, Any]) -> None:
    """
    Move the policy's settings that a run gives at the top level (a variant's overrides, ``-params n_particles:16``)
    into ``policy_kwargs``, where SAP takes them, over the entry's own. A ``policy_kwargs`` of plain values stays in
    rl-zoo3's text form, so that the run's config reads as the file does.

    :param hyperparams: a SAP run's hyperparameters, changed in place
    """
    settings = {name: hyperparams.pop(name) for name in POLICY_SETTINGS if name in hyperparams}
    if not settings:
        return
    given = hyperparams.get("policy_kwargs") or {}
    kwargs = {**(parse_policy_kwargs({"policy_kwargs": given})["policy_kwargs"]), **settings}
    plain = all(isinstance(value, (bool, int, float, str, list, tuple, type(None))) for value in kwargs.values())
    text = "dict(" + ", ".join(f"{name}={value!r}" for name, value in kwargs.items()) + ")"
    hyperparams["policy_kwargs"] = text if plain else kwargs


@functools.cache
def experiment_manager_class() -> type:
    """
    Built on demand, so that importing this module (as the driver does) imports no rl-zoo3.

    :return: a subclass of rl-zoo3's ExperimentManager that applies the budget rule, keeps no model files and
        times the evaluations
    """
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import ALGOS

    class Manager(ExperimentManager):
        def __init__(self, *args: Any, budget: int | None = None, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.budget = budget
            self.budget_rule: dict[str, list[int]] = {}
            self.eval_seconds = 0.0

        def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
            hyperparams, _ = super().read_hyperparameters()
            file_steps = int(hyperparams["n_timesteps"])
            if self.budget is not None:
                hyperparams["n_timesteps"] = self.budget
                self.budget_rule["n_timesteps"] = [file_steps, self.budget]
                algo_class = ALGOS[self.algo]
                if self.budget < file_steps and issubclass(algo_class, OffPolicyAlgorithm):
                    default = inspect.signature(algo_class.__init__).parameters["learning_starts"].default
                    cap = warm_up_cap(self.budget)
                    # SAP's exploration warm-up is a warm-up too, under the same rule.
                    warm_ups = {"learning_starts": hyperparams.get("learning_starts", default)}
                    warm_ups["warmup_steps"] = hyperparams.get("warmup_steps")
                    for key, value in warm_ups.items():
                        if value is not None and int(value) > cap:
                            hyperparams[key] = cap
                            self.budget_rule[key] = [int(value), cap]
            if self.algo == "sap":
                fold_policy_settings(hyperparams)
            # rl-zoo3 saves this sorted copy as config.yml: it must show the values the run used.
            return hyperparams, OrderedDict(sorted(hyperparams.items()))

        def create_callbacks(self) -> None:
            super().create_callbacks()
            for callback in self.callbacks:
                if isinstance(callback, EvalCallback):
                    callback.best_model_save_path = None  # the records keep no model files
                    # Evaluation time is kept out of steps/s by timing the callback's step: a method patched on
                    # one instance, which mypy rightly flags.
                    callback._on_step = self._timed(callback._on_step)  # type: ignore[method-assign]

        def learn(self, model: BaseAlgorithm) -> None:
            zoo_learn(self, model)

        def _timed(self, on_step: Any) -> Any:
            def timed_on_step() -> bool:
                start = time.perf_counter()
                result = on_step()
                self.eval_seconds += time.perf_counter() - start
                return result

            return timed_on_step

    return Manager


def zoo_learn(manager: Any, model: BaseAlgorithm) -> None:
    """rl-zoo3's ``ExperimentManager.learn``; a model resumed from a checkpoint goes on to ``n_timesteps``."""
    kwargs: dict[str, Any] = {"log_interval": manager.log_interval} if manager.log_interval > -1 else {}
    if manager.callbacks:
        kwargs["callback"] = manager.callbacks
    try:
        resumed = model.num_timesteps > 0
        model.learn(manager.n_timesteps - model.num_timesteps, reset_num_timesteps=not resumed, **kwargs)
    except KeyboardInterrupt:
        pass  # as rl-zoo3's: zoo_run reports a run cut short
    finally:
        if manager.callbacks:
            manager.callbacks[0].on_training_end()
        assert model.env is not None
        model.env.close()


def count_parameters(model: Any) -> dict[str, int]:
    """
    Trained parameters of a model's policy, by role.

    :param model: an SB3 (or sb3-contrib, or SAP) model
    :return: ``pi`` (actor, particles, or the policy head of an on-policy net), ``Q`` (critics), ``V``
        (value net), ``other`` (shared layers) and ``total``; target networks are not counted
    """
    counts = {"pi": 0, "Q": 0, "V": 0, "other": 0}
    for name, parameter in model.policy.named_parameters():
        parts = name.split(".")
        if any(part.endswith("_target") for part in parts):
            continue
        group = PARAMETER_GROUPS.get(parts[0], "other")
        if parts[0] == "mlp_extractor" and len(parts) > 1:
            group = EXTRACTOR_GROUPS.get(parts[1], "other")
        counts[group] += parameter.numel()
    counts["total"] = sum(counts.values())
    return counts


class RandomPolicy:
    """Uniform random actions, with the ``predict`` of SB3's models, for ``evaluate_policy``."""

    def __init__(self, action_space: gym.spaces.Space, seed: int) -> None:
        self.action_space = action_space
        self.action_space.seed(seed)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = False):
        return np.stack([self.action_space.sample() for _ in range(len(observation))]), None


def versions() -> dict[str, str]:
    """:return: the version of each package a run depends on"""
    found = {"python": platform.python_version()}
    for name in PACKAGES:
        with contextlib.suppress(PackageNotFoundError):
            found[name] = version(name)
    return found


def zoo_manager(spec: RunSpec, folder: Path) -> Any:
    """
    :param spec: the run
    :param folder: the log folder of this run alone
    :return: the ExperimentManager that trains ``spec``, with rl-zoo3's envs and SAP registered
    """
    import rl_zoo3.import_envs  # noqa: F401  (rl-zoo3's train registers its envs the same way)

    from sb3_sap.zoo import register

    register()  # a Ray worker on another machine may lack the start-up hook
    return experiment_manager_class()(
        argparse.Namespace(**spec.settings()),
        spec.algo,
        spec.env_id,
        str(folder),
        eval_freq=spec.eval_freq,
        n_eval_episodes=spec.eval_episodes,
        hyperparams=dict(spec.hyperparams) or None,
        seed=spec.seed,
        log_interval=1,  # one line of progress.csv per episode, for the particle curves of Fig. 1
        verbose=0,
        device="cpu",
        budget=spec.budget,
    )


def zoo_run(spec: RunSpec, folder: Path, checkpoint: CheckpointOptions | None = None) -> tuple[Path, dict[str, Any]]:
    """
    Train and evaluate with rl-zoo3's ExperimentManager, as ``python -m rl_zoo3.train`` does.

    :param spec: the run
    :param folder: the log folder of this run alone
    :param checkpoint: where and how often to write checkpoints; the run resumes from the newest one there
    :return: the run's folder and what its record says beyond the spec
    """
    start = time.perf_counter()
    commit = code_commit()
    set_random_seed(spec.seed)
    manager = zoo_manager(spec, folder)
    model, saved_hyperparams = manager.setup_experiment()
    model.set_logger(configure(manager.save_path, ["csv"]))
    parameters = count_parameters(model)
    config = json.loads(json.dumps(saved_hyperparams, default=str))
    # What earlier parts of a resumed run took: learning (evaluations and checkpoints included), evaluating, writing
    # checkpoints, and the processes' wall time.
    before = {"learn_seconds": 0.0, "eval_seconds": 0.0, "checkpoint_seconds": 0.0, "wall_seconds": 0.0, "resumes": 0}
    written: RunCheckpoint | None = None
    if checkpoint is not None:
        found = latest(checkpoint.directory)
        if found is not None:
            model, before = restore(found, model, manager.callbacks)
            before["resumes"] += 1
            manager.eval_seconds = before["eval_seconds"]
            for callback in manager.callbacks:
                if isinstance(callback, EvalCallback) and callback.log_path and callback.evaluations_timesteps:
                    replace_bytes(Path(f"{callback.log_path}.npz"), npz_bytes(callback))
        written = RunCheckpoint(checkpoint, list(manager.callbacks), extra=lambda: so_far(), record=lambda: progress())
        manager.callbacks.append(written)

    def so_far() -> dict[str, Any]:
        now = time.perf_counter()
        return {
            "learn_seconds": before["learn_seconds"] + now - learn_start,
            "eval_seconds": manager.eval_seconds,
            "checkpoint_seconds": before["checkpoint_seconds"] + (written.seconds if written is not None else 0.0),
            "wall_seconds": before["wall_seconds"] + now - start,
            "resumes": before["resumes"],
            # The code of each part of a resumed run, in order ("unknown": a checkpoint older than this record).
            "commits": [*before.get("commits", ["unknown"] if before["resumes"] else []), commit],
        }

    def progress() -> dict[str, Any]:
        return {
            "status": "running",
            **spec.settings(),
            "timesteps": int(model.num_timesteps),
            "n_timesteps": int(manager.n_timesteps),
            "config": config,
            **so_far(),
            "commit": commit,
            "machine": machine_description(),
            "updated_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        }

    learn_start = time.perf_counter()
    manager.learn(model)
    if model.num_timesteps < manager.n_timesteps:
        # rl-zoo3 stops quietly on KeyboardInterrupt; a run cut short is not a finished run.
        raise RuntimeError(f"training stopped at {model.num_timesteps} of {manager.n_timesteps} steps")
    evaluate_at_end(manager.callbacks, model)
    measured = so_far()
    train_seconds = measured["learn_seconds"] - measured["eval_seconds"] - measured["checkpoint_seconds"]
    return Path(manager.save_path), {
        "n_timesteps": int(manager.n_timesteps),
        "budget_rule": manager.budget_rule,
        "config": config,
        "parameters": parameters,
        **measured,
        "steps_per_second": model.num_timesteps / train_seconds,
    }


def evaluate_at_end(callbacks: list[Any], model: Any) -> None:
    """
    Evaluate once more at the end of training unless the last evaluation was at the last step: a run shorter than
    its evaluation interval (or not a multiple of it) still ends with an evaluation of the model it hands back.

    :param callbacks: the ExperimentManager's callbacks (no evaluation callback: nothing to do)
    :param model: the trained model
    """
    for callback in callbacks:
        if isinstance(callback, EvalCallback):
            done = callback.evaluations_timesteps
            if not done or done[-1] != model.num_timesteps:
                callback.eval_freq = 1  # the next step of the callback evaluates (and saves evaluations.npz)
                callback.on_step()


def file_config(spec: RunSpec) -> dict[str, Any]:
    """
    What a run of ``spec`` would record as its ``config`` now, read from the hyperparameter files as they are
    (rl-zoo3's, and sap.yml for SAP) with the spec's overrides and the budget rule. Nothing is trained.

    :param spec: the run
    :return: the config, as JSON-compatible values (empty for the random policy, which has none)
    """
    if spec.algo == "random":
        return {}
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(io.StringIO()):
        _, saved_hyperparams = zoo_manager(spec, Path(tmp)).read_hyperparameters()
    return json.loads(json.dumps(saved_hyperparams, default=str))


def random_run(spec: RunSpec, folder: Path) -> tuple[Path, dict[str, Any]]:
    """
    Evaluate a uniform random policy with the runs' evaluation protocol: the random score of normalisation.

    :param spec: the run (``budget`` and ``eval_freq`` unused)
    :param folder: the log folder of this run alone
    :return: the run's folder and what its record says beyond the spec
    """
    save_path = folder / spec.folder / f"{spec.env_id}_1"
    save_path.mkdir(parents=True)
    env = make_vec_env(spec.env_id, n_envs=1, seed=spec.seed, monitor_dir=str(save_path))
    start = time.perf_counter()
    returns, lengths = evaluate_policy(
        RandomPolicy(env.action_space, spec.seed), env, n_eval_episodes=spec.eval_episodes, return_episode_rewards=True
    )
    seconds = time.perf_counter() - start
    # The layout of rl-zoo3's EvalCallback: one evaluation, at step 0.
    np.savez(
        save_path / "evaluations.npz", timesteps=np.array([0]), results=np.array([returns]), ep_lengths=np.array([lengths])
    )
    return save_path, {"n_timesteps": 0, "budget_rule": {}, "config": {}, "parameters": {}, "eval_seconds": seconds}


def execute(spec: RunSpec, command: str, checkpoint: CheckpointOptions | None = None) -> dict[str, Any]:
    """
    Run one spec in a temporary folder, catching its failure.

    :param spec: the run
    :param command: the command that started the grid, for the record
    :param checkpoint: where and how often to write checkpoints, from which the run resumes (None: none)
    :return: ``status`` (``finished`` or ``crashed``), ``record`` (the JSON record), ``files`` (relative path
        to bytes, the record included) or ``error`` and ``log_tail``
    """
    th.set_num_threads(1)  # runs go side by side, one per core
    log = io.StringIO()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        try:
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                if spec.algo == "random":
                    save_path, measured = random_run(spec, Path(tmp))
                else:
                    save_path, measured = zoo_run(spec, Path(tmp), checkpoint)
            if final_return(save_path) is None:
                raise RuntimeError(f"the run made no evaluation (eval_freq {spec.eval_freq}): it has no final return")
        except Exception:
            return {"status": "crashed", "spec": spec, "error": traceback.format_exc(), "log_tail": log.getvalue()[-4000:]}
        record = {
            "status": "finished",
            **spec.settings(),
            "wall_seconds": time.perf_counter() - start,
            **measured,
            "final_return": final_return(save_path),
            "command": command,
            "commit": code_commit(),
            "machine": machine_description(),
            "host": platform.node(),
            "versions": versions(),
            "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        }
        files = {str(path.relative_to(save_path)): path.read_bytes() for pattern in KEPT for path in save_path.glob(pattern)}
    files[RECORD] = (json.dumps(record, indent=2) + "\n").encode()
    return {"status": "finished", "spec": spec, "record": record, "files": files}


def final_return(save_path: Path) -> float | None:
    """:return: the mean return of the last evaluation in ``evaluations.npz``, or None if there was none"""
    path = save_path / "evaluations.npz"
    if not path.exists():
        return None
    results = np.load(path)["results"]
    return float(results[-1].mean()) if len(results) else None
