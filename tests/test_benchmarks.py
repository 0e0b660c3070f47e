"""The benchmark pipeline: runner (local pool and Ray), records, rl-zoo3's plots, the report stage and its tables.

Every run writes into pytest's tmp_path, never into the committed records.
"""

import inspect
import io
import json
import os
import pickle
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from filelock import FileLock

from benchmarks import figures, measure, protocol, report, run, specs, study, tables
from benchmarks.records import Run, describe
from benchmarks.training import RunSpec
from sb3_sap import SAP

ROOT = Path(__file__).resolve().parents[1]
ENV = "Pendulum-v1"
# 2 algorithms x 1 task x 2 seeds, 200 steps, plus the random policy's score (evaluation only).
TINY = ["--algos", "sap", "sac", "random", "--envs", ENV, "--seeds", "0", "1", "--budget", "200"]
TINY += ["--eval-freq", "100", "--eval-episodes", "2", "--workers", "2"]
# A run made to crash by a bad hyperparameter, in the same grid.
BAD = RunSpec("sap", ENV, seed=5, budget=200, eval_freq=100, eval_episodes=2, hyperparams={"n_particles": 0})


def subprocess_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), "MPLBACKEND": "Agg"}


@pytest.fixture(scope="session")
def tiny_grid(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """The tiny grid, run once per session: the first pytest-xdist worker runs it, the other reads it."""
    # Without xdist (``-p no:xdist``, or its plugin absent) there is one process, and no worker_id fixture.
    in_worker = "PYTEST_XDIST_WORKER" in os.environ
    root = tmp_path_factory.getbasetemp().parent if in_worker else tmp_path_factory.mktemp("shared")
    folder, outcome = root / "tiny_grid", root / "tiny_grid.json"
    with FileLock(str(root / "tiny_grid.lock")):
        if not outcome.exists():
            specs = [*run.build_grid(run.parser().parse_args(TINY)), BAD]
            summary = run.run_grid(specs, folder, workers=2, command="pytest", study=study_of(folder))
            finished = [(spec.folder, spec.seed) for spec in summary.finished]
            outcome.write_text(json.dumps({"finished": finished, "crashed": summary.crashed}))
    return folder, json.loads(outcome.read_text())


def study_of(folder: Path) -> Path:
    """:return: the study that the tiny grid's runs go into, beside its log folder"""
    return folder.with_name("tiny_study")


def final_returns(folder: Path) -> dict[tuple[str, int], float]:
    records = [json.loads(path.read_text()) for path in folder.glob("*/*/record.json")]
    return {(record["folder"], record["seed"]): record["final_return"] for record in records}


def test_tiny_grid_through_the_local_pool(tiny_grid):
    folder, outcome = tiny_grid
    assert sorted(map(tuple, outcome["finished"])) == [(a, s) for a in ("random", "sac", "sap") for s in (0, 1)]
    for algo in ("sap", "sac"):
        for n in (1, 2):
            path = folder / algo / f"{ENV}_{n}"
            evaluations = np.load(path / "evaluations.npz")
            assert list(evaluations["timesteps"]) == [100, 200]
            assert evaluations["results"].shape == (2, 2)
            assert (path / "0.monitor.csv").exists() and (path / "progress.csv").exists()
            record = json.loads((path / "record.json").read_text())
            assert record["status"] == "finished" and record["n_timesteps"] == 200
            # The budget rule, the same for both: warm-up capped at a tenth of the budget, and recorded.
            assert record["budget_rule"]["learning_starts"][1] == 20 == record["config"]["learning_starts"]
            assert record["steps_per_second"] > 0 and record["parameters"]["total"] > 0
            assert {"torch", "stable_baselines3", "rl_zoo3"} <= set(record["versions"]) and record["machine"]
            assert record["final_return"] == pytest.approx(evaluations["results"][-1].mean())
    assert sorted(record["seed"] for record in map(json.loads, map(Path.read_text, folder.glob("sap/*/record.json")))) == [
        0,
        1,
    ]
    assert not list(folder.rglob("*.zip")), "the records must hold no model files"
    assert not list(folder.rglob("*.yml")), "the record holds the config: no copy of it in rl-zoo3's files"
    # SAP's particle diagnostics reach progress.csv, for Fig. 1.
    header = (folder / "sap" / f"{ENV}_1" / "progress.csv").read_text().splitlines()[0]
    assert "train/particle_mean_distance" in header and "train/particle_close_pairs" in header


def test_the_study_holds_every_run_of_the_grid(tiny_grid):
    folder, _ = tiny_grid
    runs, evaluations = study.read_runs(study_of(folder)), study.read_evaluations(study_of(folder))
    assert sorted(runs) == [f"{algo}_{ENV}_seed{seed}" for algo in ("random", "sac", "sap") for seed in (0, 1)]
    for path in folder.glob("*/*/record.json"):
        record = json.loads(path.read_text())
        name = study.run_id(record)
        # The row is the record: every value read back as it was written (the floats exactly).
        assert runs[name] == {"run": name, **record}
        data = np.load(path.parent / "evaluations.npz")
        steps, means, stds = evaluations[name]
        assert steps.tolist() == data["timesteps"].tolist()
        np.testing.assert_array_equal(means, data["results"].mean(axis=1))
        np.testing.assert_array_equal(stds, data["results"].std(axis=1))
        log = study.read_log(study_of(folder), name)
        assert log == (path.parent / "progress.csv").read_bytes() if record["algo"] != "random" else True
    with open(study_of(folder) / study.RUNS) as handle:
        assert handle.readline().strip().split(",")[: len(study.RUN_COLUMNS)] == study.RUN_COLUMNS


def test_a_run_of_a_study_is_replaced_not_repeated(tmp_path):
    record = {"folder": "sap", "env_id": ENV, "seed": 3, "algo": "sap", "status": "running", "timesteps": 100}
    buffer = io.BytesIO()
    np.savez(buffer, timesteps=np.array([100]), results=np.array([[1.0, 3.0]]))
    study.add_run(tmp_path, record, buffer.getvalue())
    buffer = io.BytesIO()
    np.savez(buffer, timesteps=np.array([100, 200]), results=np.array([[1.0, 3.0], [2.0, 2.0]]))
    study.add_run(tmp_path, {**record, "status": "finished", "config": {"n_particles": 8}}, buffer.getvalue(), b"a,b\n")
    (name,) = study.read_runs(tmp_path)
    assert study.read_runs(tmp_path)[name]["status"] == "finished"
    assert study.read_runs(tmp_path)[name]["config"] == {"n_particles": 8}
    steps, means, stds = study.read_evaluations(tmp_path)[name]
    assert steps.tolist() == [100, 200] and means.tolist() == [2.0, 2.0] and stds.tolist() == [1.0, 0.0]
    assert study.read_log(tmp_path, name) == b"a,b\n"


def test_a_log_folder_joins_a_study(tiny_grid, tmp_path):
    folder, _ = tiny_grid
    study.main([str(folder), str(tmp_path / "joined")])
    assert study.read_runs(tmp_path / "joined") == study.read_runs(study_of(folder))
    assert study.read_evaluations(tmp_path / "joined").keys() == study.read_evaluations(study_of(folder)).keys()


def test_second_invocation_skips_finished_runs(tiny_grid, monkeypatch, tmp_path):
    folder, _ = tiny_grid
    before = sorted(folder.rglob("*"))

    def no_runs(*args, **kwargs):
        raise AssertionError("a finished run was started again")

    monkeypatch.setattr(run, "local_pool", no_runs)
    summary = run.main([*TINY, "-f", str(folder)])
    assert len(summary.skipped) == 6 and not summary.finished
    assert sorted(folder.rglob("*")) == before
    # Other settings in the same folder are not mixed in: they are reported as conflicts.
    summary = run.main([*TINY[:-4], "--eval-episodes", "3", "--workers", "2", "-f", str(folder)])
    assert len(summary.conflicts) == 6 and not summary.finished
    # Nor is a run made with other values in the hyperparameter file than it holds now (an entry that changed).
    copy = tmp_path / "grid"
    shutil.copytree(folder, copy)
    path = copy / "sap" / f"{ENV}_1" / "record.json"
    record = json.loads(path.read_text())
    record["config"]["batch_size"] = 7
    path.write_text(json.dumps(record))
    summary = run.main([*TINY, "-f", str(copy)])
    assert [spec.seed for spec in summary.conflicts] == [record["seed"]] and len(summary.skipped) == 5
    # With a study, its tables say what is done, whatever the log folder holds (one lost with its machine).
    summary = run.main([*TINY, "--study", str(study_of(folder)), "-f", str(tmp_path / "lost")])
    assert len(summary.skipped) == 6 and not summary.finished


def test_a_crash_is_reported_and_the_grid_goes_on(tiny_grid):
    folder, outcome = tiny_grid
    # The bad run crashed with its error; the six others of the same grid finished (see above).
    assert list(outcome["crashed"]) == [f"sap {ENV} seed 5"] and "n_particles" in outcome["crashed"][f"sap {ENV} seed 5"]
    saved = json.loads((folder / "crashed" / f"sap_{ENV}_seed5.json").read_text())
    assert "n_particles" in saved["error"] and saved["spec"]["hyperparams"] == {"n_particles": 0}
    assert 5 not in {json.loads(path.read_text())["seed"] for path in folder.glob("sap/*/record.json")}


def children(pid: int) -> set[int]:
    """:return: the processes ``pid`` started (Linux's /proc)"""
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return {int(child) for child in path.read_text().split()} if path.exists() else set()


def alive(pid: int) -> bool:
    status = Path(f"/proc/{pid}/status")
    return status.exists() and "State:\tZ" not in status.read_text()


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads Linux's /proc")
def test_a_stopped_grid_stops_its_runs(tmp_path):
    import signal
    import time

    # Two runs far longer than the test; SIGTERM to the grid's process alone, as a job scheduler sends it.
    command = [sys.executable, "-m", "benchmarks.run", "--algos", "sac", "--envs", ENV, "--seeds", "0", "1"]
    command += ["--budget", "1000000", "--workers", "2", "-f", str(tmp_path)]
    grid = subprocess.Popen(command, env=subprocess_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 120
        while len(workers) < 2 and time.monotonic() < deadline:
            time.sleep(0.5)
            workers = {pid for pid in children(grid.pid) if "spawn_main" in Path(f"/proc/{pid}/cmdline").read_text()}
        assert len(workers) == 2, "the pool's workers did not start"
        time.sleep(5)  # into their runs
        grid.send_signal(signal.SIGTERM)
        assert grid.wait(timeout=60) == 128 + signal.SIGTERM
        deadline = time.monotonic() + 30
        while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert not any(alive(pid) for pid in workers), "the runs went on after the grid was stopped"
    finally:
        grid.kill()
        for pid in workers:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
def test_tiny_grid_through_ray_matches_the_local_pool(tiny_grid, tmp_path):
    pytest.importorskip("ray")
    folder, _ = tiny_grid
    summary = run.main([*TINY, "--ray-address", "local", "-f", str(tmp_path)])
    assert len(summary.finished) == 6 and not summary.crashed
    # Same seeds, same records: the executor changes nothing in a run.
    assert final_returns(tmp_path) == final_returns(folder)


@pytest.mark.slow
def test_rl_zoo3_plots_read_the_records(tiny_grid, tmp_path):
    folder, _ = tiny_grid
    output = tmp_path / "results"
    command = [sys.executable, "-m", "rl_zoo3.plots.all_plots", "-a", "sap", "sac", "-e", "Pendulum", "-f", str(folder)]
    done = subprocess.run([*command, "--no-display", "-o", str(output)], env=subprocess_env(), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    with open(f"{output}.pkl", "rb") as file:
        results = pickle.load(file)
    for algo in ("SAP", "SAC"):
        assert results["Pendulum"][f"{algo}-{folder}"]["last_evals"].shape == (2,)  # both seeds
    command = [
        sys.executable,
        "-m",
        "rl_zoo3.plots.plot_from_file",
        "-i",
        f"{output}.pkl",
        "--rliable",
        "-o",
        str(tmp_path / "fig"),
    ]
    done = subprocess.run(command, env=subprocess_env(), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_report_from_the_tiny_grid(tiny_grid, tmp_path):
    folder, _ = tiny_grid
    assert report.main(["--study", str(study_of(folder)), "--out", str(tmp_path), "--reps", "200"]) == 0
    text = (tmp_path / "README.md").read_text()
    finals = final_returns(folder)
    sap = [finals[("sap", seed)] for seed in (0, 1)]
    assert f"| {ENV} | SAP | {np.mean(sap):.1f} ± {np.std(sap):.1f} | 2 |" in text
    assert f"| {ENV} | SAC |" in text and f"| {ENV} | random policy |" in text
    assert "| SAP | " in text.split("<!-- aggregate -->")[1]  # the rliable table
    assert "learning_starts 1,000 -> 20" in text and "Budget: 200 steps; seeds [0, 1]" in text
    for name in (f"fig1_{ENV}", f"curves_{ENV}", "aggregate", "performance_profile"):
        assert (tmp_path / "figures" / f"{name}.png").stat().st_size > 0
    # What the records lack is listed, not a crash.
    assert "Missing: no records of the ablation variants on HalfCheetah-v4" in text
    assert "- HalfCheetah-v4, seeds 0, 10, 20:" in text


def test_report_without_records(tmp_path):
    assert report.main(["--study", str(tmp_path / "none"), "--out", str(tmp_path)]) == 0
    text = (tmp_path / "README.md").read_text()
    assert "Missing: no finished runs" in text and "Missing from the short protocol" in text


def a_run(seed: int, eval_freq: int = 1000, n_evaluations: int = 1) -> Run:
    """:return: a finished run that exists only in memory, evaluated every ``eval_freq`` steps"""
    record = {"n_timesteps": eval_freq * n_evaluations, "seed": seed, "eval_freq": eval_freq, "eval_episodes": 10}
    record |= {"machine": "m", "command": "c", "config": {}}
    timesteps = eval_freq * np.arange(1, n_evaluations + 1)
    return Run(Path("study"), f"run-{seed}", record, timesteps, np.arange(n_evaluations, dtype=float))


def test_a_caption_names_every_evaluation_setting():
    caption = describe([a_run(0, eval_freq=5000), a_run(10, eval_freq=2000)])
    assert "seeds [0, 10]; evaluation every 2,000 or 5,000 steps, 10 episodes." in caption


def test_a_caption_keeps_its_machines_apart():
    first, second = a_run(0), a_run(10)
    first.record["machine"], second.record["machine"] = "cpu A; torch 2", "cpu B; torch 2"
    assert "Machine: cpu A; torch 2 (1 thread per run)" in describe([first])
    assert "Machines: (1) cpu A; torch 2 / (2) cpu B; torch 2 (1 thread per run)" in describe([first, second])


def test_fig3ab_sets_the_entry_beside_the_particle_counts(tmp_path, monkeypatch):
    legends: dict[str, list[str]] = {}

    def keep_legend(fig, path, runs, shade=""):
        legends[path.stem] = [text.get_text() for text in fig.axes[0].get_legend().get_texts()]

    monkeypatch.setattr(figures, "save_figure", keep_legend)
    cheetah = "HalfCheetah-v4"
    groups = {("sap", cheetah): [a_run(0, n_evaluations=2)]}
    text = "\n".join(figures.figures(groups, [cheetah], tmp_path))
    # The default alone is no Fig. 3a/b.
    assert f"Missing: no records of SAP with N = 16, 64, 128 on {cheetah}" in text
    assert f"fig3ab_{cheetah}" not in legends
    groups[("sap-n16", cheetah)] = [a_run(10, n_evaluations=2), a_run(20, n_evaluations=2)]
    figures.figures(groups, [cheetah], tmp_path)
    n_particles = protocol.entry_values(cheetah)["n_particles"]
    assert legends[f"fig3ab_{cheetah}"] == ["SAP N=16 (2)", f"SAP N={n_particles} (sap.yml) (1)"]


def test_the_aggregate_is_the_same_on_every_call(tmp_path, monkeypatch):
    monkeypatch.setattr(figures, "save_figure", lambda *args, **kwargs: None)
    env_id = "Pendulum-v1"

    def finals(*returns: float) -> list[Run]:
        return [replace(a_run(seed), returns=np.array([r])) for seed, r in enumerate(returns)]

    groups = {
        ("random", env_id): finals(-1200.0, -1300.0),
        ("sap", env_id): finals(-150.0, -400.0, -900.0, -160.0, -700.0),
        ("sac", env_id): finals(-140.0, -600.0, -200.0, -1000.0, -300.0),
    }
    np.random.seed(1)
    first = figures.aggregate(groups, [env_id], tmp_path, reps=300)
    # The caller's global numpy stream is left where it was.
    after = np.random.random()
    np.random.seed(1)
    assert after == np.random.random()
    np.random.seed(2)
    assert figures.aggregate(groups, [env_id], tmp_path, reps=300) == first


def test_variants_map_to_folders():
    assert protocol.variant_spec("HalfCheetah-v4", "fixed") == ("sap-fixed", {"particle_update": "none", "resampling": "none"})
    assert protocol.variant_spec("HalfCheetah-v4", "grad+res") == (
        "sap-grad-res",
        {"particle_update": "naive", "resampling": "random"},
    )
    # A variant equal to sap.yml's entry is the plain sap run, made once (Pendulum-v1's entry has N = 16).
    assert protocol.variant_spec("Pendulum-v1", "n16") == ("sap", {})
    assert protocol.variant_spec("HalfCheetah-v4", "sap") == ("sap", {})
    # HalfCheetah-v4's tuned entry has N = 8, so N = 128 is a run of its own.
    assert protocol.variant_spec("HalfCheetah-v4", "n128") == ("sap-n128", {"n_particles": 128})
    # A task without an entry takes the default entry's (N = 8).
    assert protocol.variant_spec("Reacher-v4", "n16") == ("sap-n16", {"n_particles": 16})
    assert protocol.variant_spec("Reacher-v4", "sap") == ("sap", {})
    specs = run.build_grid(
        run.parser().parse_args(
            ["--algos", "sap", "--envs", "HalfCheetah-v4", "--seeds", "0", "--variants", "sap", "n128", "n16"]
        )
    )
    assert [spec.folder for spec in specs] == ["sap", "sap-n128", "sap-n16"]


def test_a_top_level_policy_setting_folds_into_an_entry_that_names_a_module():
    from torch import nn

    from benchmarks.training import fold_policy_settings

    hyperparams = {"n_particles": 16, "policy_kwargs": "dict(net_arch=[8], activation_fn=nn.Tanh)"}
    fold_policy_settings(hyperparams)
    assert hyperparams == {"policy_kwargs": {"net_arch": [8], "activation_fn": nn.Tanh, "n_particles": 16}}
    plain = {"n_particles": 16, "policy_kwargs": "dict(net_arch=[8])"}
    fold_policy_settings(plain)
    assert plain == {"policy_kwargs": "dict(net_arch=[8], n_particles=16)"}


def test_params_table_counts_the_models():
    counts = tables.parameter_counts()
    models = {name: model for name, (_, model) in tables.table_models().items()}
    sap = models["SAP"]
    assert counts["SAP"]["pi"] == sap.particles.means.numel() + sap.particles.stds.numel() == 128 * 6 * 2
    assert counts["SAP"]["Q"] == sum(p.numel() for p in sap.critic.parameters()) == 220_501
    for name in ("DDPG", "TD3", "SAC"):
        model = models[name]
        assert counts[name]["pi"] == sum(p.numel() for p in model.actor.parameters())
        assert counts[name]["Q"] == sum(p.numel() for p in model.critic.parameters())
        assert counts[name]["V"] == 0
    assert counts["TD3"]["Q"] == 2 * counts["DDPG"]["Q"]
    assert counts["SAC"]["total"] == tables.PAPER_PARAMETERS["SAC"][3] - tables.PAPER_PARAMETERS["SAC"][2]  # less its V


def test_each_round_of_timings_starts_one_model_later():
    names = ["SAC", "SAP", "TD3"]
    orders = [measure.in_turn(names, round_index) for round_index in range(4)]
    assert orders[:3] == [["SAC", "SAP", "TD3"], ["SAP", "TD3", "SAC"], ["TD3", "SAC", "SAP"]]
    assert orders[3] == orders[0]
    # Over as many rounds as models, each model runs once in each place of a round.
    assert all(sorted(order[place] for order in orders[:3]) == sorted(names) for place in range(3))


@pytest.mark.slow
def test_speed_times_the_rows_it_is_given_beside_sac(tmp_path):
    import torch as th

    tiny = ["--rounds", "2", "--seconds", "0.01", "--learning-starts", "100", "--threads", "2"]
    threads = th.get_num_threads()
    measure.main(["speed", "--only", "SAP defaults, float32", "--name", "speed-test", *tiny, "--out", str(tmp_path)])
    assert th.get_num_threads() == threads
    text = "\n".join(tables.measured(str(tmp_path / "speed-test.json")))
    rows = [line.split(" | ")[0].lstrip("| ") for line in text.splitlines() if line.startswith("| ") and "---" not in line]
    assert rows[1:] == ["SAC", "SAP defaults, float32"]
    assert "| 1.00x | 1.00x |" in next(line for line in text.splitlines() if line.startswith("| SAC |"))
    # The record says which thread count it was timed with.
    assert "2 intra-op threads" in text


def test_measure_refuses_a_thread_count_below_one(tmp_path, capsys):
    # Tiny settings, so that a measurement that failed to refuse ends at once.
    tiny = ["--rounds", "1", "--seconds", "0.01", "--learning-starts", "100", "--only", "SAP defaults, float32"]
    with pytest.raises(SystemExit):
        measure.main(["speed", "--threads", "0", *tiny, "--out", str(tmp_path)])
    assert "--threads must be at least 1, got 0" in capsys.readouterr().err


def test_the_budget_rule_caps_sap_s_exploration_warm_up_too(tmp_path):
    import argparse

    import rl_zoo3.import_envs  # noqa: F401

    from benchmarks.training import RunSpec, experiment_manager_class
    from sb3_sap.zoo import register

    register()
    spec = RunSpec("sap", "Pendulum-v1", 0, budget=1000, eval_freq=100, eval_episodes=1)
    overrides = {"n_timesteps": 10_000, "learning_starts": 100, "warmup_steps": 5000}
    manager = experiment_manager_class()(
        argparse.Namespace(**spec.settings()), "sap", "Pendulum-v1", str(tmp_path), hyperparams=overrides, budget=1000
    )
    hyperparams, _ = manager.read_hyperparameters()
    # learning_starts already lies below a tenth of the budget; the warm-up is capped to it.
    assert hyperparams["learning_starts"] == 100 and hyperparams["warmup_steps"] == 100
    assert manager.budget_rule["warmup_steps"] == [5000, 100] and "learning_starts" not in manager.budget_rule


def test_suite_table_normalises_by_sac_and_the_random_policy(tiny_grid, tmp_path):
    folder, _ = tiny_grid
    returns = final_returns(folder)
    sac, sap, random = (np.mean([returns[(algo, seed)] for seed in (0, 1)]) for algo in ("sac", "sap", "random"))
    lines = tables.suite(str(study_of(folder)), {ENV: 200, "Hopper-v4": 50_000}, reps=100)
    (row,) = [line for line in lines if line.startswith(f"| {ENV} |")]
    assert f"| {sac:.1f} | {random:.1f} | {(sap - random) / (sac - random):.2f} |" in row
    # With two runs on one task, the IQM is their mean.
    iqm = f"IQM of the normalised scores: {(sap - random) / (sac - random):.2f} ["
    assert any(line.startswith(iqm) and "(2 runs x 1 tasks" in line for line in lines)
    assert lines[-1] == "Missing: Hopper-v4 (SAC, SAP, random)."
    # A study without SAP runs has nothing to compare.
    runs = {name: record for name, record in study.read_runs(study_of(folder)).items() if record["algo"] != "sap"}
    study.write_tables(tmp_path / "no-sap", runs, study.read_evaluations(study_of(folder)))
    assert tables.suite(str(tmp_path / "no-sap"), {ENV: 200})[-1] == f"Missing: {ENV} (SAP)."
    # A study of SAP runs alone is normalised by another study's SAC and random runs, and its own SAC runs are not used.
    evaluations = study.read_evaluations(study_of(folder))
    sap_runs = {name: record for name, record in study.read_runs(study_of(folder)).items() if record["algo"] == "sap"}
    study.write_tables(tmp_path / "sap-only", sap_runs, evaluations)
    assert tables.suite(str(tmp_path / "sap-only"), {ENV: 200})[-1] == f"Missing: {ENV} (SAC, random)."
    lines = tables.suite(str(tmp_path / "sap-only"), {ENV: 200}, reps=100, baseline=str(tmp_path / "no-sap"))
    (row,) = [line for line in lines if line.startswith(f"| {ENV} |")]
    assert f"| {sac:.1f} | {random:.1f} | {(sap - random) / (sac - random):.2f} |" in row


def test_each_suite_table_of_the_specs_finds_its_runs():
    # A study and its baseline are named relative to benchmarks/results, nested ones ("suite/target-critic") too.
    for table in specs.TABLES:
        if table.kind == "suite":
            lines = tables.suite(**{**table.options, "reps": 100})
            assert any(line.startswith("| ") and not line.startswith("| task") for line in lines), table.section


def test_a_run_shorter_than_its_evaluation_interval_ends_with_an_evaluation():
    from benchmarks.training import execute

    spec = RunSpec("sap", ENV, seed=0, budget=150, eval_freq=5000, eval_episodes=1)
    result = execute(spec, "pytest")  # in this process: conftest puts its thread count back
    assert result["status"] == "finished", result.get("error")
    evaluations = np.load(io.BytesIO(result["files"]["evaluations.npz"])) if "evaluations.npz" in result["files"] else None
    assert evaluations is not None, (
        f"a run of 150 steps evaluated every 5,000 kept no evaluations.npz: {sorted(result['files'])}"
    )
    assert list(evaluations["timesteps"]) == [150]
    assert result["record"]["final_return"] == pytest.approx(evaluations["results"][-1].mean())


def test_a_run_without_an_evaluation_is_not_finished(tmp_path):
    # eval_freq 0: rl-zoo3 makes no evaluation callback, so the run has no final return.
    spec = RunSpec("sap", ENV, seed=0, budget=100, eval_freq=0, eval_episodes=1)
    summary = run.run_grid([spec], tmp_path, workers=1, command="pytest")
    assert not summary.finished, "a run without an evaluation was counted as finished"
    assert "evaluation" in summary.crashed[f"sap {ENV} seed 0"]
    assert not list(tmp_path.glob("sap/*/record.json"))
    # benchmarks.run refuses such a run before it starts.
    with pytest.raises(SystemExit):
        run.parser().parse_args(["--eval-freq", "0"])


def test_the_profile_labels_come_from_the_runs(monkeypatch, tmp_path):
    import argparse

    # On Pendulum-v1: its entry (alpha fixed, no refinement, c = 10) and, as "the paper's", a small variant of it that
    # learns alpha, refines and has its own particle interval, on a CPU where "auto" is float32.
    small = {"batch_size": 16, "particle_update_interval": 7, "ent_coef": "auto"}
    small |= {"policy_kwargs": {"net_arch": [16], "n_particles": 8, "refine_steps": 2}}
    monkeypatch.setattr(measure, "PAPER_HYPERPARAMS", small)
    monkeypatch.setattr(measure, "CHEETAH", "Pendulum-v1")
    monkeypatch.setattr(measure, "resolve_precision", lambda precision, device: ("float32", "no AMX"))
    measure.profile(argparse.Namespace(out=tmp_path), tmp_path)
    text = "\n".join(tables.measured(str(tmp_path / "profile.json")))
    table = [[cell.strip() for cell in line.strip("|").split("|")] for line in text.splitlines() if line.startswith("| ")]
    header, rows = table[0], {row[0]: row[1:] for row in table[2:]}
    assert header[1].startswith("defaults: ") and header[2].startswith("paper's N=8: "), text
    assert rows["c (particle_update_interval)"] == ["10", "7"], text
    assert all(float(ms) >= 0 for ms in rows["its matrix products alone (B x N rows through each head)"]), text
    # A phase that a configuration does not have is a dash, not a time.
    for phase in ("alpha step (ent_coef='auto'), its evaluation included", "acting without refinement"):
        assert rows[phase][0] == "-" and float(rows[phase][1]) > 0, text


@pytest.mark.slow
def test_the_committed_results_are_what_their_records_give():
    assert report.differences() == [], "run python -m benchmarks all, and commit what it rewrites"


def test_every_table_spec_names_a_kind_and_its_options():
    # The report calls benchmarks.tables.<kind>(**options): a misspelt kind or option fails here, not at the report.
    for spec in specs.TABLES:
        if spec.kind != "benchmark":
            inspect.signature(getattr(tables, spec.kind)).bind(**spec.options)


# --- checkpoints: a run stopped at any moment resumes as if it had never stopped ------------------------------------


class Stopped(Exception):
    """Stands for a kill right after a checkpoint was written."""


def evaluations(result: dict) -> tuple[np.ndarray, np.ndarray]:
    data = np.load(io.BytesIO(result["files"]["evaluations.npz"]))
    return data["timesteps"], data["results"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "env_id, budget, freq",
    # Pendulum's episodes are 200 steps and HalfCheetah's 1,000: each checkpoint falls inside an episode.
    [("Pendulum-v1", 1500, 500), ("HalfCheetah-v4", 1500, 700)],
)
def test_a_stopped_run_resumes_with_the_evaluations_of_a_run_never_stopped(env_id, budget, freq, tmp_path, monkeypatch):
    from benchmarks import checkpoint, training

    spec = RunSpec("sap", env_id, seed=3, budget=budget, eval_freq=freq, eval_episodes=2)
    unbroken = training.execute(spec, "pytest")
    assert unbroken["status"] == "finished", unbroken.get("error")

    options = checkpoint.CheckpointOptions(tmp_path / "checkpoints", freq, tmp_path / "running", tmp_path / "study")
    write = checkpoint.write_checkpoint

    def write_then_stop(*args, **kwargs):
        write(*args, **kwargs)
        raise Stopped

    monkeypatch.setattr(checkpoint, "write_checkpoint", write_then_stop)
    stopped = training.execute(spec, "pytest", options)
    assert stopped["status"] == "crashed" and "Stopped" in stopped["error"]
    assert checkpoint.latest(options.directory).name == f"step-{freq:09d}"
    monkeypatch.setattr(checkpoint, "write_checkpoint", write)
    resumed = training.execute(spec, "pytest", options)
    assert resumed["status"] == "finished", resumed.get("error")
    assert resumed["record"]["resumes"] == 1

    for expected, actual in zip(evaluations(unbroken), evaluations(resumed), strict=True):
        np.testing.assert_array_equal(actual, expected)
    # The run's files go on where the checkpoint left them: the same episodes, the same rows of SB3's log.
    monitor = next(name for name in unbroken["files"] if name.endswith("monitor.csv"))
    episodes = [line.split(",")[:2] for line in unbroken["files"][monitor].decode().splitlines()[1:]]
    assert [line.split(",")[:2] for line in resumed["files"][monitor].decode().splitlines()[1:]] == episodes
    assert len(resumed["files"]["progress.csv"].splitlines()) == len(unbroken["files"]["progress.csv"].splitlines())
    # The record so far, as the checkpoint after the resume wrote it.
    progress = json.loads((options.progress_folder / "record.json").read_text())
    assert progress["status"] == "running" and progress["timesteps"] == 2 * freq
    assert np.load(options.progress_folder / "evaluations.npz")["timesteps"].tolist() == [freq, 2 * freq]
    # And into its study, as a running run's row.
    ((name, row),) = study.read_runs(options.study).items()
    assert row["status"] == "running" and row["timesteps"] == 2 * freq and row["resumes"] == 1
    assert study.read_evaluations(options.study)[name][0].tolist() == [freq, 2 * freq]
    assert study.read_log(options.study, name) is not None


def test_a_checkpoint_cut_short_leaves_the_previous_one(tmp_path, monkeypatch):
    from benchmarks import checkpoint
    from sb3_sap import SAP

    model = SAP("MlpPolicy", ENV, learning_starts=20, batch_size=8, policy_kwargs=dict(net_arch=[8]), seed=0)
    model.learn(30)
    first = checkpoint.write_checkpoint(tmp_path, model, [], {"learn_seconds": 1.0})
    model.learn(10, reset_num_timesteps=False)

    def killed(*args, **kwargs):
        raise Stopped

    monkeypatch.setattr(checkpoint.pickle, "dump", killed)
    with pytest.raises(Stopped):
        checkpoint.write_checkpoint(tmp_path, model, [], {})
    assert (tmp_path / "step-000000040.tmp").is_dir(), "the cut checkpoint is left half-written"
    assert checkpoint.latest(tmp_path) == first
    monkeypatch.undo()
    restored, extra = checkpoint.restore(first, SAP("MlpPolicy", ENV, policy_kwargs=dict(net_arch=[8])), [])
    assert restored.num_timesteps == 30 and extra == {"learn_seconds": 1.0}
    assert restored.replay_buffer.size() == 30
    # The next complete checkpoint replaces the older one and the half-written one is written anew.
    second = checkpoint.write_checkpoint(tmp_path, model, [], {})
    assert checkpoint.checkpoints(tmp_path) == [second]


def test_a_grid_with_checkpoints_cleans_up_a_finished_run(tmp_path):
    args = run.parser().parse_args(["--algos", "sap", "--envs", ENV, "--seeds", "0", "--budget", "200", "--eval-freq", "100"])
    specs = run.build_grid(args)
    checkpointing = run.Checkpointing(100, tmp_path / "checkpoints")
    summary = run.run_grid(specs, tmp_path / "logs", workers=1, checkpointing=checkpointing, study=tmp_path / "study")
    assert len(summary.finished) == 1
    # The running row the checkpoint wrote is replaced by the finished run's.
    (row,) = study.read_runs(tmp_path / "study").values()
    assert row["status"] == "finished" and row["n_timesteps"] == 200
    record = json.loads(next((tmp_path / "logs").glob("sap/*/record.json")).read_text())
    assert record["status"] == "finished" and record["commit"]
    assert not (tmp_path / "logs" / run.RUNNING).exists() or not any((tmp_path / "logs" / run.RUNNING).iterdir())
    assert not (tmp_path / "checkpoints" / run.run_name(specs[0])).exists()


def test_checkpoints_of_another_run_are_refused(tmp_path):
    spec = RunSpec("sap", ENV, seed=0, budget=200, eval_freq=100, eval_episodes=2)
    checkpointing = run.Checkpointing(100, tmp_path)
    assert checkpointing.options(spec, tmp_path / "logs") is not None
    other = replace(spec, hyperparams={"n_particles": 4})
    with pytest.raises(ValueError, match="other settings"):
        checkpointing.options(other, tmp_path / "logs")


def test_checkpoints_are_refused_with_ray(tmp_path):
    with pytest.raises(ValueError, match="--ray-address"):
        run.run_grid([], tmp_path, ray_address="local", checkpointing=run.Checkpointing(100, tmp_path))


def test_the_predicted_soft_value_is_reward_and_bonus_over_one_minus_gamma():
    # One row without a training step yet (no alpha logged) is left out.
    progress = pd.DataFrame(
        {
            "time/total_timesteps": [1000, 2000, 3000],
            "rollout/ep_rew_mean": [500.0, 600.0, 700.0],
            "rollout/ep_len_mean": [1000.0, 1000.0, 500.0],
            "train/ent_coef": [float("nan"), 2.0, 0.5],
            "train/policy_entropy": [float("nan"), 1.0, 2.0],
        }
    )
    predicted = figures.predicted_soft_value(progress, gamma=0.99)
    assert predicted["steps"].tolist() == [2000, 3000]
    expected = [(600 / 1000 + 2.0 * 1.0) / 0.01, (700 / 500 + 0.5 * 2.0) / 0.01]
    assert predicted["value"].tolist() == pytest.approx(expected)


def test_the_long_run_table_normalises_sap_and_its_variants_against_sac_of_the_same_seed(tmp_path):
    def add(folder: str, algo: str, returns: list[float], status: str = "running", learning_starts: int = 0) -> None:
        steps = 10_000 * np.arange(1, len(returns) + 1) if algo != "random" else np.array([0])
        buffer = io.BytesIO()
        np.savez(buffer, timesteps=steps, results=np.array(returns)[:, None])
        record = {"folder": folder, "algo": algo, "env_id": ENV, "seed": 0, "status": status, "machine": "m"}
        record |= {"config": {"learning_starts": learning_starts}, "learn_seconds": 100.0, "eval_seconds": 20.0}
        study.add_run(tmp_path, {**record, "commit": "c" * 40, "eval_freq": 10_000, "eval_episodes": 1}, buffer.getvalue())

    add("random", "random", [-10.0], "finished")
    add("sac", "sac", [0.0, 10.0, 20.0, 30.0])
    add("sap", "sap", [0.0, 30.0, 50.0])
    add("sap-gamma-0.9995", "sap", [10.0, 20.0], learning_starts=20_000)
    rows = [line.split(" | ") for line in tables.long_runs(str(tmp_path), [ENV], last=2) if line.startswith(f"| {ENV}")]
    assert [row[1] for row in rows] == ["SAP", "SAP, gamma 0.9995", "SAC", "random policy"]
    # Each against SAC at the steps both reached: (40 - -10) / (15 - -10) and (15 - -10) / (5 - -10).
    assert rows[0][7] == "2.00 at 30,000"
    assert rows[1][7] == "1.67 at 20,000"
    # steps/s: the steps over the seconds of training, evaluations left out; none for a run still in its warm-up.
    assert rows[0][8] == "375" and rows[2][8] == "500" and rows[1][8] == "-"


def test_the_screens_table_sets_each_screen_beside_the_long_runs_at_its_last_step(tmp_path):
    def add(folder: Path, algo: str, returns: list[float], seed: int = 0, hyperparams: dict | None = None) -> None:
        buffer = io.BytesIO()
        np.savez(buffer, timesteps=10_000 * np.arange(1, len(returns) + 1), results=np.array(returns)[:, None])
        record = {"folder": algo, "algo": algo, "env_id": ENV, "seed": seed, "status": "running", "config": {}, "machine": "m"}
        record |= {"commit": "c" * 40, "eval_freq": 10_000, "eval_episodes": 1, "hyperparams": hyperparams or {}}
        study.add_run(folder, record, buffer.getvalue())

    add(tmp_path / "long", "sap", [1.0, 2.0, 3.0, 4.0])
    add(tmp_path / "long", "sac", [10.0, 20.0])
    add(tmp_path / "screens" / "lr", "sap", [5.0, 7.0, 9.0], hyperparams={"learning_rate": 0.0003})
    add(tmp_path / "screens" / "other-seed", "sap", [5.0], seed=30)
    lines = tables.screens(str(tmp_path / "screens"), str(tmp_path / "long"), steps=[10_000, 30_000], last=2)
    rows = [line.split(" | ") for line in lines if line.startswith("| `")]
    # The lr screen at 30k: its evaluations at 10k and 30k, its last two (8.0), the entry's last two up to 30k (2.5);
    # SAC stopped at 20k, so it has none at 30k. The other seed has no long runs.
    assert rows[0][3:] == ["learning_rate 0.0003", "running", "30,000", "5.0", "9.0", "8.0", "2.5", "- |"]
    # A screen that changes nothing is the entry itself, on its own seed.
    assert rows[1][2:4] == ["30", "(the entry)"] and rows[1][-2:] == ["-", "- |"]


@pytest.fixture(scope="module")
def kept_run(tmp_path_factory):
    """:return: the checkpoint folder of a finished 300-step SAP run of Pendulum-v1 that kept its models"""
    tmp_path = tmp_path_factory.mktemp("kept")
    args = run.parser().parse_args(["--algos", "sap", "--envs", ENV, "--seeds", "0", "--budget", "300", "--eval-freq", "100"])
    (spec,) = run.build_grid(args)
    checkpointing = run.Checkpointing(100, tmp_path / "checkpoints", keep_models=True)
    run.run_grid([spec], tmp_path / "logs", workers=1, checkpointing=checkpointing, study=tmp_path / "study")
    return tmp_path / "checkpoints" / run.run_name(spec)


def test_the_greedy_probe_plays_a_checkpoint_s_particles_and_the_argmax_of_its_q_on_the_same_episodes(tmp_path, kept_run):
    # The run keeps the model of each checkpoint (at 100 and 200 steps), and nothing else of them once it is done.
    folder = kept_run
    assert sorted(path.name for path in folder.iterdir()) == ["models", "spec.json"]
    assert sorted(path.name for path in (folder / "models").iterdir()) == ["step-000000100.zip", "step-000000200.zip"]
    common = ["--episodes", "1", "--out", str(tmp_path / "out"), "--name", "probe"]
    measure.main(["greedy", "--checkpoint", str(folder), "--grid", "3", *common])
    record = json.loads((tmp_path / "out" / "probe.json").read_text())
    assert "at 200 steps" in record["before"][2], "the newest checkpoint: at 200 steps of the 300"
    rows = {row[0]: row[1:] for row in record["rows"]}
    # Pendulum-v1 has one action dimension: a grid of three points. With the particles among the points, the argmax
    # is at least the best particle's Q.
    assert list(rows)[3] == "argmax of Q over a 3 grid"
    for name, (_, gain, on_bound) in rows.items():
        assert 0.0 <= float(on_bound) <= 1.0
        assert (gain == "-") == name.startswith("particles")
    assert float(rows["argmax of Q over the grid and the particles"][1]) >= 0.0
    # The last row acts by the Polyak average of the critic, which after the run's updates is another function.
    (first, as_trained), (last, by_target) = (record["rows"][i][:2] for i in (0, -1))
    assert first.endswith("(as trained)") and last.endswith("by the target critic") and by_target != as_trained
    with pytest.raises(SystemExit, match="--checkpoint"):
        measure.main(["greedy", "--checkpoint", str(tmp_path / "none"), *common])
    with pytest.raises(SystemExit, match="--step: no model of a checkpoint at step 50"):
        measure.main(["greedy", "--checkpoint", str(folder), "--step", "50", *common])
    measure.main(["greedy", "--checkpoint", str(folder), "--step", "100", "--grid", "3", *common])
    assert "at 100 steps" in json.loads((tmp_path / "out" / "probe.json").read_text())["before"][2]


def test_target_acting_plays_each_kept_checkpoint_by_the_critic_and_by_the_target_critic(tmp_path, kept_run, capsys):
    common = ["--checkpoint", str(kept_run), "--episodes", "2", "--out", str(tmp_path), "--name", "target"]
    measure.main(["target-acting", *common, "--stretch", "100"])
    record = json.loads((tmp_path / "target.json").read_text())
    assert "its 2 checkpoints from 100 to 200 steps" in record["before"][2]
    # One stretch per checkpoint, then the last ones and all of them, each row checked against the printed scores.
    printed = [line.split(": ")[1] for line in capsys.readouterr().out.splitlines() if line.startswith(("100:", "200:"))]
    scores = [[float(part.split()[-1]) for part in line.split(", ")] for line in printed]
    assert [row[0] for row in record["rows"]] == ["100-100", "200-200", "the last 2", "all"]
    # The printed scores and the cells are both rounded to 0.1.
    for row, expected in zip(record["rows"], [[scores[0]], [scores[1]], scores, scores], strict=True):
        critic, target = np.mean(expected, axis=0)
        assert row[1] == str(len(expected))
        assert [float(cell) for cell in row[2:5]] == pytest.approx([critic, target, target - critic], abs=0.11)
        assert float(row[5]) == pytest.approx(min(pair[0] for pair in expected), abs=0.11)
        assert row[7] == str(sum(pair[1] > pair[0] for pair in expected))
    # The target critic after the run's updates is another function: the two ways of acting differ somewhere, and
    # loading it into the critic leaves the model's own critic as it was.
    assert any(pair[0] != pair[1] for pair in scores)
    measure.main(["target-acting", *common, "--stretch", "1000"])
    assert json.loads((tmp_path / "target.json").read_text())["rows"][0][0] == "100-200"
    with pytest.raises(SystemExit, match="--stretch"):
        measure.main(["target-acting", *common, "--stretch", "0"])
    with pytest.raises(SystemExit, match="--checkpoint"):
        measure.main(["target-acting", "--checkpoint", str(tmp_path / "none"), "--out", str(tmp_path)])


def test_keep_models_needs_checkpoints(capsys):
    with pytest.raises(SystemExit) as stop:
        run.main(["--algos", "sap", "--envs", ENV, "--seeds", "0", "--budget", "200", "--keep-models"])
    assert stop.value.code == 2 and "--keep-models" in capsys.readouterr().err


def test_the_soft_target_products_are_the_heads_products_on_b_x_n_rows():
    model = SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[16, 8], n_particles=8, n_critics=2))
    products = measure.soft_target_products(model, 16)()
    # Two heads, each 16 -> 8 -> 1 after the split first layer, on 16 x 8 rows.
    assert [tuple(product.shape) for product in products] == [(128, 8), (128, 1)] * 2
