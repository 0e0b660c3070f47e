"""Re-measure the timings of ``benchmarks/results`` into measurement records; ``python -m benchmarks all`` renders them.

Usage: ``python -m benchmarks.measure {fast-paths,speed,profile,acting,export,greedy,target-acting} [options]``.
Measure on an otherwise idle machine: a second busy core changes a rate by up to 4x.

- ``fast-paths``: what each fast path of ``sb3_sap.sap.fast`` buys: the defaults with it, and with its reference.
- ``speed``: steps/s of SAC, TD3, DDPG and SAP (its defaults, the paper's configuration and the speed options),
  and predict() latency, on HalfCheetah-v4.
- ``profile``: where one step goes, phase by phase, at the defaults and with the paper's configuration.
- ``acting``: one observation's predict() latency by N, in numpy and through torch's batched path.
- ``export``: size and one-observation latency of SAP's exported policy next to SAC's exported actor.
- ``greedy``: not a timing: a trained run's return from its particles against the argmax of its Q over a grid of
  the action box (``--checkpoint``, a run's checkpoint folder; ``--step``, one of its checkpoints), into
  ``long-run-screens``.
- ``target-acting``: not a timing either: a run's return at each of its kept checkpoints acting by the critic and by
  the target critic, into ``long-run-screens``.

Each writes its record as ``<study>/<section>.json`` (the study ``speed``, ``package`` for ``export``,
``long-run-screens`` for ``greedy`` and ``target-acting``).

Every model is built as :mod:`benchmarks.run` builds its runs (rl-zoo3's ExperimentManager with each file's
entry), lives in one process with one torch thread (``--threads`` sets another count), and is first run past
``learning_starts`` (lowered: it only delays the timed part). Then the models take turns, so that a slow phase of
the machine falls on all of them; a figure is the median over rounds. Training studies are not measured here:
they are runs of :mod:`benchmarks.run`.
"""

import argparse
import contextlib
import json
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from torch import nn

from benchmarks.common import RESULTS, command_line, machine_description, write_measurement
from benchmarks.protocol import CHEETAH
from benchmarks.training import RunSpec, zoo_manager
from sb3_sap import PAPER_HYPERPARAMS, SAP
from sb3_sap.sap import policies
from sb3_sap.sap.fast import resolve_precision
from sb3_sap.sap.sap import ENTROPY_STATES, spread_states

# The study each measure writes into, under benchmarks/results.
STUDIES = {"export": "package", "greedy": "long-run-screens", "target-acting": "long-run-screens"}
ROOT = Path(__file__).resolve().parents[1]
OFF_POLICY_SLICE = 50  # steps of one timed slice off-policy; on-policy, one rollout and its update


def provenance(setting: str) -> list[str]:
    """:return: the lines before a measured table: the command, the machine and the setting"""
    return [f"Command: `{command_line()}`  ", f"Machine: {machine_description()}  ", setting, ""]


def build(algo: str, hyperparams: dict[str, Any], learning_starts: int, folder: Path) -> BaseAlgorithm:
    """:return: the model :mod:`benchmarks.run` would train on HalfCheetah-v4 with these overrides, seed 0"""
    from rl_zoo3.utils import ALGOS

    hyperparams = dict(hyperparams)
    if issubclass(ALGOS[algo], OffPolicyAlgorithm):
        hyperparams["learning_starts"] = learning_starts
        hyperparams.pop("warmup_steps", None)  # SAP's warm-up ends with it, so that the timed part acts by the policy
    spec = RunSpec(algo, CHEETAH, 0, budget=None, eval_freq=0, eval_episodes=1, hyperparams=hyperparams)
    model, _ = zoo_manager(spec, folder).setup_experiment()
    return model


def slice_steps(model: BaseAlgorithm) -> int:
    """:return: the steps of one timed slice: whole rollouts for an on-policy model, so that its update is timed"""
    return OFF_POLICY_SLICE if isinstance(model, OffPolicyAlgorithm) else model.n_steps * model.n_envs  # type: ignore[attr-defined]


def in_turn(names: list[str], round_index: int) -> list[str]:
    """:return: the order of a round of timings: each round starts one name later than the one before, so that none
    always runs first (where a model runs in a round moves its rate by several percent on these VMs)"""
    shift = round_index % len(names)
    return names[shift:] + names[:shift]


