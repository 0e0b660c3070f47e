"""Each fast path of the soft target computes the same function as the reference path."""

from copy import deepcopy

import pytest
import torch as th
from conftest import sap_kwargs
from stable_baselines3.common.envs import IdentityEnvBox

from sb3_sap import SAP
from sb3_sap.sap.policies import soft_value


def trained_model(**kwargs) -> SAP:
    env = IdentityEnvBox(low=-1.0, high=1.0, ep_length=20)
    params = dict(
        learning_starts=10,
        batch_size=32,
        policy_kwargs=dict(net_arch=[64, 48, 32], n_particles=16),
        seed=0,
        target_precision="float32",
    )
    model = SAP("MlpPolicy", env, **sap_kwargs(params, kwargs))
    model.learn(60)
    return model


def reference_target(model: SAP, data, noise: th.Tensor) -> th.Tensor:
    with th.no_grad():
        features = model.critic_target.extract_features(data.next_observations, model.critic_target.features_extractor)
        actions, _ = model.particles.sample(target=True, noise=noise)
        q_values = model.critic_target.q_particles(features, actions).amin(dim=0)
        value = soft_value(q_values, model.policy.ent_coef_tensor).unsqueeze(-1)
        return data.rewards + (1 - data.dones) * model.gamma * value


def model_target(model: SAP, data, noise: th.Tensor) -> th.Tensor:
    """The target as the model computes it, through whichever path its options chose."""
    with th.no_grad():
        target, _ = model.soft_target(data.rewards, data.dones, data.next_observations, model.gamma, noise=noise)
    return target


def test_default_target_path_is_bitwise_the_reference():
    model = trained_model(policy_kwargs=dict(n_critics=2))
    data = model.replay_buffer.sample(32)
    noise = th.randn(16, 1)
    assert th.equal(model_target(model, data, noise), reference_target(model, data, noise))


def assert_bf16_close(actual: th.Tensor, expected: th.Tensor, reference_q: th.Tensor) -> None:
    """
    The stated tolerance of target_precision="bfloat16", in absolute terms: within 2% of the spread of Q over the
    batch's states and particles (typically 0.1%). A tolerance relative to |Q| would pass any error where a constant
    offset makes |Q| large; the spread is what the softmax and the critic's loss see.
    """
    tolerance = 0.02 * (reference_q.amax() - reference_q.amin()).item()
    error = (actual - expected).abs().max().item()
    assert error <= tolerance, f"max |bf16 - exact| = {error:.4g} > {tolerance:.4g} (2% of Q's spread)"


def reference_q(model: SAP, data, noise: th.Tensor) -> th.Tensor:
    with th.no_grad():
        features = model.critic_target.extract_features(data.next_observations, model.critic_target.features_extractor)
        return model.critic_target.q_particles(features, model.particles.sample(target=True, noise=noise)[0]).amin(dim=0)


def test_bf16_target_is_within_its_stated_tolerance():
    model = trained_model(target_precision="bfloat16", policy_kwargs=dict(n_critics=2))
    data = model.replay_buffer.sample(32)
    noise = th.randn(16, 1)
    target = model_target(model, data, noise)
    expected = reference_target(model, data, noise)
    assert_bf16_close(target, expected, reference_q(model, data, noise))
    assert not th.equal(target, expected)  # it really ran in bfloat16
    # The check can fail: with another critic's weights in the bfloat16 copy, the target is far outside it.
    other = trained_model(target_precision="bfloat16", seed=1, policy_kwargs=dict(n_critics=2))
    with th.no_grad():
        for copy, wrong in zip(model.target_evaluator._copies, other.target_evaluator._copies, strict=True):
            copy.copy_(wrong)
    with pytest.raises(AssertionError, match="max"):
        assert_bf16_close(model_target(model, data, noise), expected, reference_q(model, data, noise))


def test_bf16_copy_is_refreshed_by_every_polyak_update():
    model = trained_model(target_precision="bfloat16")
    evaluator = model.target_evaluator
    before = [w.clone() for w in evaluator._copies]
    # One gradient step: one Polyak update, and the copy must follow it at once (no soft_target call between).
    model.train(gradient_steps=1, batch_size=8)
    after = evaluator._copies
    assert any(not th.equal(a, b) for a, b in zip(before, after, strict=True))
    for copy, source in zip(after, evaluator._sources, strict=True):
        assert th.equal(copy, source.detach().to(th.bfloat16))


@pytest.mark.parametrize("n_critics", [1, 2])
def test_in_place_relu_gives_the_values_and_gradients_of_plain_relu(n_critics):
    """The critic rectifies in place; the same network with ordinary ReLUs gives the same Q and the same gradients, in
    the weights and in the actions (autograd would fail, not differ, if a rectified tensor were needed unchanged)."""
    model = trained_model(policy_kwargs=dict(net_arch=[40, 30, 20], n_critics=n_critics))
    plain = deepcopy(model.critic)
    relus = [module for module in plain.heads.modules() if isinstance(module, th.nn.ReLU)]
    assert relus and all(relu.inplace for relu in relus)
    for relu in relus:
        relu.inplace = False
    features = th.randn(17, 1)
    results = []
    for critic in (model.critic, plain):
        particles = (th.rand(17, 16, 1, generator=th.Generator().manual_seed(0)) * 2 - 1).requires_grad_(True)
        critic.zero_grad()
        q_values = critic.q_particles(features, particles)
        q_values.square().sum().backward()
        results.append([q_values.detach(), particles.grad, *(parameter.grad for parameter in critic.parameters())])
    for ours, reference in zip(*results, strict=True):
        assert th.equal(ours, reference)


@pytest.mark.parametrize("block_bytes", [1, 4096, 1 << 30])
def test_bf16_blocks_do_not_change_the_values(monkeypatch, block_bytes):
    """Blocking only reorders memory traffic: one state per block, a few, or all at once give the same Q (up to the
    float32 rounding of the last layer, whose product may sum in another order for another number of rows)."""
    from sb3_sap.sap import fast

    model = trained_model(target_precision="bfloat16", policy_kwargs=dict(n_critics=2))
    features = th.randn(37, 1)
    particles = th.rand(16, 1) * 2 - 1
    expected = model.target_evaluator(features, particles)
    monkeypatch.setattr(fast, "BLOCK_BYTES", block_bytes)
    th.testing.assert_close(model.target_evaluator(features, particles), expected, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(target_precision="float16"), "target_precision"),
        (dict(target_precision=None), "target_precision"),
    ],
)
def test_bad_fast_path_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SAP("MlpPolicy", "Pendulum-v1", **kwargs, policy_kwargs=dict(n_particles=16))


def test_fast_path_models_save_and_load(tmp_path):
    model = trained_model(target_precision="bfloat16")
    model.save(tmp_path / "fast.zip")
    loaded = SAP.load(tmp_path / "fast.zip", env=model.get_env())
    assert loaded.target_precision == "bfloat16" and loaded.target_evaluator.precision == "bfloat16"
    loaded.learn(20, reset_num_timesteps=False)
