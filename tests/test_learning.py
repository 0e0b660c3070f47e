"""SAP must learn, not only run: seeded short runs with the package's own hyperparameters."""

from typing import Any

import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_sap import SAP
from sb3_sap.hyperparams import load_hyperparams

# Thousands of steps of training: the slowest tests of the suite.
pytestmark = pytest.mark.slow


def train_and_evaluate(env_id: str, n_timesteps: int | None = None, seed: int = 0, **overrides: Any) -> float:
    """:return: the mean deterministic return over 10 episodes, on an env seeded apart from the training's, of SAP
    trained on ``env_id`` with its ``sap.yml`` entry and ``overrides`` for ``n_timesteps`` (None: the entry's)"""
    params = {**load_hyperparams(env_id), **overrides}
    entry_budget = int(params.pop("n_timesteps"))
    budget = entry_budget if n_timesteps is None else n_timesteps
    model = SAP(env=make_vec_env(env_id, n_envs=1, seed=seed), seed=seed, device="cpu", **params)
    model.learn(budget)
    mean_return, _ = evaluate_policy(model, make_vec_env(env_id, n_envs=1, seed=seed + 1000), n_eval_episodes=10)
    assert isinstance(mean_return, float), "the mean over the episodes"
    return mean_return


def test_pendulum_reaches_minus_300_within_10k_steps():
    assert load_hyperparams("Pendulum-v1")["n_timesteps"] <= 10_000
    mean_return = train_and_evaluate("Pendulum-v1")
    assert mean_return >= -300, f"mean deterministic return {mean_return:.1f} < -300 after the entry's budget"


def test_the_default_entry_reaches_minus_13_on_reacher_within_5k_steps():
    # Reacher-v4 has no entry of its own: it gets the defaults. It rewards a precise action for each state (where the
    # target is, minus the control cost); a random policy scores about -43. Seeds 0 and 1 score -7.2 to -11.0 here,
    # depending on the CPU's kernels, hence the margin.
    mean_return = train_and_evaluate("Reacher-v4", 5_000, learning_starts=500)
    assert mean_return >= -13, f"mean deterministic return {mean_return:.1f} < -13 after 5,000 steps"
