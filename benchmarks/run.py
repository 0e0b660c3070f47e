"""A grid of training runs through rl-zoo3's training code, each run into a study's tables.

Usage: ``python -m benchmarks.run --algos sap sac --envs HalfCheetah-v4 --seeds 0 10 20 --budget 50000 --study suite``

Each finished run goes into its study's tables (``benchmarks/results/<study>/runs.csv`` and ``evaluations.csv``,
:mod:`benchmarks.study`), which are what is committed. Its own folder is ``<log-folder>/<algo>/<env>_<n>/``, outside
the checkout by default, as ``python -m rl_zoo3.train -f <log-folder>`` writes it (``evaluations.npz``, the monitor
file), plus SB3's ``progress.csv`` and ``record.json`` (exact config, wall time, steps/s, versions, machine). A SAP
variant is an algorithm folder of its own (``sap-fixed``), so ``python -m rl_zoo3.plots.all_plots -f <log-folder>
--algos sap sap-fixed`` plots it. Runs the study (or, without one, the log folder) holds are skipped; a crash is
reported and the grid goes on. Runs go to a local process pool, or with ``--ray-address`` to Ray.

Long runs: ``--checkpoint-freq N`` writes a checkpoint of each run every N steps into ``--checkpoint-dir`` (outside
the checkout by default), and the run's record so far into ``<log-folder>/running/`` and its study (status
``running``). The same command run again
resumes every unfinished run from its last complete checkpoint, with the same evaluations as a run never stopped;
a finished run's checkpoints are deleted unless ``--keep-checkpoints``. ``--keep-models`` keeps the model of every
checkpoint (without its replay buffer), for ``python -m benchmarks.measure greedy --step``.
"""

import argparse
import json
import multiprocessing
import os
import shutil
import signal
import sys
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from benchmarks.checkpoint import DEFAULT_DIRECTORY, SPEC, CheckpointOptions, checkpoints, remove
from benchmarks.common import command_line
from benchmarks.protocol import ALGOS, AUTHORS_SEEDS, VARIANTS, variant_spec
from benchmarks.study import add_run, read_runs, run_id, study_folder
from benchmarks.training import RECORD, RunSpec, execute, file_config

# Where the runs' own folders go, by study, outside the checkout.
LOG_FOLDERS = Path.home() / ".cache" / "sb3-sap" / "runs"
CRASHES = "crashed"
# Where a run that writes checkpoints keeps its record so far, under the log folder.
RUNNING = "running"


def build_grid(args: argparse.Namespace) -> list[RunSpec]:
    """:return: the runs the command line asks for, each once"""
    grid: dict[tuple[str, str, int], RunSpec] = {}
    for env_id in args.envs:
        for algo in args.algos:
            for variant in args.variants if algo == "sap" else ["default"]:
                folder, overrides = variant_spec(env_id, variant) if algo == "sap" else (algo, {})
                for seed in args.seeds:
                    grid.setdefault(
                        (folder, env_id, seed),
                        RunSpec(
                            algo=algo,
                            env_id=env_id,
                            seed=seed,
                            budget=args.budget,
                            eval_freq=args.eval_freq,
                            eval_episodes=args.eval_episodes,
                            variant=variant if overrides else "default",
                            folder=folder,
                            hyperparams={**overrides, **(args.hyperparams or {})} if algo != "random" else {},
                        ),
                    )
    return list(grid.values())


def load_records(log_folder: Path, study: Path | None = None) -> dict[tuple[str, str, int], tuple[Path, dict[str, Any]]]:
    """:return: every finished run's folder (or study) and record, by (algorithm folder, env, seed): the study's
    runs where there is one, else the log folder's"""
    records = {}
    if study is not None:
        for record in read_runs(study).values():
            if record.get("status") == "finished":
                records[(record["folder"], record["env_id"], record["seed"])] = (study, record)
        return records
    for path in sorted(log_folder.glob(f"*/*/{RECORD}")):
        record = json.loads(path.read_text())
        if record.get("status", "finished") != "finished":
            continue  # a run's record so far (RUNNING)
        records[(record["folder"], record["env_id"], record["seed"])] = (path.parent, record)
    return records


