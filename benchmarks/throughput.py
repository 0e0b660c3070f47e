"""Training throughput of SAP against SB3's SAC, TD3 and DDPG on HalfCheetah-v4, predict() latency, and
what SAP's fast-path options do to the return.

Usage: ``python -m benchmarks.throughput speed [--rounds 5] [--steps 200]`` and
``python -m benchmarks.throughput returns [--seeds 0 1 2]`` and ``python -m benchmarks.throughput profile``.
Each part rewrites its own section of
``benchmarks/results/throughput.md``.

speed:

All models live in one process. Each is first run past ``learning_starts`` (so that every timed step
trains, and torch.compile has compiled), then the models take turns: in each round every model trains
``--steps`` more steps, timed. A model's figure is the median over rounds; the SAP/SAC ratio divides
medians. SAC, TD3 and DDPG use rl-zoo3's HalfCheetah-v4 settings (SAC's are its defaults); SAP its own
defaults (tuned, and also sap.yml's HalfCheetah-v4 entry: N = 8, batch 256, two 256-256 Q networks) and the
paper's configuration (``PAPER_HYPERPARAMS``: N = 128, batch 100, a 400-300-300 Q), each with the speed
options. All keep one gradient step per env step.
``learning_starts`` is lowered to ``--learning-starts`` for every model: it only delays the timed part.

returns: each fast-path option against the exact path, same seeds, on Pendulum-v1 (sap.yml, 10k steps)
and on HalfCheetah-v4 (the paper's configuration, ``--cheetah-steps`` steps after the authors' 10k warm-up).
The return is the mean of 10 (Pendulum) or 3 (HalfCheetah) deterministic evaluation episodes.
"""

import argparse
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm

from benchmarks.common import RESULTS, provenance, timed_rounds, write_results, zoo_hyperparams
from sb3_sap import PAPER_HYPERPARAMS, SAP
from sb3_sap.evaluation import sap_hyperparams, train_and_evaluate
from sb3_sap.sap.precision import resolve_precision

ENV_ID = "HalfCheetah-v4"
HEADINGS = {
    "speed": "## Steps per second and predict() latency",
    "returns": "## What each fast path does to the return",
    "profile": "## Where a SAP step goes (N = 128)",
}


def sap_variants() -> dict[str, dict[str, Any]]:
    """
    SAP's defaults (target_precision "auto"), which are also sap.yml's default and HalfCheetah-v4 entry, with
    the exact path forced and with alpha fixed; and the paper's configuration with each speed option forced on it.
    """
    defaults: dict[str, Any] = {"policy": "MlpPolicy"}
    paper: dict[str, Any] = {"policy": "MlpPolicy", **PAPER_HYPERPARAMS}
    resolved, _ = resolve_precision("auto", th.device("cpu"))
    return {
        f"SAP defaults (N=8, auto: {resolved})": defaults,
        "SAP defaults, float32": {**defaults, "target_precision": "float32"},
        # Learning alpha costs one more B x N evaluation per gradient step; a fixed alpha saves it.
        "SAP defaults, alpha fixed at 0.073": {**defaults, "ent_coef": 0.073},
        f"SAP paper N=128 (auto: {resolved})": paper,
        "SAP paper N=128 float32": {**paper, "target_precision": "float32"},
        "SAP paper N=128 float32 compile": {**paper, "target_precision": "float32", "compile_target": True},
        "SAP paper N=128 bf16 compile": {**paper, "target_precision": "bfloat16", "compile_target": True},
        "SAP paper N=128 K=32 (auto)": {**paper, "target_subset": 32},
        "SAP paper N=64 (auto)": {**paper, "n_particles": 64},
        "SAP paper N=16 (auto)": {**paper, "n_particles": 16},
    }


def build_models(learning_starts: int, seed: int) -> dict[str, BaseAlgorithm]:
    specs: dict[str, tuple[type[BaseAlgorithm], dict[str, Any]]] = {
        "SAC": (SAC, zoo_hyperparams("sac", ENV_ID)),
        "TD3": (TD3, zoo_hyperparams("td3", ENV_ID)),
        "DDPG": (DDPG, zoo_hyperparams("ddpg", ENV_ID)),
    }
    specs.update({name: (SAP, params) for name, params in sap_variants().items()})
    models = {}
    for name, (algo, params) in specs.items():
        params = {**params, "learning_starts": learning_starts}
        models[name] = algo(env=gym.make(ENV_ID), seed=seed, device="cpu", **params)
    return models


