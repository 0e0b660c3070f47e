"""Checkpoints of a benchmark run, so that a run stopped at any moment resumes and gives the same evaluations.

A checkpoint is taken between two rollouts (after the gradient steps of a step, before the next action), every
``freq`` steps. It holds what SB3's ``save`` holds (the model, its optimizers, alpha, the particles and the target
networks, ``num_timesteps``, ``_n_updates``), the replay buffer, and what ``save`` leaves out: the RNG states
(Python, numpy, torch, the action space's), the state of every layer of the training and evaluation environments
(MuJoCo's integration state, the time limit's step count, the episode's rewards so far, each layer's RNG), the
evaluation callback's results and counters, and the run's files so far (the monitor file, ``progress.csv``,
``evaluations.npz``).

Each checkpoint is a folder ``step-<k>`` written as ``step-<k>.tmp`` and renamed once complete, so a kill while one
is written leaves the previous one usable; the previous one is removed after the rename.
"""

import json
import os
import pickle
import random
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.logger import CSVOutputFormat
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

# Where checkpoints go unless --checkpoint-dir says otherwise: outside any checkout, as they are large (a 1M-step
# run's replay buffer is about 170 MB) and belong to one machine.
DEFAULT_DIRECTORY = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "sb3-sap" / "checkpoints"
MODEL = "model.zip"
BUFFER = "replay_buffer.pkl"
STATE = "state.pkl"
SPEC = "spec.json"
# Where a run that keeps its models (``--keep-models``) keeps each older checkpoint's model, as ``step-<k>.zip``.
MODELS = "models"
# Attributes of an environment layer that are not its state: the layers it wraps, MuJoCo's model and data (whose
# state is taken with mj_getState), the renderer, the monitor's open file, constructor arguments.
NOT_STATE = frozenset(
    {"env", "venv", "envs", "model", "data", "mujoco_renderer", "results_writer", "_saved_kwargs", "_ezpickle_args"}
    | {"_ezpickle_kwargs", "spec", "_cached_spec"}
)
EVAL_STATE = (
    "n_calls",
    "num_timesteps",
    "best_mean_reward",
    "last_mean_reward",
    "evaluations_results",
    "evaluations_timesteps",
    "evaluations_length",
    "evaluations_successes",
    "_is_success_buffer",
)
# What SB3's load sets anew although the run goes on from it (load resets the last observation).
MODEL_STATE = ("_last_obs", "_last_original_obs", "_last_episode_starts")


@dataclass
class CheckpointOptions:
    """
    :param directory: the folder of this run's checkpoints
    :param freq: steps between two checkpoints
    :param progress_folder: where the run's record so far (``record.json``, ``evaluations.npz``) is written at every
        checkpoint, None for nowhere
    :param study: the study whose tables get the run's record so far at every checkpoint (:mod:`benchmarks.study`)
    :param keep_models: keep the model of each checkpoint that a newer one replaces, in ``directory / MODELS``
    """

    directory: Path
    freq: int
    progress_folder: Path | None = None
    study: Path | None = None
    keep_models: bool = False


def layers(venv: VecEnv) -> Iterator[Any]:
    """:return: every layer of ``venv``: its VecEnv wrappers, the VecEnv, and each environment's wrappers down to the env"""
    while isinstance(venv, VecEnvWrapper):
        yield venv
        venv = venv.venv
    yield venv
    for env in getattr(venv, "envs", []):
        while True:
            yield env
            if not hasattr(env, "env"):
                break
            env = env.env


def env_state(venv: VecEnv) -> list[dict[str, Any]]:
    """
    :param venv: a VecEnv whose environments run in this process (DummyVecEnv)
    :return: for each layer, its picklable attributes, and MuJoCo's integration state for a MuJoCo env
    """
    import mujoco

    states = []
    for layer in layers(venv):
        state = {}
        for key, value in vars(layer).items():
            if key in NOT_STATE:
                continue
            try:
                state[key] = pickle.dumps(value)
            except Exception:  # a handle or a lock: not state of the episode
                continue
        data = getattr(layer, "data", None)
        if isinstance(data, mujoco.MjData):
            physics = np.empty(mujoco.mj_stateSize(layer.model, mujoco.mjtState.mjSTATE_INTEGRATION))
            mujoco.mj_getState(layer.model, data, physics, mujoco.mjtState.mjSTATE_INTEGRATION)
            state["__mujoco__"] = pickle.dumps(physics)
        states.append({"type": type(layer).__name__, "state": state})
    return states


def restore_env_state(venv: VecEnv, states: list[dict[str, Any]]) -> None:
    """Put each layer of ``venv`` back in the state ``env_state`` took; the layers must be the same."""
    import mujoco

    found = list(layers(venv))
    if [type(layer).__name__ for layer in found] != [state["type"] for state in states]:
        raise ValueError(f"the checkpoint's environment layers are {[s['type'] for s in states]}, not those of {venv}")
    for layer, saved in zip(found, states, strict=True):
        state = {key: pickle.loads(value) for key, value in saved["state"].items()}
        physics = state.pop("__mujoco__", None)
        vars(layer).update(state)
        if physics is not None:
            mujoco.mj_setState(layer.model, layer.data, physics, mujoco.mjtState.mjSTATE_INTEGRATION)


