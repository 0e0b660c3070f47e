"""rl-zoo3 runs SAP unmodified: each command in a subprocess, on a tiny budget, in a temporary folder."""

import inspect
import math
import os
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
import yaml

from sb3_sap import PAPER_HYPERPARAMS, SAP
from sb3_sap.hyperparams import HYPERPARAMS_PATH, PAPER_HYPERPARAMS_PATH, load_hyperparams
from sb3_sap.sap.particles import auto_d_min
from sb3_sap.sap.policies import POLICY_SETTING_DEFAULTS
from sb3_sap.zoo import NET_ARCH, sample_sap_params

pytest.importorskip("rl_zoo3")

TINY = ["--env", "Pendulum-v1", "-n", "300", "--seed", "0", "-params", "learning_starts:100", "--eval-freq", "150"]


def run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    result = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"{' '.join(args)} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result


def saved_config(run_dir: Path) -> dict:
    # rl-zoo3 writes config.yml as a list of [key, value] pairs.
    return dict(yaml.load((run_dir / "Pendulum-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader))


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """One `python -m rl_zoo3.train --algo sap` run that the enjoy and plot tests read."""
    folder = tmp_path_factory.mktemp("zoo")
    run([sys.executable, "-m", "rl_zoo3.train", "--algo", "sap", *TINY, "-f", "logs"], cwd=folder)
    return folder


@pytest.mark.slow
def test_train_uses_the_package_hyperparameters(trained):
    run_dir = trained / "logs" / "sap" / "Pendulum-v1_1"
    model = SAP.load(run_dir / "Pendulum-v1.zip")
    # sap.yml's Pendulum-v1 entry, found without --conf-file.
    assert model.policy.n_particles == 16 and model.d_min == 0.05 and model.num_timesteps == 300
    assert "n_particles=16" in saved_config(run_dir)["policy_kwargs"]
    assert (run_dir / "evaluations.npz").exists()


@pytest.mark.slow
def test_train_with_the_paper_file(tmp_path):
    # `--conf-file hyperparams/sap_paper.yml`: its default entry on a task it does not name.
    paper_file = ["--conf-file", str(PAPER_HYPERPARAMS_PATH)]
    run([sys.executable, "-m", "rl_zoo3.train", "--algo", "sap", *TINY, "-f", "logs", *paper_file], cwd=tmp_path)
    model = SAP.load(tmp_path / "logs" / "sap" / "Pendulum-v1_1" / "Pendulum-v1.zip")
    assert model.policy.n_particles == PAPER_HYPERPARAMS["policy_kwargs"]["n_particles"]
    assert model.policy.net_arch == [400, 300, 300]


@pytest.mark.slow
def test_rl_zoo3_cli_and_conf_file(tmp_path):
    conf = tmp_path / "mine.yml"
    entry = {"policy": "MlpPolicy", "n_timesteps": 200, "policy_kwargs": "dict(n_particles=4)"}
    # rl-zoo3's linear schedules, for both of SAP's learning rates.
    entry |= {"learning_rate": "lin_1e-3", "particle_learning_rate": "lin_2e-3"}
    conf.write_text(yaml.safe_dump({"Pendulum-v1": entry}))
    # The console script of the environment that runs the tests, whether or not it is activated.
    rl_zoo3_script = str(Path(sys.executable).parent / "rl_zoo3")
    run([rl_zoo3_script, "train", "--algo", "sap", *TINY, "-f", "logs", "--conf-file", str(conf)], cwd=tmp_path)
    model = SAP.load(tmp_path / "logs" / "sap" / "Pendulum-v1_1" / "Pendulum-v1.zip")
    assert model.policy.n_particles == 4
    assert model.lr_schedule(0.5) == pytest.approx(0.5e-3) and model.particle_lr_schedule(0.5) == pytest.approx(1e-3)
    # The last update comes after the budget's last step: both rates have decayed to 0.
    assert model.critic.optimizer.param_groups[0]["lr"] == 0 and model.particles.optimizer.param_groups[0]["lr"] == 0


@pytest.mark.slow
def test_enjoy_runs_a_trained_agent(trained):
    enjoy = [sys.executable, "-m", "rl_zoo3.enjoy", "--algo", "sap", "--env", "Pendulum-v1"]
    result = run([*enjoy, "-f", "logs", "--no-render", "-n", "50"], cwd=trained)
    assert "Loading" in result.stdout


@pytest.mark.slow
def test_optimize_with_a_shared_sqlite_study(tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    args = [sys.executable, "-m", "rl_zoo3.train", "--algo", "sap", "--env", "Pendulum-v1", "-n", "200", "-optimize"]
    args += ["--n-trials", "2", "--n-evaluations", "1", "--eval-episodes", "1", "--sampler", "random", "--pruner", "none"]
    args += ["--storage", storage, "--study-name", "sap-test", "--no-optim-plots", "-f", "logs"]
    run(args, cwd=tmp_path)
    # A second process (another machine, with an RDB URL) joins the same study.
    run(args, cwd=tmp_path)
    study = optuna.load_study(study_name="sap-test", storage=storage)
    finished = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(finished) == 4
    assert {"ent_coef", "n_particles_pow", "d_min", "sigma_max", "particle_update_interval", "net_arch"} <= set(
        finished[0].params
    )


@pytest.mark.slow
def test_plot_train_and_all_plots(trained):
    figure = trained / "train.png"
    plot = (
        "import sys, matplotlib.pyplot as plt; path = sys.argv[1];"
        "plt.show = lambda *a, **k: plt.savefig(path); sys.argv = ['plot_train', *sys.argv[2:]];"
        "from rl_zoo3.plots.plot_train import plot_train; plot_train()"
    )
    run([sys.executable, "-c", plot, str(figure), "--algo", "sap", "--env", "Pendulum-v1", "-f", "logs", "-w", "1"], trained)
    assert figure.stat().st_size > 0
    all_plots = [sys.executable, "-m", "rl_zoo3.plots.all_plots", "--algos", "sap", "--env", "Pendulum-v1"]
    run([*all_plots, "-f", "logs", "--no-display", "-o", "all_plots", "-min", "0"], cwd=trained)
    assert (trained / "all_plots.pkl").exists()


def test_startup_hook_imports_nothing_heavy():
    code = "import sys; print(sorted(m for m in ('torch', 'rl_zoo3', 'sb3_sap', 'sb3_sap_zoo_hook') if m in sys.modules))"
    result = run([sys.executable, "-c", code], cwd=Path("/"))
    assert result.stdout.strip() == "['sb3_sap_zoo_hook']"


@pytest.mark.parametrize("configuration", ["defaults", "paper"])
def test_sampler_ranges_hold_the_defaults(configuration):
    # A search space that excludes the defaults or the paper's and the authors' values cannot find them again.
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask()
    sample_sap_params(trial, n_actions=6, n_envs=1, additional_args={})
    defaults = {name: parameter.default for name, parameter in inspect.signature(SAP.__init__).parameters.items()}
    # The policy's settings of the method, at the top level as the sampler names them.
    defaults.update(POLICY_SETTING_DEFAULTS)
    if configuration == "paper":
        defaults.update(PAPER_HYPERPARAMS)
        defaults.update({name: value for name, value in PAPER_HYPERPARAMS["policy_kwargs"].items() if name in defaults})
    if configuration == "defaults":
        # The sampler tunes a fixed alpha: "auto" is a rule, not a value, so the fixed 0.073 that the study behind the
        # defaults found stands for it.
        assert defaults["ent_coef"] == "auto"
        defaults["ent_coef"] = 0.073
        if defaults["d_min"] == "auto":
            # A rule too: its value for the defaults on the sampler's 6-D task.
            defaults["d_min"] = auto_d_min(defaults["n_particles"], 6) * defaults["particle_init_range"]
    # Each sampled name and the default it should cover, in the sampler's own terms.
    expected = {
        "d_min": defaults["d_min"],
        "ent_coef": defaults["ent_coef"],
        "sigma_max": defaults["sigma_max"],
        "learning_rate": defaults["learning_rate"],
        "particle_learning_rate": defaults["particle_learning_rate"],
        "tau": defaults["tau"],
        "one_minus_gamma": 1 - defaults["gamma"],
        "n_particles_pow": math.log2(defaults["n_particles"]),
        "particle_update_interval": defaults["particle_update_interval"],
        "n_critics": defaults["n_critics"],
        "refine_steps": defaults["refine_steps"],
        "particle_init_range": defaults["particle_init_range"],
    }
    if configuration == "defaults":
        # Batches are powers of two, so the authors' 100 is not among them.
        expected["batch_size_pow"] = math.log2(defaults["batch_size"])
    for name, value in expected.items():
        distribution = trial.distributions[name]
        if isinstance(distribution, optuna.distributions.CategoricalDistribution):
            assert value in distribution.choices, (name, value, distribution)
        else:
            assert distribution.low <= value <= distribution.high, (name, value, distribution)
    net_arch = PAPER_HYPERPARAMS["policy_kwargs"]["net_arch"] if configuration == "paper" else [256, 256]
    assert net_arch in NET_ARCH.values()
    assert SAP("MlpPolicy", "Pendulum-v1", buffer_size=1).policy.net_arch == [256, 256]
    # The values that sap.yml and sap_paper.yml ship for each task too.
    distribution = trial.distributions["d_min"]
    for path in (HYPERPARAMS_PATH, PAPER_HYPERPARAMS_PATH):
        for entry in yaml.safe_load(path.read_text()).values():
            if "d_min" in entry and entry["d_min"] != "auto":
                assert distribution.low <= entry["d_min"] <= distribution.high, (path.name, entry["d_min"])


def assert_built_with(model: SAP, entry: dict) -> None:
    """Each value of a sap.yml entry is what the model was built with."""
    for name, value in entry.items():
        if name in ("n_timesteps", "policy"):
            continue
        if name == "policy_kwargs":
            assert model.policy.net_arch == value["net_arch"], name
        else:
            assert getattr(model, name) == value, (name, getattr(model, name), value)


def test_default_entry_is_what_sap_builds_without_options():
    # `SAP("MlpPolicy", env)` and `--algo sap` on a task without an entry are the same configuration.
    entry = load_hyperparams("default")
    # The entry names every setting in which the defaults differ from the paper's, so it reads on its own. The
    # warm-up is as long in both: the defaults' (warmup_steps None) ends with their learning_starts.
    assert set(PAPER_HYPERPARAMS) - {"warmup_steps"} <= set(entry), set(PAPER_HYPERPARAMS) - set(entry)
    assert "warmup_steps" not in entry and entry["learning_starts"] == PAPER_HYPERPARAMS["warmup_steps"]
    assert_built_with(SAP("MlpPolicy", "Pendulum-v1", buffer_size=1), entry)


def test_the_paper_file_is_paper_hyperparams():
    # PAPER_HYPERPARAMS is read from sap_paper.yml's default entry: one home, no copy to hold equal.
    entry = load_hyperparams("default", PAPER_HYPERPARAMS_PATH)
    assert set(entry) - {"n_timesteps", "policy"} == set(PAPER_HYPERPARAMS)
    assert_built_with(SAP("MlpPolicy", "Pendulum-v1", buffer_size=1, **PAPER_HYPERPARAMS), entry)
    for env_id in ("HalfCheetah-v4", "Ant-v4"):
        assert load_hyperparams(env_id, PAPER_HYPERPARAMS_PATH) == entry
    # Each task's entry builds a model (the authors' Hopper and Swimmer settings use DPP and a 400-300 Q).
    for env_id in ("Hopper-v4", "Swimmer-v4"):
        params = load_hyperparams(env_id, PAPER_HYPERPARAMS_PATH)
        kwargs = {name: value for name, value in params.items() if name not in ("n_timesteps", "policy")}
        assert_built_with(SAP("MlpPolicy", "Pendulum-v1", buffer_size=1, **kwargs), params)


def test_the_paper_file_holds_the_authors_values():
    # Written out from sap-reference.md (the authors' code and scripts), not read from the file under test.
    authors = dict(batch_size=100, learning_rate=1e-4, particle_learning_rate=1e-2, tau=0.001, gamma=0.99)
    authors |= dict(learning_starts=100, warmup_steps=10_000, particle_update_interval=100, n_timesteps=1_000_000)
    policy = dict(sigma_max=0.1, n_critics=1, refine_steps=0, particle_init_range=1.0)
    # Their min_d is compared with the squared distance: d_min is its square root.
    tasks = {
        "HalfCheetah-v4": (128, [400, 300, 300], math.sqrt(0.3), "random", (0.5, 0.1, 0.01)),
        "Ant-v4": (128, [400, 300, 300], math.sqrt(0.3), "random", (0.5, 0.1, 0.01)),
        "Hopper-v4": (64, [400, 300], math.sqrt(0.1), "dpp", (0.5, 0.2, 0.1)),
        "Swimmer-v4": (32, [400, 300], math.sqrt(0.1), "dpp", (0.5, 0.2, 0.1)),
    }
    for env_id, (n_particles, net_arch, d_min, resampling, alpha_grid) in tasks.items():
        entry = load_hyperparams(env_id, PAPER_HYPERPARAMS_PATH)
        assert {name: entry[name] for name in authors} == pytest.approx(authors), env_id
        assert entry["policy_kwargs"] == {**policy, "n_particles": n_particles, "net_arch": net_arch}, env_id
        assert entry["d_min"] == pytest.approx(d_min, abs=5e-4) and entry["resampling"] == resampling, env_id
        assert entry["ent_coef"] in alpha_grid, env_id


def test_sap_yml_holds_no_paper_entry():
    # The paper's N = 128 configuration lives in sap_paper.yml, so `--algo sap` never runs it unasked.
    for env_id in yaml.safe_load(HYPERPARAMS_PATH.read_text()):
        n_particles = load_hyperparams(env_id)["policy_kwargs"]["n_particles"]
        assert n_particles < PAPER_HYPERPARAMS["policy_kwargs"]["n_particles"], env_id