@dataclass
class Summary:
    """
    What a grid did: runs by outcome. ``conflicts``: finished runs made with other settings, or with other values
    in the hyperparameter file than it holds now; they are left alone, not re-run.
    """

    finished: list[RunSpec] = field(default_factory=list)
    skipped: list[RunSpec] = field(default_factory=list)
    conflicts: list[RunSpec] = field(default_factory=list)
    crashed: dict[str, str] = field(default_factory=dict)


def run_name(spec: RunSpec) -> str:
    """:return: the run's name, in its study and for its checkpoints"""
    return run_id(spec.settings())


def crash_path(log_folder: Path, spec: RunSpec) -> Path:
    return log_folder / CRASHES / f"{run_name(spec)}.json"


@dataclass
class Checkpointing:
    """
    How a grid checkpoints its runs.

    :param freq: steps between two checkpoints of a run
    :param directory: the folder of every run's checkpoints (each run in a folder of its own)
    :param keep: keep a finished run's checkpoints
    :param keep_models: keep the model of every checkpoint, after the run too
    """

    freq: int
    directory: Path = DEFAULT_DIRECTORY
    keep: bool = False
    keep_models: bool = False

    def options(self, spec: RunSpec, log_folder: Path, study: Path | None = None) -> CheckpointOptions | None:
        """
        :return: where ``spec`` writes its checkpoints and its record so far; None where the folder holds another
            run's checkpoints (other settings or hyperparameters), which are left alone
        """
        if spec.algo == "random":
            return None  # nothing trains
        directory = self.directory / run_name(spec)
        identity = {"spec": spec.settings(), "config": file_config(spec)}
        found = directory / SPEC
        if found.exists() and json.loads(found.read_text()) != identity:
            raise ValueError(
                f"{directory} holds checkpoints of a run with other settings or hyperparameters: move it, or pass "
                "another --checkpoint-dir"
            )
        directory.mkdir(parents=True, exist_ok=True)
        found.write_text(json.dumps(identity, indent=2) + "\n")
        return CheckpointOptions(directory, self.freq, log_folder / RUNNING / run_name(spec), study, self.keep_models)

    def finish(self, spec: RunSpec, log_folder: Path) -> None:
        """A run is saved: its record so far goes, and its checkpoints unless they are kept (its models stay where they
        are kept)."""
        shutil.rmtree(log_folder / RUNNING / run_name(spec), ignore_errors=True)
        if self.keep:
            return
        if self.keep_models:
            for found in checkpoints(self.directory / run_name(spec)):
                remove(found, keep_model=True)
        else:
            shutil.rmtree(self.directory / run_name(spec), ignore_errors=True)


def save(log_folder: Path, result: dict[str, Any]) -> Path:
    """Write a finished run's files in rl-zoo3's layout, as the next run number of its algorithm and env."""
    from rl_zoo3.utils import get_latest_run_id

    spec: RunSpec = result["spec"]
    log_path = log_folder / spec.folder
    run_path = log_path / f"{spec.env_id}_{get_latest_run_id(str(log_path), spec.env_id) + 1}"
    for name, content in result["files"].items():
        (run_path / name).parent.mkdir(parents=True, exist_ok=True)
        (run_path / name).write_bytes(content)
    crash_path(log_folder, spec).unlink(missing_ok=True)
    return run_path