def monitors(venv: VecEnv) -> list[Monitor]:
    return [layer for layer in layers(venv) if isinstance(layer, Monitor) and layer.results_writer is not None]


def csv_formats(model: Any) -> list[CSVOutputFormat]:
    logger = getattr(model, "_logger", None)
    return [output for output in logger.output_formats if isinstance(output, CSVOutputFormat)] if logger else []


def rewrite(handle: Any, text: str) -> None:
    """Replace what an open text file holds by ``text``; later writes through ``handle`` append to it."""
    handle.seek(0)
    handle.truncate()
    handle.write(text)
    handle.flush()


def read_handle(handle: Any) -> str:
    handle.flush()
    return Path(handle.name).read_text()


def eval_callbacks(callbacks: list[BaseCallback]) -> list[EvalCallback]:
    return [callback for callback in callbacks if isinstance(callback, EvalCallback)]


def step_of(path: Path) -> int:
    """:return: the step of a checkpoint's folder ``step-<k>`` or of its kept model ``step-<k>.zip``"""
    return int(path.stem.split("-")[1])


def checkpoints(directory: Path) -> list[Path]:
    """:return: the complete checkpoints in ``directory``, oldest first"""
    if not directory.is_dir():
        return []
    found = [path for path in directory.glob("step-*") if path.is_dir() and not path.name.endswith(".tmp")]
    return sorted((path for path in found if (path / STATE).exists()), key=step_of)


def latest(directory: Path) -> Path | None:
    """:return: the newest complete checkpoint in ``directory``, None if there is none"""
    found = checkpoints(directory)
    return found[-1] if found else None


def write_checkpoint(
    directory: Path, model: Any, callbacks: list[BaseCallback], extra: dict[str, Any], keep_models: bool = False
) -> Path:
    """
    Write a checkpoint of a run between two rollouts.

    :param directory: the run's checkpoint folder
    :param model: the model being trained
    :param callbacks: the run's callbacks (the evaluation callback's results are kept)
    :param extra: more of the run's own state (timings), handed back by ``restore``
    :param keep_models: move the model of the checkpoint this one replaces to ``directory / MODELS`` before removing
        the rest of it
    :return: the checkpoint's folder
    """
    final = directory / f"step-{model.num_timesteps:09d}"
    partial = final.with_name(final.name + ".tmp")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    model.save(partial / MODEL)
    model.save_replay_buffer(partial / BUFFER)
    evaluators = eval_callbacks(callbacks)
    files = {name: read_handle(handle) for name, handle in run_files(model, callbacks).items()}
    state = {
        "num_timesteps": model.num_timesteps,
        "model": {key: getattr(model, key, None) for key in MODEL_STATE},
        "rng": {
            "python": random.getstate(),
            "numpy": np.random.get_state(),
            "torch": th.get_rng_state(),
            "action_space": model.action_space.np_random.bit_generator.state,
        },
        "train_env": env_state(model.get_env()),
        "eval_envs": [env_state(callback.eval_env) for callback in evaluators],
        "eval_callbacks": [{key: getattr(callback, key) for key in EVAL_STATE} for callback in evaluators],
        "csv_keys": [list(output.keys) for output in csv_formats(model)],
        "files": files,
        "extra": extra,
    }
    with open(partial / STATE, "wb") as file:
        pickle.dump(state, file)
        file.flush()
        os.fsync(file.fileno())
    os.replace(partial, final)
    for older in checkpoints(directory):
        if older != final:
            remove(older, keep_model=keep_models)
    return final


def remove(checkpoint: Path, keep_model: bool = False) -> None:
    """Remove a checkpoint; with ``keep_model``, its model goes first to its run's ``MODELS`` as ``step-<k>.zip``."""
    if keep_model and (checkpoint / MODEL).exists():
        (checkpoint.parent / MODELS).mkdir(exist_ok=True)
        os.replace(checkpoint / MODEL, checkpoint.parent / MODELS / f"{checkpoint.name}.zip")
    shutil.rmtree(checkpoint, ignore_errors=True)


def kept_models(directory: Path) -> dict[int, Path]:
    """:return: the model of every checkpoint of a run by its step: those kept in ``MODELS`` and the complete
    checkpoints'"""
    kept = {step_of(path): path for path in (directory / MODELS).glob("step-*.zip")}
    return kept | {step_of(path): path / MODEL for path in checkpoints(directory)}


def run_files(model: Any, callbacks: list[BaseCallback]) -> dict[str, Any]:
    """:return: the run's files that grow as it goes (monitor files, SB3's csv log), by name, as open handles"""
    handles = {}
    for callback_env in [model.get_env(), *(callback.eval_env for callback in eval_callbacks(callbacks))]:
        for monitor in monitors(callback_env):
            handles[Path(monitor.results_writer.file_handler.name).name] = monitor.results_writer.file_handler
    for output in csv_formats(model):
        handles[Path(output.file.name).name] = output.file
    return handles


