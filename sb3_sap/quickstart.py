"""Train SAP on one task with the package's hyperparameters and print its evaluation return.

Usage: ``python -m sb3_sap.quickstart [--env Pendulum-v1] [--timesteps N] [--seed 0]``
"""

import argparse

from sb3_sap.evaluation import sap_hyperparams, train_and_evaluate


def main(argv: list[str] | None = None) -> float:
    """
    :param argv: command-line arguments (default: ``sys.argv[1:]``)
    :return: the mean deterministic evaluation return
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1", help="Gymnasium environment id")
    parser.add_argument("--timesteps", type=float, default=None, help="training budget (default: sap.yml's n_timesteps)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-eval-episodes", type=int, default=10)
    args = parser.parse_args(argv)

    overrides = {} if args.timesteps is None else {"n_timesteps": args.timesteps}
    params, n_timesteps = sap_hyperparams(args.env, **overrides)
    # device "auto", as SB3's own default: the quick start uses a GPU where there is one.
    result = train_and_evaluate(
        args.env, params, n_timesteps, seed=args.seed, n_eval_episodes=args.n_eval_episodes, device="auto", progress_bar=True
    )
    print(
        f"SAP on {args.env}, {n_timesteps} steps, seed {args.seed}: mean deterministic return "
        f"{result.mean_return:.1f} +/- {result.std_return:.1f} over {args.n_eval_episodes} episodes"
    )
    return result.mean_return


if __name__ == "__main__":
    main()