def timed(args: argparse.Namespace, folder: Path, kinds: dict[str, tuple[str, dict[str, Any]]]) -> tuple[dict, dict, str]:
    """
    Build each kind of model, run it past its warm-up and one slice (torch.compile compiles there), then time the
    models in turn: in each round, every model trains for at least ``--seconds``, in whole slices, the first one of
    the round one place later than in the round before.

    :param kinds: the models' algorithms and overrides of the file, by name
    :return: the models, each one's steps/s per round, and the setting in words
    """
    models = {
        name: build(algo, params, args.learning_starts, folder / str(i))
        for i, (name, (algo, params)) in enumerate(kinds.items())
    }
    for name, model in models.items():
        model.learn((args.learning_starts if isinstance(model, OffPolicyAlgorithm) else 0) + slice_steps(model))
        print(f"warmed up {name}", flush=True)
    rates: dict[str, list[float]] = {name: [] for name in models}
    for round_index in range(args.rounds):
        for name in in_turn(list(models), round_index):
            model = models[name]
            steps, start = 0, time.perf_counter()
            while (elapsed := time.perf_counter() - start) < args.seconds or not steps:
                model.learn(slice_steps(model), reset_num_timesteps=False)
                steps += slice_steps(model)
            rates[name].append(steps / elapsed)
        print(f"round {round_index + 1}: " + ", ".join(f"{n} {r[-1]:.1f}" for n, r in rates.items()), flush=True)
    setting = (
        f"{CHEETAH}, seed 0, one process, models in turn (each round starting one model later): {args.rounds} rounds of "
        f"at least {args.seconds:g} s of "
        f"training per model, after a warm-up of {args.learning_starts} steps (off-policy) and one slice. "
        "Figures are medians over rounds."
    )
    return models, rates, setting


def rate_cells(rates: list[float], reference: float | None) -> list[str]:
    """:return: median, min and max steps/s and the median's ratio to ``reference``"""
    median = statistics.median(rates)
    ratio = f"{median / reference:.2f}x" if reference else "-"
    return [f"{median:.1f}", f"{min(rates):.1f}", f"{max(rates):.1f}", ratio]


@contextlib.contextmanager
def numpy_particles(limit: int) -> Iterator[None]:
    """Within it, one state acts in numpy up to ``limit`` particles (``policies.MAX_NUMPY_PARTICLES``; 0: in torch)."""
    saved, policies.MAX_NUMPY_PARTICLES = policies.MAX_NUMPY_PARTICLES, limit
    try:
        yield
    finally:
        policies.MAX_NUMPY_PARTICLES = saved


def median_ms(call: Callable[[], Any], calls: int, warm: int = 5) -> float:
    """:return: the median wall time of ``call`` in milliseconds, after ``warm`` calls"""
    for _ in range(warm):
        call()
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def speed_variants() -> dict[str, tuple[str, dict[str, Any]]]:
    """:return: the models of the speed table: the peers, SAP's entry and the paper's configuration with each option"""
    auto, _ = resolve_precision("auto", th.device("cpu"))
    paper = dict(PAPER_HYPERPARAMS)
    n = paper["policy_kwargs"]["n_particles"]
    return {
        "SAC": ("sac", {}),
        "TD3": ("td3", {}),
        "DDPG": ("ddpg", {}),
        f"SAP defaults (N=8, refine_steps 5, auto: {auto})": ("sap", {}),
        "SAP defaults, float32": ("sap", {"target_precision": "float32"}),
        "SAP defaults, alpha fixed at 0.073": ("sap", {"ent_coef": 0.073}),
        f"SAP defaults, refine_steps 0 (auto: {auto})": ("sap", {"refine_steps": 0}),
        "SAP defaults, refine_steps 0, float32": ("sap", {"refine_steps": 0, "target_precision": "float32"}),
        f"SAP paper N={n} (auto: {auto})": ("sap", paper),
        f"SAP paper N={n} float32": ("sap", {**paper, "target_precision": "float32"}),
        "SAP paper N=64 (auto)": ("sap", {**paper, "n_particles": 64}),
        "SAP paper N=16 (auto)": ("sap", {**paper, "n_particles": 16}),
    }


