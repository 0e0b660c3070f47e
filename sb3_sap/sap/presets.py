"""The paper's configuration of SAP, for ``SAP("MlpPolicy", env, **PAPER_HYPERPARAMS)``."""

from typing import Any

# The authors' HalfCheetah settings, which they ran Ant with too (their code and scripts,
# rllab-snu/soft_action_particle_method), with the paper's N = 128 and its 400-300-300 Q network (Table I).
# The paper does not say which alpha of the authors' grid {0.5, 0.1, 0.01} won, so this takes its middle.
# Chosen for 1M steps: at short budgets they learn slowly, and they train at a fraction of SAC's speed
# (benchmarks/results/throughput.md), which is why SAP's defaults differ. hyperparams/sap.yml's Ant-v4 entry
# lists the same values (tests/test_zoo.py holds them equal).
PAPER_HYPERPARAMS: dict[str, Any] = {
    "learning_rate": 1e-4,
    "particle_learning_rate": 1e-2,
    "learning_starts": 10_000,
    "batch_size": 100,
    "tau": 0.001,
    "gamma": 0.99,
    "n_particles": 128,
    "ent_coef": 0.1,
    # The authors' min_d 0.3 bounds the squared distance: d_min = sqrt(0.3).
    "d_min": 0.548,
    "sigma_max": 0.1,
    "particle_update_interval": 100,
    "n_critics": 1,
    "resampling": "random",
    "policy_kwargs": {"net_arch": [400, 300, 300]},
}
