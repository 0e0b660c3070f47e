"""Train SAP on one task with the package's hyperparameters and print its evaluation return.

Usage: ``python -m sb3_sap.quickstart [--env Pendulum-v1] [--timesteps N] [--learning-starts M] [--seed 0]``
"""

import argparse
import inspect
from typing import Any, NamedTuple

from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_sap.hyperparams import load_hyperparams
from sb3_sap.sap.sap import SAP

# The evaluation env is seeded apart from the training env, so that evaluation episodes are not the training's.
EVAL_SEED_OFFSET = 1000


class Evaluation(NamedTuple):
    mean_return: float
    std_return: float


def sap_hyperparams(env_id: str, **overrides: Any) -> tuple[dict[str, Any], int]:
    """:return: the ``sap.yml`` entry of ``env_id`` with ``overrides`` (``n_timesteps`` included), as SAP's keyword
    arguments and ``n_timesteps``"""
    params = {**load_hyperparams(env_id), **overrides}
    return params, int(params.pop("n_timesteps"))


def train_and_evaluate(
    env_id: str,
    hyperparams: dict[str, Any],
    n_timesteps: int,
    seed: int = 0,
    n_eval_episodes: int = 10,
    device: str = "cpu",
    progress_bar: bool = False,
) -> Evaluation:
    """
    Train SAP on ``env_id`` with ``hyperparams`` (SAP's keyword arguments, ``policy`` included) and ``seed``, then
    evaluate its deterministic policy with SB3's ``evaluate_policy`` on an env seeded with ``seed + EVAL_SEED_OFFSET``.

    :return: the mean and standard deviation of the evaluation episodes' returns
    """
    model = SAP(env=make_vec_env(env_id, n_envs=1, seed=seed), seed=seed, device=device, **hyperparams)
    model.learn(n_timesteps, progress_bar=progress_bar)
    eval_env = make_vec_env(env_id, n_envs=1, seed=seed + EVAL_SEED_OFFSET)
    mean_return, std_return = evaluate_policy(model, eval_env, n_eval_episodes=n_eval_episodes, deterministic=True)
    assert isinstance(mean_return, float) and isinstance(std_return, float), "the mean and std over the episodes"
    return Evaluation(mean_return, std_return)


def main(argv: list[str] | None = None) -> float:
    """:return: the mean deterministic evaluation return, for the command-line arguments ``argv``"""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1", help="Gymnasium environment id")
    parser.add_argument("--timesteps", type=float, help="training budget (default: sap.yml's n_timesteps)")
    parser.add_argument("--learning-starts", type=int, help="steps before the first gradient step (default: the entry's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-eval-episodes", type=int, default=10)
    args = parser.parse_args(argv)

    given = {"n_timesteps": args.timesteps, "learning_starts": args.learning_starts}
    params, n_timesteps = sap_hyperparams(args.env, **{name: value for name, value in given.items() if value is not None})
    learning_starts = params.get("learning_starts", inspect.signature(SAP).parameters["learning_starts"].default)
    if n_timesteps <= learning_starts:
        parser.error(
            f"--timesteps {n_timesteps} is not above learning_starts {learning_starts}, so SAP would take no gradient "
            "step: pass a larger --timesteps, or --learning-starts (the benchmarks use a tenth of the budget)"
        )
    # On a GPU where there is one.
    mean_return, std_return = train_and_evaluate(
        args.env, params, n_timesteps, seed=args.seed, n_eval_episodes=args.n_eval_episodes, device="auto", progress_bar=True
    )
    print(
        f"SAP on {args.env}, {n_timesteps} steps, seed {args.seed}: mean deterministic return "
        f"{mean_return:.1f} +/- {std_return:.1f} over {args.n_eval_episodes} episodes"
    )
    return mean_return


if __name__ == "__main__":
    main()
