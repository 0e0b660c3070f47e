"""Train a model with the package's hyperparameters and evaluate it: the one helper of the quick start,
the learning test and the benchmark scripts that report a final evaluation return."""

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_sap.hyperparams import load_hyperparams
from sb3_sap.sap.sap import SAP

# The evaluation env is seeded apart from the training env, so that evaluation episodes are not the training's.
EVAL_SEED_OFFSET = 1000


@dataclass
class EvaluationResult:
    """
    What :func:`train_and_evaluate` measured.

    :param mean_return: mean return over the evaluation episodes
    :param std_return: standard deviation of the return over the evaluation episodes
    :param n_timesteps: training steps
    :param train_seconds: wall time of ``learn()`` alone
    :param model: the trained model
    """

    mean_return: float
    std_return: float
    n_timesteps: int
    train_seconds: float
    model: BaseAlgorithm


def sap_hyperparams(env_id: str, **overrides: Any) -> tuple[dict[str, Any], int]:
    """
    The ``sap.yml`` entry of ``env_id`` with ``overrides`` applied, split into SAP's keyword arguments and
    the training budget.

    :param env_id: a Gymnasium environment id
    :param overrides: values that replace the file's (``n_timesteps`` included)
    :return: the keyword arguments of :class:`sb3_sap.SAP` and ``n_timesteps``
    """
    params = {**load_hyperparams(env_id), **overrides}
    return params, int(params.pop("n_timesteps"))


def train_and_evaluate(
    env_id: str,
    hyperparams: dict[str, Any],
    n_timesteps: int,
    seed: int = 0,
    n_eval_episodes: int = 10,
    algo: type[BaseAlgorithm] = SAP,
    device: str = "cpu",
    progress_bar: bool = False,
    verbose: int = 0,
) -> EvaluationResult:
    """
    Train ``algo`` on ``env_id`` for ``n_timesteps`` steps, then evaluate its deterministic policy on an env
    seeded with ``seed + EVAL_SEED_OFFSET``.

    :param env_id: a Gymnasium environment id
    :param hyperparams: keyword arguments of ``algo`` (``policy`` included), e.g. from :func:`sap_hyperparams`
    :param n_timesteps: training budget
    :param seed: seed of the model and of the training env
    :param n_eval_episodes: evaluation episodes
    :param algo: the algorithm class
    :param device: PyTorch device
    :param progress_bar: show SB3's progress bar during training
    :param verbose: verbosity of the model
    :return: the evaluation return, the training time and the model
    """
    model = algo(env=make_vec_env(env_id, n_envs=1, seed=seed), seed=seed, device=device, verbose=verbose, **hyperparams)
    start = time.perf_counter()
    model.learn(n_timesteps, progress_bar=progress_bar)
    train_seconds = time.perf_counter() - start
    mean_return, std_return = evaluate(model, env_id, seed, n_eval_episodes)
    return EvaluationResult(mean_return, std_return, int(n_timesteps), train_seconds, model)


def evaluate(
    model: BaseAlgorithm, env_id: str, seed: int, n_eval_episodes: int, deterministic: bool = True
) -> tuple[float, float]:
    """
    Evaluate a model on a fresh env seeded with ``seed + EVAL_SEED_OFFSET``.

    :param model: the model
    :param env_id: a Gymnasium environment id
    :param seed: the training seed the evaluation seed derives from
    :param n_eval_episodes: evaluation episodes
    :param deterministic: act deterministically
    :return: mean and standard deviation of the episodes' returns
    """
    eval_env = make_vec_env(env_id, n_envs=1, seed=seed + EVAL_SEED_OFFSET)
    returns, _ = evaluate_policy(
        model, eval_env, n_eval_episodes=n_eval_episodes, deterministic=deterministic, return_episode_rewards=True
    )
    assert isinstance(returns, list), "return_episode_rewards=True gives the episodes' returns"
    return float(np.mean(returns)), float(np.std(returns))