def speed(args: argparse.Namespace, folder: Path) -> None:
    """The speed table; with ``--only``, the rows whose names start with one of its prefixes, and SAC's."""
    variants = {
        name: kind
        for name, kind in speed_variants().items()
        if name == "SAC" or not args.only or any(name.startswith(prefix) for prefix in args.only)
    }
    models, rates, setting = timed(args, folder, variants)
    rows = []
    for name, model in models.items():
        obs = model.observation_space.sample()
        batch = np.stack([model.observation_space.sample() for _ in range(256)])
        latency = [
            median_ms(lambda m=model, o=obs: m.predict(o, deterministic=True), 300),
            median_ms(lambda m=model, b=batch: m.predict(b, deterministic=True), 50),
        ]
        # Each round's ratio to the SAC of the same round: a VM whose speed changes between rounds moves it less.
        paired = statistics.median(rate / sac for rate, sac in zip(rates[name], rates["SAC"], strict=True))
        rows.append(
            [
                name,
                *rate_cells(rates[name], statistics.median(rates["SAC"])),
                f"{paired:.2f}x",
                f"{latency[0]:.3f}",
                f"{latency[1]:.2f}",
            ]
        )
    columns = ["model", "steps/s (median)", "min", "max", "/ SAC", "/ SAC, per round", "predict 1 obs (ms)"]
    columns.append("predict 256 obs (ms)")
    setting += " '/ SAC' divides the medians; '/ SAC, per round' is the median of each round's ratio to that round's SAC."
    write_measurement(args.out / f"{args.name}.json", provenance(setting), columns, rows, [])


def column_label(model: SAP) -> str:
    """:return: the precision a model runs, and whether it is what "auto" picks here"""
    precision = "bf16" if model.target_precision_ == "bfloat16" else str(model.target_precision_)
    auto, _ = resolve_precision("auto", model.device)
    default = ", auto's choice here" if model.target_precision_ == auto else ""
    return f"{precision}{default}"


def soft_target_products(model: SAP, batch_size: int) -> Callable[[], Any]:
    """
    :return: a call of the soft target's matrix products alone: ``B x N`` rows through every Linear of each target
        critic's head, in the soft target's precision (its last layer in float32), the arithmetic that it cannot do
        without; the first layer, split into a state part and an action part, costs far less
    """
    rows = batch_size * model.policy.n_particles
    hidden = th.bfloat16 if model.target_precision_ == "bfloat16" else th.float32
    operands = []
    for head in model.critic_target.head_linears():
        for k, linear in enumerate(head):
            dtype = th.float32 if k == len(head) - 1 else hidden
            operands.append((th.randn(rows, linear.in_features, dtype=dtype), linear.weight.detach().to(dtype).T))
    return lambda: [x @ w for x, w in operands]