def local_pool(
    specs: list[RunSpec], command: str, workers: int, checkpoints: dict[str, CheckpointOptions | None] | None = None
) -> Iterator[tuple[RunSpec, dict[str, Any]]]:
    """Run ``specs`` in a process pool, yielding each result as it comes; ``checkpoints``: each run's, by run name."""
    # spawn: a forked child would inherit torch's thread pool and the parent's state.
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(workers, len(specs)), mp_context=context)
    try:
        checkpoints = checkpoints or {}
        futures = {pool.submit(execute, spec, command, checkpoints.get(run_name(spec))): spec for spec in specs}
        for future in as_completed(futures):
            try:
                yield futures[future], future.result()
            except Exception as error:  # the worker process itself died
                yield futures[future], {"status": "crashed", "error": repr(error), "log_tail": ""}
    except BaseException:
        # A grid that is stopped (Ctrl-C, SIGTERM, an error here) stops its runs: the pool's shutdown alone
        # would let each worker train to the end of its run.
        for process in multiprocessing.active_children():
            process.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def ray_tasks(specs: list[RunSpec], command: str, address: str, workers: int) -> Iterator[tuple[RunSpec, dict[str, Any]]]:
    """Run ``specs`` as Ray tasks, one CPU each, yielding each result as it comes."""
    try:
        import ray
    except ImportError as error:
        raise SystemExit("--ray-address needs Ray: pip install 'sb3-sap[ray]'") from error
    import benchmarks
    import sb3_sap

    if address == "local":
        # A private instance; its workers find this checkout as the driver does.
        path = os.pathsep.join([str(Path(benchmarks.__file__).parents[1]), os.environ.get("PYTHONPATH", "")])
        ray.init(num_cpus=workers, include_dashboard=False, runtime_env={"env_vars": {"PYTHONPATH": path}})
    else:
        # The cluster's nodes need the dependencies (pip install "sb3-sap[zoo,benchmarks]"); the code of this
        # checkout travels with the tasks.
        modules = [str(Path(module.__file__).parent) for module in (benchmarks, sb3_sap)]
        ray.init(address=address, runtime_env={"py_modules": modules, "excludes": ["results/"]})
    # Ray retries a task whose worker or node died; an exception of the run itself is a crash, not retried.
    remote = ray.remote(num_cpus=1, max_retries=3)(execute)
    try:
        refs = {remote.remote(spec, command): spec for spec in specs}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                yield refs[done[0]], ray.get(done[0])
            except Exception as error:
                yield refs[done[0]], {"status": "crashed", "error": repr(error), "log_tail": ""}
    finally:
        ray.shutdown()


def run_grid(
    specs: list[RunSpec],
    log_folder: Path,
    ray_address: str | None = None,
    workers: int | None = None,
    command: str = "",
    checkpointing: Checkpointing | None = None,
    study: Path | None = None,
) -> Summary:
    """
    Run the specs that have no finished record yet, and write each record as it comes.

    :param specs: the grid
    :param log_folder: rl-zoo3's ``-f`` folder
    :param ray_address: ``auto``, a cluster's address or ``local`` for Ray; None for the local process pool
    :param workers: runs side by side (default: one per CPU)
    :param command: the command line, for the records
    :param checkpointing: write checkpoints, and resume each run from its newest (local process pool only)
    :param study: the study each finished run goes into (:mod:`benchmarks.study`), None for none
    :return: what happened to each run
    """
    if checkpointing is not None and ray_address is not None:
        raise ValueError("checkpoints are written on this machine: --checkpoint-freq cannot be combined with --ray-address")
    summary = Summary()
    records = load_records(log_folder, study)
    todo = []
    for spec in specs:
        found = records.get((spec.folder, spec.env_id, spec.seed))
        if found is None:
            todo.append(spec)
        elif any(found[1].get(key) != value for key, value in spec.settings().items()):
            summary.conflicts.append(spec)
            print(f"conflict: {found[0]} holds a finished run with other settings; left alone (use another -f)")
        elif found[1].get("config") != file_config(spec):
            # The spec names a file's entry, not its values: a run made before the entry changed is not this run.
            summary.conflicts.append(spec)
            print(
                f"conflict: {found[0]} was made with other values in the hyperparameter file; left alone "
                "(move it, or use another -f)"
            )
        else:
            summary.skipped.append(spec)
    if summary.skipped:
        print(f"{len(summary.skipped)} of {len(specs)} runs already finished in {log_folder}: skipped")
    if not todo:
        return summary
    workers = workers or os.cpu_count() or 1
    if ray_address is None:
        checkpoints = (
            {run_name(spec): checkpointing.options(spec, log_folder, study) for spec in todo} if checkpointing else {}
        )
        results = local_pool(todo, command, workers, checkpoints)
    else:
        results = ray_tasks(todo, command, ray_address, workers)
    with tqdm(total=len(todo), desc="runs", unit="run") as bar:
        for spec, result in results:
            name = f"{spec.folder} {spec.env_id} seed {spec.seed}"
            if result["status"] == "finished":
                path = save(log_folder, result)
                if study is not None:
                    files = result["files"]
                    add_run(study, result["record"], files.get("evaluations.npz"), files.get("progress.csv"))
                if checkpointing is not None:
                    checkpointing.finish(spec, log_folder)
                summary.finished.append(spec)
                bar.write(f"finished {name}: {path}, final return {result['record']['final_return']}")
            else:
                summary.crashed[name] = result["error"]
                path = crash_path(log_folder, spec)
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(
                    json.dumps({"spec": spec.settings(), **{k: result[k] for k in ("error", "log_tail")}}, indent=2)
                )
                bar.write(f"CRASHED {name} (details in {path}):\n{result['error'].strip().splitlines()[-1]}")
            bar.update()
    return summary


