"""Size and one-observation latency of SAP's exported policy next to SB3 SAC's exported actor (HalfCheetah-v4).

Usage: ``python -m benchmarks.export [--out benchmarks/results/export.md]``
Both networks are exported at their HalfCheetah-v4 sizes (SAP: the paper's configuration, ``PAPER_HYPERPARAMS``: N = 128
and a 400-300-300 Q; SAC: SB3's default 256-256 actor); weights are as initialised, which changes neither size nor speed.
Latency is the median of 2,000 calls on one observation after 100 warm-up calls, onnxruntime with one thread and
TorchScript with one thread.
"""

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import onnxruntime as ort
import torch as th
from stable_baselines3 import SAC
from torch import nn

from benchmarks.common import RESULTS, marked, provenance, write_results
from sb3_sap import PAPER_HYPERPARAMS, SAP
from sb3_sap.export import export_onnx, export_torchscript

ENV_ID = "HalfCheetah-v4"


class SACDeterministicActor(nn.Module):
    """SAC's actor, deterministic, mapped to the env's bounds: what SB3's export guide describes."""

    def __init__(self, model: SAC) -> None:
        super().__init__()
        self.actor = model.policy.actor
        self.register_buffer("low", th.as_tensor(model.action_space.low))
        self.register_buffer("high", th.as_tensor(model.action_space.high))

    def forward(self, observation: th.Tensor) -> th.Tensor:
        # The deterministic action is tanh of the Gaussian's mean; building the distribution would not export.
        mean_actions, _, _ = self.actor.get_action_dist_params(observation)
        action = th.tanh(mean_actions)
        return self.low + 0.5 * (action + 1.0) * (self.high - self.low)


def latency_ms(call, obs) -> float:
    for _ in range(100):
        call(obs)
    times = []
    for _ in range(2000):
        start = time.perf_counter()
        call(obs)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def measure(name: str, onnx_path: Path, script_path: Path, obs: np.ndarray, n_params: int) -> str:
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])
    input_name = session.get_inputs()[0].name
    scripted = th.jit.load(str(script_path))
    th.set_num_threads(1)
    with th.no_grad():
        script_ms = latency_ms(lambda o: scripted(o), th.as_tensor(obs))
    onnx_ms = latency_ms(lambda o: session.run(None, {input_name: o}), obs)
    return (
        f"| {name} | {n_params:,} | {onnx_path.stat().st_size / 1024:.0f} | {onnx_ms * 1e3:.0f} | "
        f"{script_path.stat().st_size / 1024:.0f} | {script_ms * 1e3:.0f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=RESULTS / "export.md")
    args = parser.parse_args()
    # The paper's configuration, as the table's row says.
    sap = SAP("MlpPolicy", gym.make(ENV_ID), device="cpu", seed=0, **PAPER_HYPERPARAMS)
    sac = SAC("MlpPolicy", gym.make(ENV_ID), device="cpu", seed=0)
    obs = sap.observation_space.sample()[None].astype(np.float32)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        sap_params = sum(p.numel() for p in sap.critic.parameters()) + 2 * sap.particles.means.numel()
        rows.append(
            measure(
                "SAP (N = 128, Q 400-300-300)",
                export_onnx(sap, folder / "sap.onnx"),
                export_torchscript(sap, folder / "sap.pt"),
                obs,
                sap_params,
            )
        )
        actor = SACDeterministicActor(sac).eval()
        example = th.as_tensor(obs)
        th.onnx.export(
            actor,
            (example,),
            str(folder / "sac.onnx"),
            input_names=["observation"],
            dynamo=True,
            external_data=False,
            verbose=False,
        )
        th.jit.trace(actor, (example,)).save(str(folder / "sac.pt"))
        rows.append(
            measure(
                "SAC actor (256-256)",
                folder / "sac.onnx",
                folder / "sac.pt",
                obs,
                sum(p.numel() for p in sac.policy.actor.parameters()),
            )
        )
    lines = [
        "# Exported policies: file size and one-observation latency (HalfCheetah-v4)",
        "",
        *provenance("Export timed with 1 thread."),
        "",
        *marked(
            "export",
            [
                "| policy | parameters in the graph | ONNX (KiB) | ONNX latency (us) | TorchScript (KiB) "
                "| TorchScript latency (us) |",
                "|---|---|---|---|---|---|",
                *rows,
                "",
                "SAP's graph holds its whole critic (the deterministic policy is argmax_i Q(s, mu_i)), so it is larger than",
                "SAC's actor; the parameter count of SAP includes the particle means and stds it was trained with.",
            ],
        ),
    ]
    write_results(args.out, lines)


if __name__ == "__main__":
    main()
