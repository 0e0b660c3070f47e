"""SAP must learn, not only run: seeded short runs with the package's own hyperparameters."""

import pytest

from sb3_sap.quickstart import sap_hyperparams, train_and_evaluate

# Thousands of steps of training: the slowest tests of the suite.
pytestmark = pytest.mark.slow


def test_pendulum_reaches_minus_300_within_10k_steps():
    params, n_timesteps = sap_hyperparams("Pendulum-v1")
    assert n_timesteps <= 10_000
    result = train_and_evaluate("Pendulum-v1", params, n_timesteps, seed=0, n_eval_episodes=10)
    assert result.mean_return >= -300, f"mean deterministic return {result.mean_return:.1f} < -300 after {n_timesteps} steps"


def test_the_default_entry_reaches_minus_10_on_reacher_within_5k_steps():
    # Reacher-v4 has no entry of its own: it gets the defaults. It rewards a precise action for each state (where the
    # target is, minus the control cost), which the shared particles alone do not give; the refinement does.
    params, _ = sap_hyperparams("Reacher-v4", learning_starts=500)
    assert params["policy_kwargs"]["refine_steps"] > 0
    result = train_and_evaluate("Reacher-v4", params, 5_000, seed=0, n_eval_episodes=10)
    assert result.mean_return >= -10, f"mean deterministic return {result.mean_return:.1f} < -10 after 5,000 steps"