def positive(text: str) -> int:
    """:return: ``text`` as a positive int: a run without evaluations has no final return, so it is refused"""
    if int(text) <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, not {text}")
    return int(text)


def parser() -> argparse.ArgumentParser:
    from rl_zoo3.utils import StoreDict

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS, help="random: the random policy's score")
    parser.add_argument("--envs", nargs="+", default=["Pendulum-v1"])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(AUTHORS_SEEDS), help="default: the authors' seeds")
    parser.add_argument("--budget", type=int, default=None, help="training steps (default: each file's n_timesteps)")
    parser.add_argument(
        "--eval-freq", type=positive, default=5000, help="steps between evaluations, and one at the end (authors: 5000)"
    )
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per evaluation (authors: 10)")
    parser.add_argument(
        "--study", default=None, help="the study the runs go into: a folder name under benchmarks/results, or a path"
    )
    parser.add_argument(
        "-f", "--log-folder", type=Path, default=None, help=f"rl-zoo3's log folder (default: {LOG_FOLDERS}/<study>)"
    )
    parser.add_argument("--variants", nargs="+", default=["default"], choices=list(VARIANTS), help="SAP variants")
    parser.add_argument(
        "-params", "--hyperparams", nargs="+", action=StoreDict, help="override hyperparameters of every algorithm (key:value)"
    )
    parser.add_argument("--ray-address", default=None, help="'auto', a cluster address, or 'local' for a private instance")
    parser.add_argument("--workers", type=int, default=None, help="runs side by side (default: one per CPU)")
    parser.add_argument(
        "--checkpoint-freq", type=positive, default=None, help="steps between checkpoints of a run (default: none)"
    )
    parser.add_argument(
        "--checkpoint-dir", type=Path, default=DEFAULT_DIRECTORY, help=f"where checkpoints go (default: {DEFAULT_DIRECTORY})"
    )
    parser.add_argument("--keep-checkpoints", action="store_true", help="keep a finished run's checkpoints")
    parser.add_argument(
        "--keep-models",
        action="store_true",
        help="keep the model of every checkpoint, without its replay buffer (benchmarks.measure greedy --step)",
    )
    return parser


def main(argv: list[str] | None = None) -> Summary:
    """
    :param argv: command-line arguments
    :return: what happened to each run
    """
    command = parser()
    args = command.parse_args(argv)
    if args.keep_models and args.checkpoint_freq is None:
        command.error("--keep-models keeps the models of checkpoints: it needs --checkpoint-freq")
    specs = build_grid(args)
    # SIGTERM (a job scheduler's stop, ``kill``) unwinds like Ctrl-C, so that the pool stops its runs.
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        checkpointing = None
        if args.checkpoint_freq is not None:
            checkpointing = Checkpointing(args.checkpoint_freq, args.checkpoint_dir, args.keep_checkpoints, args.keep_models)
        study = study_folder(args.study) if args.study else None
        log_folder = args.log_folder or LOG_FOLDERS / (study.name if study else "runs")
        summary = run_grid(specs, log_folder, args.ray_address, args.workers, command_line(), checkpointing, study)
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(
        f"{len(summary.finished)} finished, {len(summary.skipped)} skipped, {len(summary.conflicts)} conflicts, "
        f"{len(summary.crashed)} crashed"
    )
    for name, error in summary.crashed.items():
        print(f"  crashed: {name}: {error.strip().splitlines()[-1]}")
    return summary


if __name__ == "__main__":
    sys.exit(1 if main().crashed else 0)
