"""The method, pinned: seeded short runs of the defaults, made on the code of 2026-12-23 (commit 42a2a7c).

A change that should not change what SAP computes (a refactor, a faster path) keeps these numbers. The tolerances
absorb float32 rounding (a reordered sum), not a change of the method. A change of the method updates the pins, and
says so. The first gradient steps hold on any CPU; over 1,000 steps the rounding of torch's vectorised kernels, which
it picks for the CPU (``torch.backends.cpu.get_cpu_capability()``; ``ATEN_CPU_CAPABILITY=avx2`` forces AVX2), moves
an episode's return by up to 1.4%, so the long run has one pin for each kernel set.
"""

import numpy as np
import pytest
import torch
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_sap import SAP

# The defaults, on a small network and batch so that the run is short; float32 everywhere (no bfloat16 on AMX); the
# discount the pins were made with.
PINNED = dict(
    gamma=0.9995, learning_starts=64, batch_size=32, particle_update_interval=5, target_precision="float32", seed=0,
    policy_kwargs=dict(net_arch=[64, 64]),
)  # fmt: skip
FIRST_LOSSES = [
    68.93136597, 64.82528687, 69.60440063, 44.4962616, 59.96491623, 39.55187607, 44.25144958, 34.49323654,
    33.07962799, 32.83388519, 38.62574005, 19.09404564, 29.86300278, 28.90180969, 24.59983635, 22.2475853,
    15.14634323, 13.22003937, 22.29974747, 19.88743591,
]  # fmt: skip
ACTIONS_AFTER = [[1.9816842], [0.4801216], [0.20594883], [0.7316842]]
RETURNS_AT_1000 = {
    "AVX2": [-1154.551139, -1124.472881, -1212.396409],
    "AVX512": [-1155.015614, -1124.464404, -1195.886016],
}
ENT_COEF_AT_1000 = 0.27872803807258606


def test_the_first_gradient_steps_are_pinned():
    model = SAP("MlpPolicy", "Pendulum-v1", **PINNED)
    losses = []
    train = model.train

    def recorded(*args, **kwargs) -> None:
        train(*args, **kwargs)
        losses.append(model.logger.name_to_value["train/critic_loss"])

    model.train = recorded  # type: ignore[method-assign]
    model.learn(PINNED["learning_starts"] + len(FIRST_LOSSES))
    np.testing.assert_allclose(losses, FIRST_LOSSES, rtol=1e-4)
    observations = np.random.default_rng(0).uniform(-1, 1, (4, 3)).astype(np.float32)
    np.testing.assert_allclose(model.predict(observations, deterministic=True)[0], ACTIONS_AFTER, atol=1e-5)


@pytest.mark.slow
def test_a_seeded_short_run_is_pinned():
    kernels = torch.backends.cpu.get_cpu_capability()
    if kernels not in RETURNS_AT_1000:
        pytest.skip(f"no pin for torch's {kernels} kernels: run with ATEN_CPU_CAPABILITY=avx2")
    model = SAP("MlpPolicy", "Pendulum-v1", **PINNED)
    model.learn(1000)
    env = make_vec_env("Pendulum-v1", n_envs=1, seed=100)
    returns, _ = evaluate_policy(model, env, n_eval_episodes=3, deterministic=True, return_episode_rewards=True)
    np.testing.assert_allclose(returns, RETURNS_AT_1000[kernels], rtol=1e-3)
    assert model.policy.ent_coef_tensor.item() == pytest.approx(ENT_COEF_AT_1000, rel=1e-3)
