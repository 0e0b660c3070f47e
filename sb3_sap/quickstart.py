"""Train SAP on one task with the package's hyperparameters and print its evaluation return.

Usage: ``python -m sb3_sap.quickstart [--env Pendulum-v1] [--timesteps N] [--seed 0]``
"""

import argparse

from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_sap import SAP
from sb3_sap.hyperparams import load_hyperparams


def main(argv: list[str] | None = None) -> float:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1", help="Gymnasium environment id")
    parser.add_argument("--timesteps", type=float, default=None, help="training budget (default: sap.yml's n_timesteps)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-eval-episodes", type=int, default=10)
    args = parser.parse_args(argv)

    params = load_hyperparams(args.env)
    n_timesteps = args.timesteps if args.timesteps is not None else params.pop("n_timesteps")
    params.pop("n_timesteps", None)
    env = make_vec_env(args.env, n_envs=1, seed=args.seed)
    model = SAP(env=env, seed=args.seed, verbose=0, **params)
    model.learn(n_timesteps, progress_bar=True)
    eval_env = make_vec_env(args.env, n_envs=1, seed=args.seed + 1000)
    mean_return, std_return = evaluate_policy(model, eval_env, n_eval_episodes=args.n_eval_episodes, deterministic=True)
    print(
        f"SAP on {args.env}, {int(n_timesteps)} steps, seed {args.seed}: "
        f"mean deterministic return {mean_return:.1f} +/- {std_return:.1f} over {args.n_eval_episodes} episodes"
    )
    return mean_return


if __name__ == "__main__":
    main()