def restore(checkpoint: Path, model: Any, callbacks: list[BaseCallback]) -> tuple[Any, dict[str, Any]]:
    """
    Load a checkpoint into a run set up afresh (the same environments, callbacks and logger, built as the first time).

    :param checkpoint: a folder written by ``write_checkpoint``
    :param model: the model the run built; its environment and logger are taken over
    :param callbacks: the run's callbacks, as built the first time
    :return: the restored model (to train with ``reset_num_timesteps=False``) and the ``extra`` the checkpoint holds
    """
    with open(checkpoint / STATE, "rb") as file:
        state = pickle.load(file)
    env, logger = model.get_env(), getattr(model, "_logger", None)
    restored = type(model).load(checkpoint / MODEL, env=env, device=model.device)
    restored.load_replay_buffer(checkpoint / BUFFER)
    if logger is not None:
        restored.set_logger(logger)
    for key, value in state["model"].items():
        setattr(restored, key, value)
    restore_env_state(env, state["train_env"])
    evaluators = eval_callbacks(callbacks)
    for callback, env_saved, saved in zip(evaluators, state["eval_envs"], state["eval_callbacks"], strict=True):
        restore_env_state(callback.eval_env, env_saved)
        for key, value in saved.items():
            setattr(callback, key, value)
    for output, keys in zip(csv_formats(restored), state["csv_keys"], strict=True):
        output.keys = list(keys)
    handles = run_files(restored, callbacks)
    for name, text in state["files"].items():
        rewrite(handles[name], text)
    # Last, after everything that draws while it is built: the run goes on with the generators where they were.
    random.setstate(state["rng"]["python"])
    np.random.set_state(state["rng"]["numpy"])
    th.set_rng_state(state["rng"]["torch"])
    restored.action_space.np_random.bit_generator.state = state["rng"]["action_space"]
    return restored, state["extra"]


class RunCheckpoint(BaseCallback):
    """
    Writes a checkpoint at the first rollout boundary at or past every ``freq`` steps (the gradient steps of the last
    step done, the next action not yet taken), and the run's record so far.

    :param options: where and how often
    :param callbacks: the run's other callbacks (their state goes into the checkpoint)
    :param extra: called at each checkpoint for the run's own state (timings)
    :param record: called at each checkpoint for the record so far, written to ``options.progress_folder``
    """

    def __init__(self, options: CheckpointOptions, callbacks: list[BaseCallback], extra: Any, record: Any) -> None:
        super().__init__()
        self.options = options
        self.callbacks = callbacks
        self.extra = extra
        self.record = record
        self.last: int | None = None
        self.seconds = 0.0  # spent writing checkpoints

    def _on_training_start(self) -> None:
        self.last = self.num_timesteps

    def _on_rollout_start(self) -> None:
        steps = self.model.num_timesteps
        assert self.last is not None
        if steps // self.options.freq > self.last // self.options.freq:
            self.last = steps
            start = time.perf_counter()
            write_checkpoint(self.options.directory, self.model, self.callbacks, self.extra(), self.options.keep_models)
            self.seconds += time.perf_counter() - start
            logs = {Path(output.file.name).name: read_handle(output.file) for output in csv_formats(self.model)}
            write_progress(self.options, self.record(), self.callbacks, logs.get("progress.csv"))

    def _on_step(self) -> bool:
        return True


def write_progress(
    options: CheckpointOptions, record: dict[str, Any], callbacks: list[BaseCallback], progress: str | None = None
) -> None:
    """Write a running run's record and its evaluations so far, each file replaced whole, and into its study with
    its SB3 log so far (``progress``)."""
    evaluations = [npz_bytes(callback) for callback in eval_callbacks(callbacks) if callback.evaluations_timesteps]
    if options.progress_folder is not None:
        options.progress_folder.mkdir(parents=True, exist_ok=True)
        if evaluations:
            replace_bytes(options.progress_folder / "evaluations.npz", evaluations[0])
        replace_bytes(options.progress_folder / "record.json", (json.dumps(record, indent=2) + "\n").encode())
    if options.study is not None:
        from benchmarks.study import add_run

        add_run(options.study, record, evaluations[0] if evaluations else None, progress.encode() if progress else None)


def npz_bytes(callback: EvalCallback) -> bytes:
    import io

    buffer = io.BytesIO()
    np.savez(
        buffer,
        timesteps=np.array(callback.evaluations_timesteps),
        results=np.array(callback.evaluations_results),
        ep_lengths=np.array(callback.evaluations_length),
    )
    return buffer.getvalue()


def replace_bytes(path: Path, content: bytes) -> None:
    """Write ``path`` through a temporary file and a rename, so that a reader never sees half of it."""
    partial = path.with_name(path.name + ".tmp")
    partial.write_bytes(content)
    os.replace(partial, path)
