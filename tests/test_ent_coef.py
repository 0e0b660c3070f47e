"""ent_coef="auto": a learned temperature that steers the particle softmax's entropy to its target."""

import math

import numpy as np
import pytest
import torch as th
from conftest import adam_first_step, softmax_entropy_by_hand

from sb3_sap import SAP
from sb3_sap.sap.sap import ENTROPY_STATES, spread_states

SMALL = dict(learning_starts=50, batch_size=32, policy_kwargs=dict(net_arch=[32, 32], n_particles=8), learning_rate=3e-3)


def test_auto_defaults():
    model = SAP("MlpPolicy", "Pendulum-v1", ent_coef="auto", **SMALL)
    assert model.policy.ent_coef_tensor.item() == pytest.approx(1.0)
    # "auto": half the entropy of a uniform softmax over N = 8, as the docs state.
    assert model.target_entropy_value == pytest.approx(0.5 * math.log(8))
    assert SAP("MlpPolicy", "Pendulum-v1", ent_coef="auto_0.1", **SMALL).policy.ent_coef_tensor.item() == pytest.approx(0.1)


@pytest.mark.parametrize("target_entropy, direction", [(0.0, -1), (math.log(8), +1)])
def test_alpha_moves_towards_the_target_entropy(target_entropy, direction):
    model = SAP("MlpPolicy", "Pendulum-v1", ent_coef="auto_0.5", target_entropy=target_entropy, seed=0, **SMALL)
    model.learn(300)
    alpha = model.policy.ent_coef_tensor.item()
    # Entropy 0 can only be approached by a colder softmax, log N only by a hotter one.
    assert (alpha - 0.5) * direction > 0
    assert alpha == pytest.approx(model.log_ent_coef.exp().item())


def acting_entropy(model: SAP, n_states: int = 256) -> float:
    """The entropy of the acting policy, from scratch: online critic, online particles, states of the buffer."""
    observations = model.replay_buffer.sample(n_states).observations
    with th.no_grad():
        features = model.critic.extract_features(observations, model.critic.features_extractor)
        actions, _ = model.particles.sample()
        q_values = model.critic.q_particles(features, actions).mean(dim=0)
        log_probs = th.log_softmax(q_values / model.policy.ent_coef_tensor, dim=-1)
    return -(log_probs.exp() * log_probs).sum(-1).mean().item()


@pytest.mark.slow
def test_alpha_settles_where_the_acting_entropy_meets_its_target():
    model = SAP("MlpPolicy", "Pendulum-v1", ent_coef="auto", target_entropy=1.0, seed=0, **SMALL)
    model.learn(2500)
    assert acting_entropy(model) == pytest.approx(1.0, abs=0.35)


def test_policy_entropy_is_the_acting_policys():
    model = SAP("MlpPolicy", "Pendulum-v1", ent_coef="auto", seed=0, target_precision="float32", **SMALL)
    model.learn(200)
    data = model.replay_buffer.sample(64)
    th.manual_seed(5)
    got = model.policy_entropy(data.observations).item()
    th.manual_seed(5)
    with th.no_grad():
        features = model.critic.extract_features(data.observations, model.critic.features_extractor)
        actions, _ = model.particles.sample()
        q_values = model.critic.q_particles(features, actions).mean(dim=0)
    entropies = softmax_entropy_by_hand(q_values, model.policy.ent_coef_tensor.item())
    assert got == pytest.approx(sum(entropies) / len(entropies), rel=1e-5)


def test_a_fixed_float_stays_fixed():
    model = SAP("MlpPolicy", "Pendulum-v1", ent_coef=0.3, seed=0, **SMALL)
    model.learn(200)
    assert model.log_ent_coef is None and model.ent_coef_optimizer is None
    assert model.policy.ent_coef_tensor.item() == pytest.approx(0.3)