def time_training(model: BaseAlgorithm, steps: int) -> float:
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def time_predict(model: BaseAlgorithm, batch: int, calls: int) -> float:
    obs = np.stack([model.observation_space.sample() for _ in range(batch)]) if batch > 1 else model.observation_space.sample()
    for _ in range(5):
        model.predict(obs, deterministic=True)
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        model.predict(obs, deterministic=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


OPTIONS = {
    "exact (float32)": {"target_precision": "float32"},
    "bf16": {"target_precision": "bfloat16"},
    "bf16 + compile": {"target_precision": "bfloat16", "compile_target": True},
    "compile": {"target_precision": "float32", "compile_target": True},
    "subset K = N/4": {"target_precision": "float32", "target_subset": "quarter"},
}


def option_params(option: dict[str, Any], n_particles: int) -> dict[str, Any]:
    if option.get("target_subset") == "quarter":
        return {**option, "target_subset": n_particles // 4}
    return option


def seeded_return(env_id: str, option: dict[str, Any], seed: int, timesteps: int | None, episodes: int) -> float:
    th.set_num_threads(1)  # runs go side by side, one per core
    if env_id == ENV_ID:
        # The paper's configuration, with the authors' 10k warm-up.
        params: dict[str, Any] = {"policy": "MlpPolicy", **PAPER_HYPERPARAMS}
        n_timesteps = int(timesteps or 1_000_000)
    else:
        params, n_timesteps = sap_hyperparams(env_id, **({} if timesteps is None else {"n_timesteps": timesteps}))
    params.update(option_params(option, params["n_particles"]))
    return train_and_evaluate(env_id, params, n_timesteps, seed=seed, n_eval_episodes=episodes).mean_return


def speed(args: argparse.Namespace) -> list[str]:
    models = build_models(args.learning_starts, args.seed)
    for name, model in models.items():
        model.learn(args.learning_starts + 50)  # past learning_starts, and compiled
        print(f"warmed up {name}", flush=True)
    rates = timed_rounds(models, args.rounds, lambda model: time_training(model, args.steps))

    sac = statistics.median(rates["SAC"])
    lines = [
        *provenance(
            f"Budget: {args.rounds} rounds x {args.steps} timed steps per model, after {args.learning_starts + 50} warm-up "
            f"steps; seed {args.seed}; one process, models in turn. Figures are medians over rounds."
        ),
        "",
        "| model | steps/s (median) | min | max | / SAC | predict 1 obs (ms) | predict 256 obs (ms) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, model in models.items():
        median = statistics.median(rates[name])
        lines.append(
            f"| {name} | {median:.1f} | {min(rates[name]):.1f} | {max(rates[name]):.1f} | {median / sac:.2f}x | "
            f"{time_predict(model, 1, 300):.3f} | {time_predict(model, 256, 50):.2f} |"
        )
    return lines


def returns(args: argparse.Namespace) -> list[str]:
    _, pendulum_steps = sap_hyperparams("Pendulum-v1")
    warm_up = int(PAPER_HYPERPARAMS["learning_starts"])
    lines = [
        *provenance(
            f"{args.workers} runs side by side, 1 thread each. Pendulum-v1: sap.yml, {pendulum_steps:,} steps, "
            f"seeds {args.seeds}, mean of 10 deterministic episodes. "
            f"{ENV_ID}: the paper's configuration, {args.cheetah_steps} steps ({warm_up:,} of them warm-up), "
            f"seeds {args.cheetah_seeds}, mean of 3 deterministic episodes."
        ),
        "",
        "| option | Pendulum-v1 per seed | Pendulum-v1 mean | HalfCheetah-v4 per seed | HalfCheetah-v4 mean |",
        "|---|---|---|---|---|",
    ]
    with ProcessPoolExecutor(args.workers) as pool:
        jobs = {
            (name, "pendulum", seed): pool.submit(seeded_return, "Pendulum-v1", option, seed, None, 10)
            for name, option in OPTIONS.items()
            for seed in args.seeds
        }
        jobs.update(
            {
                (name, "cheetah", seed): pool.submit(seeded_return, ENV_ID, option, seed, args.cheetah_steps, 3)
                for name, option in OPTIONS.items()
                for seed in args.cheetah_seeds
            }
        )
        results = {key: job.result() for key, job in jobs.items()}
    for name in OPTIONS:
        pendulum = [results[(name, "pendulum", seed)] for seed in args.seeds]
        cheetah = [results[(name, "cheetah", seed)] for seed in args.cheetah_seeds]
        lines.append(
            f"| {name} | {', '.join(f'{r:.0f}' for r in pendulum)} | {np.mean(pendulum):.0f} | "
            f"{', '.join(f'{r:.0f}' for r in cheetah)} | {np.mean(cheetah):.0f} |"
        )
        print(lines[-1], flush=True)
    return lines


def column_label(model: SAP) -> str:
    """
    :param model: a SAP model whose soft target is set up
    :return: its precision and compilation as the run has them, and whether that precision is what "auto" picks on
        this machine
    """
    precision = "bf16" if model.target_precision_ == "bfloat16" else str(model.target_precision_)
    auto, _ = resolve_precision("auto", model.device)
    default = ", auto's choice here" if model.target_precision_ == auto else ""
    return f"{precision} ({'compiled' if model.compile_target else 'eager'}{default})"


def profile(args: argparse.Namespace) -> list[str]:
    """Where one SAP N=128 step goes: each phase of ``train()`` and of acting, timed on its own."""
    base: dict[str, Any] = {"policy": "MlpPolicy", **PAPER_HYPERPARAMS}
    columns = []
    headers = []
    options = (
        {"target_precision": "float32"},
        {"target_precision": "bfloat16"},
        {"target_precision": "bfloat16", "compile_target": True},
    )
    for option in options:
        model = SAP(env=gym.make(ENV_ID), seed=0, device="cpu", **{**base, **option, "learning_starts": 200})
        headers.append(column_label(model))
        model.learn(400)
        data = model.replay_buffer.sample(model.batch_size)
        obs = model.observation_space.sample()

        def critic_step(model: SAP = model, data: Any = data) -> None:
            target, _ = model.soft_target(data.rewards, data.dones, data.next_observations, model.gamma)
            loss = sum(((q - target) ** 2).mean() for q in model.critic(data.observations, data.actions))
            model.critic.optimizer.zero_grad()
            assert isinstance(loss, th.Tensor)
            loss.backward()
            model.critic.optimizer.step()

        phases = {
            "soft target (B x N Q_target)": lambda model=model, data=data: model.soft_target(
                data.rewards, data.dones, data.next_observations, model.gamma
            ),
            "critic update, target included": critic_step,
            "acting: predict(1 obs)": lambda model=model, obs=obs: model.predict(obs),
            "particle step": lambda model=model, data=data: model._update_particles(data.observations),
        }
        column = {}
        rates = [time_training(model, 100) for _ in range(3)]
        column["whole env step (learn(100) / 100)"] = 1e3 / statistics.median(rates)
        for name, phase in phases.items():
            for _ in range(5):
                phase()
            times = []
            for _ in range(50):
                start = time.perf_counter()
                phase()
                times.append(time.perf_counter() - start)
            column[name] = statistics.median(times) * 1e3
        columns.append(column)
    interval = model.particle_update_interval
    lines = [
        *provenance(
            f"Median over 50 calls of each phase, after warm-up; the particle step runs once every {interval} gradient "
            f"steps,\nso its share per environment step is 1/{interval} of its time."
        ),
        "",
        "| phase (ms) | " + " | ".join(headers) + " |",
        "|---|" + "---|" * len(headers),
    ]
    for name in columns[0]:
        lines.append(f"| {name} | " + " | ".join(f"{column[name]:.2f}" for column in columns) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("part", choices=["speed", "returns", "profile"])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--cheetah-seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--cheetah-steps", type=int, default=20_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS / "throughput.md")
    args = parser.parse_args()
    lines = {"speed": speed, "returns": returns, "profile": profile}[args.part](args)
    write_results(
        args.out, lines, section=args.part, title="Training throughput on HalfCheetah-v4", heading=HEADINGS[args.part]
    )


if __name__ == "__main__":
    main()
