"""Is SAP held back by acting from N shared points? One trained model, evaluated with and without refinement.

SAP's deterministic action is ``argmax_i Q(s, mu_i)``: one of N fixed points of the action box, whatever the state.
If that resolution is what limits the return, acting with per-state refinement (``refine_steps``, gradient ascent
on Q from the chosen mean) on the *same* trained critic and particles scores higher. Training is the same for every
row, so the rows differ only in how the model acts.

Usage::

    python -m benchmarks.resolution --env HalfCheetah-v4 --budget 30000 --seed 0 \\
        -params learning_rate:3e-4 tau:0.005 particle_learning_rate:1e-3
"""

import argparse
import time
from pathlib import Path

import torch as th
from rl_zoo3.utils import StoreDict

from benchmarks.common import RESULTS, provenance, write_results
from benchmarks.training import LEARNING_STARTS_FRACTION
from sb3_sap.evaluation import evaluate, sap_hyperparams, train_and_evaluate

# (refine_steps, refine_step_size) of each row; (0, ...) is the paper's policy.
SETTINGS = ((0, 0.1), (5, 0.05), (5, 0.1), (10, 0.1), (20, 0.2))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="HalfCheetah-v4")
    parser.add_argument("--budget", type=int, default=30_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=10)
    # rl-zoo3's own key:value parser, as benchmarks.run uses it.
    parser.add_argument(
        "-params", "--hyperparams", nargs="+", action=StoreDict, default={}, help="key:value overrides of sap.yml's entry"
    )
    parser.add_argument("--out", type=Path, default=RESULTS / "resolution.md")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    overrides = args.hyperparams
    hyperparams, file_steps = sap_hyperparams(args.env, **overrides)
    if args.budget < file_steps:
        hyperparams["learning_starts"] = min(
            hyperparams.get("learning_starts", 10_000), args.budget // LEARNING_STARTS_FRACTION
        )
    start = time.perf_counter()
    result = train_and_evaluate(args.env, hyperparams, args.budget, seed=args.seed, n_eval_episodes=args.episodes)
    train_minutes = (time.perf_counter() - start) / 60
    model = result.model
    rows = ["| acting | refine_steps | refine_step_size | mean return | std |", "|---|---|---|---|---|"]
    for deterministic in (True, False):
        for steps, size in SETTINGS:
            model.policy.refine_steps, model.policy.refine_step_size = steps, size
            mean, std = evaluate(model, args.env, args.seed, args.episodes, deterministic=deterministic)
            acting = "deterministic" if deterministic else "stochastic"
            rows.append(f"| {acting} | {steps} | {size} | {mean:.0f} | {std:.0f} |")
            print(rows[-1], flush=True)
    changes = ", ".join(f"{key} {value}" for key, value in sorted(overrides.items())) or "none"
    extra = (
        f"One model: {args.env}, sap.yml's entry with {changes}; {args.budget} steps, learning_starts "
        f"{hyperparams.get('learning_starts')}, seed {args.seed}, trained without refinement in {train_minutes:.0f} min. "
        f"Each row: {args.episodes} evaluation episodes, on the same seeds."
    )
    name = f"{args.env}-{args.budget}-seed{args.seed}"
    write_results(
        args.out, [*provenance(extra), "", *rows], section=name, title="Acting from N shared points: does refinement pay?"
    )


if __name__ == "__main__":
    main()