def test_auto_save_load(tmp_path):
    model = SAP("MlpPolicy", "Pendulum-v1", ent_coef="auto", seed=1, **SMALL)
    model.learn(200)
    model.save(tmp_path / "auto.zip")
    loaded = SAP.load(tmp_path / "auto.zip", env=model.get_env())
    # alpha itself comes back exactly; log alpha, its optimizer's variable, is its log again (to a float32 rounding).
    assert loaded.policy.ent_coef_tensor.item() == model.policy.ent_coef_tensor.item()
    th.testing.assert_close(loaded.log_ent_coef, model.log_ent_coef)
    saved = model.ent_coef_optimizer.state_dict()["state"][0]
    restored = loaded.ent_coef_optimizer.state_dict()["state"][0]
    assert all(th.equal(th.as_tensor(saved[k]), th.as_tensor(restored[k])) for k in saved)
    obs = np.stack([model.observation_space.sample() for _ in range(8)])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    loaded.learn(50, reset_num_timesteps=False)
    assert loaded.log_ent_coef.requires_grad


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(ent_coef="auto_x"), "ent_coef"),
        (dict(ent_coef="auto_-1"), "ent_coef"),
        (dict(ent_coef="magic"), "ent_coef"),
        (dict(ent_coef="auto", target_entropy=10.0), "target_entropy"),
        (dict(ent_coef="auto", target_entropy=-0.1), "target_entropy"),
        (dict(target_entropy="high"), "target_entropy"),
    ],
)
def test_bad_ent_coef(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SAP("MlpPolicy", "Pendulum-v1", **{**SMALL, **kwargs})


def test_alpha_learns_from_the_entropy_on_a_slice_of_the_batch(monkeypatch):
    model = SAP("MlpPolicy", "Pendulum-v1", ent_coef="auto", seed=0, **{**SMALL, "batch_size": 64})
    seen = []
    entropy = model.policy_entropy
    monkeypatch.setattr(model, "policy_entropy", lambda observations: seen.append(len(observations)) or entropy(observations))
    model.learn(model.learning_starts + 5)
    assert seen and set(seen) == {ENTROPY_STATES}


def test_the_entropy_slice_spans_the_batch():
    # HER's batches put real transitions first: the slice takes states from the whole batch, of every key.
    batch = th.arange(256).unsqueeze(-1)
    taken = spread_states(batch, ENTROPY_STATES)
    assert taken.shape == (ENTROPY_STATES, 1) and taken[0] == 0 and taken[-1] >= 256 - 256 // ENTROPY_STATES
    taken = spread_states({"observation": batch, "goal": batch + 1000}, ENTROPY_STATES)
    assert th.equal(taken["goal"] - 1000, taken["observation"]) and len(taken["goal"]) == ENTROPY_STATES
    small = batch[: ENTROPY_STATES // 2]
    assert th.equal(spread_states(small, ENTROPY_STATES), small)


def test_alpha_steps_on_the_acting_entropy(monkeypatch):
    """One gradient step: alpha's gradient is H - target_entropy, H the acting policy's on the batch's states."""
    model = SAP("MlpPolicy", "Pendulum-v1", ent_coef="auto_0.5", seed=0, **SMALL)
    model.learn(model.learning_starts + 10)
    # A fresh optimizer, so that the step is Adam's first: its size is then the learning rate (train() sets it).
    model.ent_coef_optimizer = th.optim.Adam([model.log_ent_coef])
    seen: dict[str, th.Tensor] = {}
    policy_entropy = model.policy_entropy

    def acting(observations):
        seen["acting"] = policy_entropy(observations)
        return seen["acting"]

    monkeypatch.setattr(model, "policy_entropy", acting)
    log_alpha = model.log_ent_coef.item()
    model.train(1, batch_size=32)
    entropy = seen["acting"].item()
    gradient = entropy - model.target_entropy_value
    assert model.log_ent_coef.grad.item() == pytest.approx(gradient, rel=1e-5, abs=1e-6)
    lr = model.ent_coef_optimizer.param_groups[0]["lr"]
    assert model.log_ent_coef.item() == pytest.approx(log_alpha + adam_first_step(gradient, lr), abs=1e-6)
    assert model.logger.name_to_value["train/ent_coef_loss"] == pytest.approx(log_alpha * gradient, rel=1e-5, abs=1e-6)