def profile(args: argparse.Namespace, folder: Path) -> None:
    """Where one step goes, at the defaults and with the paper's configuration: each phase, timed on its own."""
    paper_n = PAPER_HYPERPARAMS["policy_kwargs"]["n_particles"]
    configurations = {"defaults": {}, f"paper's N={paper_n}": dict(PAPER_HYPERPARAMS)}
    columns, headers = [], []
    for i, (name, hyperparams) in enumerate(configurations.items()):
        model = build("sap", hyperparams, 200, folder / str(i))
        assert isinstance(model, SAP)
        model.learn(400)
        headers.append(f"{name}: {column_label(model)}")
        data, obs = model.replay_buffer.sample(model.batch_size), model.observation_space.sample()

        def critic_step(model: SAP = model, data: Any = data) -> None:
            target, _ = model.soft_target(data.rewards, data.dones, data.next_observations, model.gamma)
            loss = sum(((q - target) ** 2).mean() for q in model.critic(data.observations, data.actions))
            model.critic.optimizer.zero_grad()
            assert isinstance(loss, th.Tensor)
            loss.backward()
            model.critic.optimizer.step()

        def alpha_step(model: SAP, observations: Any) -> None:
            model._ent_coef_step(model.policy_entropy(spread_states(observations, ENTROPY_STATES)), [])

        def act_unrefined(model: SAP = model, obs: Any = obs) -> None:
            refine_steps, model.policy.refine_steps = model.policy.refine_steps, 0
            try:
                model.predict(obs)
            finally:
                model.policy.refine_steps = refine_steps

        def act_batched(model: SAP = model, obs: Any = obs) -> None:
            # One state on the path that batches of states take, in torch.
            with numpy_particles(0):
                model.predict(obs)

        start = time.perf_counter()
        model.learn(300, reset_num_timesteps=False)
        column = {"whole env step (learn(300) / 300)": (time.perf_counter() - start) / 300 * 1e3}
        phases: dict[str, Callable[[], Any] | None] = {
            "soft target (B x N Q_target)": lambda m=model, d=data: m.soft_target(
                d.rewards, d.dones, d.next_observations, m.gamma
            ),
            "its matrix products alone (B x N rows through each head)": (
                soft_target_products(model, model.batch_size) if model.critic_target.relu_heads else None
            ),
            "critic update, target included": critic_step,
            "alpha step (ent_coef='auto'), its evaluation included": (
                (lambda m=model, d=data: alpha_step(m, d.observations)) if model.ent_coef_optimizer else None
            ),
            "acting: predict(1 obs)": lambda m=model, o=obs: m.predict(o),
            "acting on the torch path of batches": act_batched if model.policy.refine_steps else None,
            "acting without refinement": act_unrefined if model.policy.refine_steps else None,
            "particle step (every c steps)": lambda m=model, d=data: m._update_particles(d.observations),
        }
        column |= {name: median_ms(phase, 50) if phase else None for name, phase in phases.items()}
        columns.append({name: "-" if ms is None else f"{ms:.2f}" for name, ms in column.items()})
        columns[-1]["c (particle_update_interval)"] = str(model.particle_update_interval)
    setting = (
        "Median over 50 calls of each phase, after warm-up. Per environment step, the particle step costs 1/c of its "
        "time;\nacting includes the refinement (``refine_steps``) where the configuration refines."
    )
    rows = [[name, *(column[name] for column in columns)] for name in columns[0]]
    write_measurement(args.out / "profile.json", provenance(setting), ["phase (ms)", *headers], rows, [])


def acting(args: argparse.Namespace, folder: Path) -> None:
    """One observation's predict() at the defaults for several N: in numpy (one forward pass per particle) and through
    torch's batched path, which ``policies.MAX_NUMPY_PARTICLES`` chooses between."""
    rows = []
    for n_particles in (4, 8, 16, 24, 32):
        model = build("sap", {"n_particles": n_particles}, 200, folder / str(n_particles))
        model.learn(400)
        obs = model.observation_space.sample()
        cells = []
        for limit in (n_particles, 0):
            with numpy_particles(limit):
                for deterministic in (False, True):
                    cells.append(median_ms(lambda m=model, o=obs, d=deterministic: m.predict(o, deterministic=d), 400))
        rows.append([str(n_particles), *(f"{ms:.3f}" for ms in cells), "numpy" if cells[0] < cells[2] else "torch"])
    setting = (
        f"HalfCheetah-v4, SAP's defaults but N, after 400 steps; median over 400 calls of predict(1 obs). The policy acts "
        f"in numpy up to MAX_NUMPY_PARTICLES = {policies.MAX_NUMPY_PARTICLES} particles."
    )
    columns = ["N", "numpy: stochastic (ms)", "numpy: deterministic (ms)", "torch: stochastic (ms)"]
    columns += ["torch: deterministic (ms)", "faster (stochastic)"]
    write_measurement(args.out / "acting.json", provenance(setting), columns, rows, [])


class SACDeterministicActor(nn.Module):
    """SAC's actor, deterministic, mapped to the env's bounds: what SB3's export guide describes."""

    def __init__(self, model: BaseAlgorithm) -> None:
        super().__init__()
        self.actor = model.policy.actor
        self.register_buffer("low", th.as_tensor(model.action_space.low))
        self.register_buffer("high", th.as_tensor(model.action_space.high))

    def forward(self, observation: th.Tensor) -> th.Tensor:
        # The deterministic action is tanh of the Gaussian's mean; building the distribution would not export.
        mean_actions, _, _ = self.actor.get_action_dist_params(observation)
        return self.low + 0.5 * (th.tanh(mean_actions) + 1.0) * (self.high - self.low)


