"""SAP must learn, not only run: a seeded Pendulum run with the package's own hyperparameters."""

import pytest

from sb3_sap.quickstart import sap_hyperparams, train_and_evaluate

# 10,000 steps of training: the slowest test of the suite.
pytestmark = pytest.mark.slow


def test_pendulum_reaches_minus_300_within_10k_steps():
    params, n_timesteps = sap_hyperparams("Pendulum-v1")
    assert n_timesteps <= 10_000
    result = train_and_evaluate("Pendulum-v1", params, n_timesteps, seed=0, n_eval_episodes=10)
    assert result.mean_return >= -300, f"mean deterministic return {result.mean_return:.1f} < -300 after {n_timesteps} steps"
