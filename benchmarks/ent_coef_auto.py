"""ent_coef="auto" against the authors' fixed grid of alpha, and the choice of target_entropy's default.

Usage: ``python -m benchmarks.ent_coef_auto [--seeds 0 1 2] [--workers 2]``, and
``python -m benchmarks.ent_coef_auto --rule --tasks Pendulum-v1 InvertedDoublePendulum-v4 --out ...`` for part 3.

Every run uses sap.yml's Pendulum-v1 entry (N = 16, 10k steps; on InvertedPendulum-v4 too) and changes only
ent_coef / target_entropy. The return is the mean of 10 deterministic evaluation episodes (eval seed =
seed + 1000). Part 1 picks the default fraction of log N for target_entropy="auto"; part 2 compares
ent_coef="auto" at that default with each alpha of the authors' grid {0.5, 0.1, 0.01}. Part 3 (``--rule``)
compares what alpha tracks: the acting policy's entropy (online critic and particles, the package's rule)
against the soft target's softmax (target critic and target particles, the rule before).
"""

import argparse
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs

from benchmarks.common import RESULTS, marked, provenance, write_results
from sb3_sap.evaluation import sap_hyperparams, train_and_evaluate
from sb3_sap.sap.policies import softmax_entropy
from sb3_sap.sap.sap import SAP, TARGET_ENTROPY_FRACTION

FRACTIONS = (0.25, 0.5, 0.75)
GRID = (0.5, 0.1, 0.01)
TASKS = ("Pendulum-v1", "InvertedPendulum-v4")


class TargetSoftmaxRuleSAP(SAP):
    """The rule before: alpha tracks the entropy of the soft target's softmax (target critic, target particles)."""

    @th.no_grad()
    def policy_entropy(self, observations: PyTorchObs) -> th.Tensor:
        features = self.critic_target.extract_features(observations, self.critic_target.features_extractor)
        actions, _ = self.particles.sample(target=self.use_target_particles)
        q_values = self.target_evaluator(features, actions).amin(dim=0)
        return softmax_entropy(q_values, self.policy.ent_coef_tensor).mean()


def run(task: str, ent_coef: float | str, fraction: float | None, seed: int, rule: str = "acting") -> float:
    th.set_num_threads(1)
    params, n_timesteps = sap_hyperparams("Pendulum-v1", ent_coef=ent_coef)
    if fraction is not None:
        params["target_entropy"] = fraction * math.log(params["n_particles"])
    algo = SAP if rule == "acting" else TargetSoftmaxRuleSAP
    return train_and_evaluate(task, params, n_timesteps, seed=seed, n_eval_episodes=10, algo=algo).mean_return


def rule_comparison(args: argparse.Namespace) -> None:
    """Part 3: what ent_coef="auto" tracks, on each task of --tasks."""
    rules = {"acting policy (online, on s)": "acting", "soft target's softmax (target networks)": "target"}
    with ProcessPoolExecutor(args.workers) as pool:
        jobs = {
            (task, rule, seed): pool.submit(run, task, "auto", None, seed, rule)
            for task in args.tasks
            for rule in rules.values()
            for seed in args.seeds
        }
        results = {key: job.result() for key, job in jobs.items()}
    header = ["| alpha tracks the entropy of | return per seed | mean | std |", "|---|---|---|---|"]
    lines = [
        '# ent_coef="auto": which softmax\'s entropy alpha tracks',
        "",
        *provenance(
            f"1 thread per run; sap.yml's Pendulum-v1 entry (N = 16, 10k steps) with ent_coef='auto' on each task; "
            f"seeds {args.seeds}; mean of 10 deterministic evaluation episodes."
        ),
    ]
    for task in args.tasks:
        table = [*header, *[row(label, [results[(task, rule, s)] for s in args.seeds]) for label, rule in rules.items()]]
        lines += ["", f"## {task}", "", *marked(f"{args.out.stem}-{task}", table)]
    write_results(args.out, lines)


def row(label: str, returns: list[float]) -> str:
    return f"| {label} | {', '.join(f'{r:.0f}' for r in returns)} | {np.mean(returns):.0f} | {np.std(returns):.0f} |"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), help="tasks of part 2")
    parser.add_argument("--no-fraction-sweep", action="store_true", help="skip part 1")
    parser.add_argument("--rule", action="store_true", help="part 3 only: what alpha tracks")
    parser.add_argument("--out", type=Path, default=RESULTS / "ent_coef_auto.md")
    args = parser.parse_args()
    if args.rule:
        rule_comparison(args)
        return

    jobs = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for fraction in () if args.no_fraction_sweep else FRACTIONS:
            for seed in args.seeds:
                jobs[("fraction", fraction, seed)] = pool.submit(run, "Pendulum-v1", "auto", fraction, seed)
        for task in args.tasks:
            for seed in args.seeds:
                jobs[(task, "auto", seed)] = pool.submit(run, task, "auto", None, seed)
                for alpha in GRID:
                    jobs[(task, alpha, seed)] = pool.submit(run, task, alpha, None, seed)
        results = {key: job.result() for key, job in jobs.items()}

    header = ["| setting | return per seed | mean | std |", "|---|---|---|---|"]
    lines = [
        '# ent_coef="auto" against the authors\' grid of alpha',
        "",
        *provenance(
            f"1 thread per run; budget: sap.yml's Pendulum-v1 entry (N = 16, 10k steps) on each task; seeds {args.seeds}; "
            "mean of 10 deterministic evaluation episodes."
        ),
        "",
    ]
    if not args.no_fraction_sweep:
        lines += [
            '## 1. Default of target_entropy: a fraction of log N (Pendulum-v1, ent_coef="auto")',
            "",
            *marked(
                "ent-coef-fraction",
                [*header, *[row(f"{f} log N", [results[("fraction", f, s)] for s in args.seeds]) for f in FRACTIONS]],
            ),
            "",
            f"Chosen default: TARGET_ENTROPY_FRACTION = {TARGET_ENTROPY_FRACTION}.",
        ]
    for task in args.tasks:
        table = [*header, row(f"auto ({TARGET_ENTROPY_FRACTION} log N)", [results[(task, "auto", s)] for s in args.seeds])]
        table += [row(f"alpha = {alpha}", [results[(task, alpha, s)] for s in args.seeds]) for alpha in GRID]
        lines += ["", f"## 2. {task}: auto against fixed alpha", "", *marked(f"ent-coef-{task}", table)]
    write_results(args.out, lines)


if __name__ == "__main__":
    main()