def export(args: argparse.Namespace, folder: Path) -> None:
    """SAP's exported policies (its defaults and the paper's configuration) next to SAC's exported actor, weights as
    initialised."""
    import onnxruntime as ort

    from sb3_sap.export import export_onnx, export_torchscript

    saps = {"defaults": build("sap", {}, 0, folder / "sap"), "paper": build("sap", PAPER_HYPERPARAMS, 0, folder / "paper")}
    sac = build("sac", {}, 0, folder / "sac")
    actor_arch = sac.policy.net_arch["pi"] if isinstance(sac.policy.net_arch, dict) else sac.policy.net_arch
    obs = sac.observation_space.sample()[None].astype(np.float32)
    actor = SACDeterministicActor(sac).eval()
    th.onnx.export(
        actor, (th.as_tensor(obs),), str(folder / "sac.onnx"), input_names=["observation"], dynamo=True, external_data=False
    )
    th.jit.trace(actor, (th.as_tensor(obs),)).save(str(folder / "sac.pt"))
    graphs = {}
    for label, sap in saps.items():
        assert isinstance(sap, SAP)
        critic = "-".join(map(str, sap.policy.net_arch))
        graphs[f"SAP {label} (N = {sap.policy.n_particles}, Q {critic}, refine_steps {sap.policy.refine_steps})"] = (
            export_onnx(sap, folder / f"{label}.onnx"),
            export_torchscript(sap, folder / f"{label}.pt"),
            sum(p.numel() for p in sap.critic.parameters()) + 2 * sap.particles.means.numel(),
        )
    graphs[f"SAC actor ({'-'.join(map(str, actor_arch))})"] = (
        folder / "sac.onnx",
        folder / "sac.pt",
        sum(p.numel() for p in sac.policy.actor.parameters()),
    )
    rows = []
    for name, (onnx_path, script_path, n_params) in graphs.items():
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        session = ort.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])
        scripted, input_name = th.jit.load(str(script_path)), session.get_inputs()[0].name
        with th.no_grad():
            script_us = median_ms(lambda f=scripted: f(th.as_tensor(obs)), 2000, warm=100) * 1e3
        onnx_us = median_ms(lambda s=session, i=input_name: s.run(None, {i: obs}), 2000, warm=100) * 1e3
        sizes = [path.stat().st_size / 1024 for path in (onnx_path, script_path)]
        rows.append([name, f"{n_params:,}", f"{sizes[0]:.0f}", f"{onnx_us:.0f}", f"{sizes[1]:.0f}", f"{script_us:.0f}"])
    columns = [
        "policy",
        "parameters in the graph",
        "ONNX (KiB)",
        "ONNX latency (us)",
        "TorchScript (KiB)",
        "TorchScript latency (us)",
    ]
    after = [
        "",
        "SAP's graph holds its whole critic (the deterministic policy is argmax_i Q(s, mu_i), then refine_steps of gradient",
        "ascent on Q), so it is larger than SAC's actor; the parameter count of SAP includes the particle means and stds.",
    ]
    setting = "One observation, 1 thread; median of 2,000 calls after 100 warm-up calls."
    write_measurement(args.out / "export.json", provenance(setting), columns, rows, after)


def fast_path_variants() -> dict[str, Callable[[], contextlib.AbstractContextManager]]:
    """:return: each fast path of ``sb3_sap.sap.fast`` turned off (its reference in its place), by name"""
    from sb3_sap.sap import fast

    @contextlib.contextmanager
    def patched(*changes: tuple[Any, str, Any]) -> Iterator[None]:
        saved = [(owner, name, getattr(owner, name)) for owner, name, _ in changes]
        for owner, name, value in changes:
            setattr(owner, name, value)
        try:
            yield
        finally:
            for owner, name, value in saved:
                setattr(owner, name, value)

    return {
        "all fast paths (the defaults)": contextlib.nullcontext,
        "acting in numpy -> torch": lambda: patched((fast.CriticArrays, "applies", lambda self, rows: False)),
    }


