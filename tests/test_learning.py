"""SAP must learn, not only run: a seeded Pendulum run with the package's own hyperparameters."""

import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_sap import SAP
from sb3_sap.hyperparams import load_hyperparams

# 10,000 steps of training: the slowest test of the suite.
pytestmark = pytest.mark.slow


def test_pendulum_reaches_minus_300_within_10k_steps():
    params = load_hyperparams("Pendulum-v1")
    n_timesteps = params.pop("n_timesteps")
    assert n_timesteps <= 10_000
    env = make_vec_env("Pendulum-v1", n_envs=1, seed=0)
    model = SAP(env=env, seed=0, device="cpu", **params)
    model.learn(n_timesteps)
    eval_env = make_vec_env("Pendulum-v1", n_envs=1, seed=1000)
    mean_return, _ = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True)
    assert mean_return >= -300, f"mean deterministic return {mean_return:.1f} < -300 after {n_timesteps} steps"