def fast_paths(args: argparse.Namespace, folder: Path) -> None:
    """Each fast path's gain: the defaults' steps/s and one-state predict latency with it, and with its reference."""
    model = build("sap", {"target_precision": "float32"}, args.learning_starts, folder)
    model.learn(args.learning_starts + OFF_POLICY_SLICE)
    variants = fast_path_variants()
    rates: dict[str, list[float]] = {name: [] for name in variants}
    latency: dict[str, list[float]] = {name: [] for name in variants}
    obs = model.observation_space.sample()
    for round_index in range(args.rounds):
        for name in in_turn(list(variants), round_index):
            with variants[name]():
                steps, start = 0, time.perf_counter()
                while (elapsed := time.perf_counter() - start) < args.seconds or not steps:
                    model.learn(OFF_POLICY_SLICE, reset_num_timesteps=False)
                    steps += OFF_POLICY_SLICE
                rates[name].append(steps / elapsed)
                latency[name].append(median_ms(lambda: model.predict(obs, deterministic=True), 300))
        print(f"round {round_index + 1}: " + ", ".join(f"{n} {r[-1]:.1f}" for n, r in rates.items()), flush=True)
    base = next(iter(variants))
    rows = []
    for name in variants:
        # Each round's ratio to the same round's defaults: the VM's speed changes between rounds.
        speed = statistics.median(rate / ref for rate, ref in zip(rates[name], rates[base], strict=True))
        slower = statistics.median(ms / ref for ms, ref in zip(latency[name], latency[base], strict=True))
        rows.append(
            [
                name,
                f"{statistics.median(rates[name]):.1f}",
                f"{speed:.2f}x",
                f"{statistics.median(latency[name]):.3f}",
                f"{slower:.2f}x",
            ]
        )
    setting = (
        f"{CHEETAH}, SAP's defaults with target_precision='float32' (the bfloat16 path needs AMX to pay), one model, "
        f"{args.rounds} rounds: in each, every variant (each round starting one later) trains for at least "
        f"{args.seconds:g} s and times 300 deterministic predict() calls on one observation. Ratios are medians of each "
        "round's ratio to the same round's defaults."
    )
    columns = ["variant", "steps/s (median)", "steps/s / defaults", "predict 1 obs (ms)", "latency / defaults"]
    after = ["A fast path stays where turning it off costs at least 10% of steps/s or of one-state latency."]
    write_measurement(args.out / "fast-paths.json", provenance(setting), columns, rows, after)


def greedy(args: argparse.Namespace, folder: Path) -> None:
    """
    Whether acting holds a trained SAP back: over the same deterministic episodes, the return of its particles (with
    the refinement it trained with, without it, and with a longer climb) against the argmax of its critic's Q over a
    grid of the whole action box, with and without the particles among the grid's points; and its particles chosen
    and refined by the target critic (the Polyak average of the critic) in place of the critic.
    """
    import gymnasium as gym

    from benchmarks.checkpoint import SPEC, kept_models

    found = kept_models(args.checkpoint) if args.checkpoint else {}
    if not found:
        raise SystemExit(f"--checkpoint: no complete checkpoint of a run in {args.checkpoint}")
    if args.step is not None and args.step not in found:
        raise SystemExit(f"--step: no model of a checkpoint at step {args.step} in {args.checkpoint} (it has {sorted(found)})")
    spec = json.loads((args.checkpoint / SPEC).read_text())["spec"]
    model = SAP.load(found[max(found) if args.step is None else args.step], device="cpu")
    policy, env = model.policy, gym.make(spec["env_id"])
    if not isinstance(policy.observation_space, gym.spaces.Box):
        raise SystemExit(f"--checkpoint: the grid's argmax of Q takes Box observations, not {policy.observation_space}")
    axis = th.linspace(-1.0, 1.0, args.grid)
    grid = th.cartesian_prod(*[axis] * policy.action_space.shape[0]).reshape(-1, policy.action_space.shape[0])
    if len(grid) > 20_000:
        raise SystemExit(
            f"--grid: {args.grid} points per axis make {len(grid):,} actions in {policy.action_space.shape[0]} dims"
        )
    means = policy.particles.means.detach()

    def argmax_q(actions: th.Tensor) -> Callable[[np.ndarray], tuple[np.ndarray, float]]:
        def act(obs: np.ndarray) -> tuple[np.ndarray, float]:
            with th.no_grad():
                features = policy.critic.extract_features(th.as_tensor(obs[None]), policy.critic.features_extractor)
                q = policy.critic.q_particles(features, actions).mean(dim=0)[0]
                gain = q.max() - policy.critic.q_particles(features, means).mean(dim=0)[0].max()
            return actions[int(q.argmax())].numpy(), float(gain)

        return act

    def particles(obs: np.ndarray) -> tuple[np.ndarray, float]:
        return policy.scale_action(model.predict(obs, deterministic=True)[0]), float("nan")

    # Each row: how it acts, the refine_steps the policy acts with (the grid's rows do not use them), and the weights
    # its critic acts with. Loading weights copies them into the critic's own tensors, which acting in numpy views.
    trained = policy.refine_steps
    online = {name: value.clone() for name, value in policy.critic.state_dict().items()}
    target = policy.critic_target.state_dict()
    variants = {
        f"particles, refined {trained} steps (as trained)": (particles, trained, online),
        "particles, not refined": (particles, 0, online),
        "particles, refined 50 steps": (particles, 50, online),
        f"argmax of Q over a {' x '.join([str(args.grid)] * means.shape[1])} grid": (argmax_q(grid), trained, online),
        "argmax of Q over the grid and the particles": (argmax_q(th.cat([grid, means])), trained, online),
        f"particles, refined {trained} steps, by the target critic": (particles, trained, target),
    }
    rows = []
    for name, (act, refine_steps, weights) in variants.items():
        policy.refine_steps = refine_steps
        policy.critic.load_state_dict(weights)
        gains: list[float] = []
        on_bound: list[float] = []

        def scaled(obs: np.ndarray, act: Callable = act, gains: list = gains, on_bound: list = on_bound) -> np.ndarray:
            action, gain = act(obs.astype(np.float32))
            gains.append(gain)
            on_bound.append(float(np.abs(action).max() >= 1.0 - 1e-6))
            return policy.unscale_action(action)

        returns = play(env, scaled, args.episodes, args.seed)
        gain_cell = "-" if np.isnan(gains).all() else f"{np.mean(gains):.3f}"
        rows.append([name, f"{np.mean(returns):.1f} ± {np.std(returns):.1f}", gain_cell, f"{np.mean(on_bound):.2f}"])
    policy.refine_steps = trained
    policy.critic.load_state_dict(online)
    setting = (
        f"{spec['env_id']}, the run `{args.checkpoint.parent.name}/{args.checkpoint.name}` "
        f"(-params {spec['hyperparams'] or 'none'}) "
        f"at {model.num_timesteps:,} steps, its checkpoint; {args.episodes} deterministic episodes, seeds {args.seed} to "
        f"{args.seed + args.episodes - 1}, the same for every row."
    )
    columns = ["acting", "return (mean ± std)", "Q above the best particle", "actions on a bound"]
    after = [
        "",
        "Q above the best particle: the chosen action's Q (mean of the critics) less the best particle mean's, per step. "
        "Actions on a bound: the share of steps whose action has a coordinate on a bound of the box.",
    ]
    write_measurement(args.out / f"{args.name}.json", provenance(setting), columns, rows, after)


def play(env: Any, act: Callable[[np.ndarray], np.ndarray], episodes: int, seed: int) -> list[float]:
    """
    :param env: a Gymnasium environment
    :param act: the action for an observation, in the environment's action space
    :param episodes: how many episodes
    :param seed: the first episode's reset seed; each next episode's is one more
    :return: each episode's return
    """
    returns = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return returns


def target_acting(args: argparse.Namespace, folder: Path) -> None:
    """
    Deterministic acting by the critic (the policy's ``deterministic_critic="critic"``) against acting by the target
    critic (``"target"``, the critic's Polyak average), over every kept checkpoint of a run, on the same episodes: by
    stretches of ``--stretch`` steps, the mean over the checkpoints of each one's mean return, its lowest checkpoint,
    and at how many checkpoints the target critic scores higher.
    """
    import gymnasium as gym

    from benchmarks.checkpoint import SPEC, kept_models

    found = kept_models(args.checkpoint) if args.checkpoint else {}
    if not found:
        raise SystemExit(f"--checkpoint: no complete checkpoint of a run in {args.checkpoint}")
    if args.stretch < 1:
        raise SystemExit(f"--stretch must be at least 1 step, got {args.stretch}")
    spec = json.loads((args.checkpoint / SPEC).read_text())["spec"]
    env = gym.make(spec["env_id"])
    scores: dict[int, tuple[float, float]] = {}
    for step in sorted(found):
        model = SAP.load(found[step], device="cpu")

        def act(obs: np.ndarray, model: SAP = model) -> np.ndarray:
            return model.predict(obs, deterministic=True)[0]

        model.policy.deterministic_critic = "critic"
        by_critic = play(env, act, args.episodes, args.seed)
        model.policy.deterministic_critic = "target"
        by_target = play(env, act, args.episodes, args.seed)
        scores[step] = (float(np.mean(by_critic)), float(np.mean(by_target)))
        print(f"{step}: critic {scores[step][0]:.1f}, target critic {scores[step][1]:.1f}", flush=True)

    def row(label: str, steps: list[int]) -> list[str]:
        critic, target = (np.array([scores[step][i] for step in steps]) for i in (0, 1))
        cells = [f"{critic.mean():.1f}", f"{target.mean():.1f}", f"{target.mean() - critic.mean():+.1f}"]
        return [
            label,
            str(len(steps)),
            *cells,
            f"{critic.min():.1f}",
            f"{target.min():.1f}",
            str(int((target > critic).sum())),
        ]

    steps = sorted(scores)
    stretches: dict[int, list[int]] = {}
    for step in steps:
        stretches.setdefault((step - 1) // args.stretch, []).append(step)
    rows = [row(f"{min(group):,}-{max(group):,}", group) for group in stretches.values()]
    rows += [row(f"the last {min(5, len(steps))}", steps[-5:]), row("all", steps)]
    setting = (
        f"{spec['env_id']}, the run `{args.checkpoint.parent.name}/{args.checkpoint.name}` "
        f"(-params {spec['hyperparams'] or 'none'}), its {len(steps)} checkpoints from {steps[0]:,} to {steps[-1]:,} "
        f"steps; at each, {args.episodes} deterministic episodes, seeds {args.seed} to {args.seed + args.episodes - 1}, "
        "the same for both ways of acting."
    )
    columns = [
        "steps",
        "checkpoints",
        "critic",
        "target critic",
        "difference",
        "lowest, critic",
        "lowest, target critic",
        "target critic higher",
    ]
    after = [
        "",
        "critic, target critic: the mean over the stretch's checkpoints of each one's mean return, acting by "
        "`predict(deterministic=True)` with that critic (the particles' argmax, refined as trained). Lowest: the "
        "stretch's lowest checkpoint. Target critic higher: at how many of the stretch's checkpoints it scores higher.",
    ]
    write_measurement(args.out / f"{args.name}.json", provenance(setting), columns, rows, after)


MEASURES = {
    "fast-paths": fast_paths,
    "speed": speed,
    "profile": profile,
    "acting": acting,
    "export": export,
    "greedy": greedy,
    "target-acting": target_acting,
}


def parser() -> argparse.ArgumentParser:
    """:return: the command line of ``python -m benchmarks.measure``"""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("measure", choices=list(MEASURES))
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=3.0, help="least training time of a model in a round")
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument(
        "--only",
        nargs="+",
        help="speed: only the rows whose names start with one of these (SAC's is always timed)",
    )
    parser.add_argument(
        "--name", default="speed", help="speed, greedy, target-acting: the record's section, <study>/<name>.json"
    )
    parser.add_argument(
        "--checkpoint", type=Path, help="greedy, target-acting: a run's checkpoint folder (benchmarks.run --checkpoint-dir)"
    )
    parser.add_argument(
        "--step",
        type=int,
        help="greedy: the checkpoint's step, a kept model's too (benchmarks.run --keep-models); default: the newest",
    )
    parser.add_argument("--grid", type=int, default=11, help="greedy: grid points per action dimension")
    parser.add_argument(
        "--episodes", type=int, default=10, help="greedy, target-acting: evaluation episodes (at each checkpoint)"
    )
    parser.add_argument("--seed", type=int, default=0, help="greedy, target-acting: the first episode's seed")
    parser.add_argument("--stretch", type=int, default=100_000, help="target-acting: steps of each row of its table")
    parser.add_argument(
        "--out", type=Path, default=None, help="the folder of the measurement record (default: its study's folder)"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch's intra-op threads: 1, as each run of benchmarks.run has (two threads beside a busy core can run 50x "
        "slower); on an idle machine, its core count is what a user's single process gets",
    )
    return parser


def main(argv: list[str] | None = None) -> None:
    """:param argv: command-line arguments"""
    command = parser()
    args = command.parse_args(argv)
    args.out = args.out or RESULTS / STUDIES.get(args.measure, "speed")
    if args.threads < 1:
        command.error(f"--threads must be at least 1, got {args.threads}")
    threads = th.get_num_threads()
    th.set_num_threads(args.threads)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            MEASURES[args.measure](args, Path(tmp))
    finally:
        th.set_num_threads(threads)


if __name__ == "__main__":
    main()
