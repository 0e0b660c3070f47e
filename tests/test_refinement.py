"""Per-state refinement of the chosen particle (``refine_steps``): the formula against a plain loop, and the policy."""

import copy

import numpy as np
import pytest
import torch as th
from conftest import q_concat, sap_kwargs
from torch import nn

from sb3_sap import SAP
from sb3_sap.sap import policies
from sb3_sap.sap.fast import CriticArrays, NumpyMeanQ, refine_action
from sb3_sap.sap.refinement import autograd_q_and_gradient, refine_actions


def same_climb(actions: th.Tensor, reference: th.Tensor, q_and_gradient) -> bool:
    """
    :return: whether two float32 hill-climbs of the same Q agree. Where they do not, they parted on rounding (a ReLU
        unit at its kink, a step whose Q ties), and must reach the same Q
    """
    if th.allclose(actions, reference, rtol=1.3e-6, atol=1e-5):
        return True
    th.testing.assert_close(q_and_gradient(actions)[0], q_and_gradient(reference)[0], rtol=1e-4, atol=1e-5)
    return False


def reference_refinement(q_function, action: list[float], n_steps: int, step_size: float) -> list[float]:
    """One state at a time, in plain Python floats, with a finite-difference gradient."""

    def q(a: list[float]) -> float:
        return float(q_function(th.tensor([a], dtype=th.float64))[0])

    def gradient(a: list[float], h: float = 1e-6) -> list[float]:
        return [(q([*a[:i], a[i] + h, *a[i + 1 :]]) - q([*a[:i], a[i] - h, *a[i + 1 :]])) / (2 * h) for i in range(len(a))]

    step = step_size
    for _ in range(n_steps):
        g = gradient(action)
        norm = sum(x * x for x in g) ** 0.5
        if norm == 0:  # a flat Q: no direction, the step is refused
            step /= 2
            continue
        candidate = [min(1.0, max(-1.0, a + step * x / norm)) for a, x in zip(action, g, strict=True)]
        if q(candidate) > q(action):
            action = candidate
        else:
            step /= 2
    return action


def bumpy_q(actions: th.Tensor) -> th.Tensor:
    """A smooth Q with its maximum inside the box, a ridge, and steps that overshoot, so some are refused."""
    centre = th.tensor([0.3, -0.5, 0.8], dtype=actions.dtype)
    return -(actions - centre).square().sum(dim=-1) + 0.3 * th.sin(4 * actions[:, 0]) * actions[:, 1]


def test_refinement_against_a_plain_loop():
    starts = th.tensor([[-0.9, 0.9, -0.2], [1.0, 1.0, 1.0], [0.3, -0.5, 0.75], [0.0, 0.0, -1.0]], dtype=th.float64)
    refined = refine_actions(autograd_q_and_gradient(bumpy_q), starts, n_steps=12, step_size=0.4)
    for start, result in zip(starts.tolist(), refined.tolist(), strict=True):
        np.testing.assert_allclose(result, reference_refinement(bumpy_q, start, 12, 0.4), atol=1e-6)
    # Q never falls, the actions stay in the box, and zero steps change nothing.
    assert th.all(bumpy_q(refined) >= bumpy_q(starts)) and refined.abs().max() <= 1.0
    assert th.equal(refine_actions(autograd_q_and_gradient(bumpy_q), starts, n_steps=0, step_size=0.4), starts)
    # Enough steps find the maximum of a concave Q inside the box.
    concave = lambda a: -(a - th.tensor([0.3, -0.5, 0.8], dtype=a.dtype)).square().sum(dim=-1)  # noqa: E731
    refined = refine_actions(autograd_q_and_gradient(concave), starts, n_steps=60, step_size=0.5)
    np.testing.assert_allclose(refined[0], [0.3, -0.5, 0.8], atol=1e-3)


def acting_q(policy, features, critic=None):
    """:return: the acting Q of ``critic`` (the policy's critic by default) and its gradient, by autograd: the
    reference of the policy's hand-made gradient"""
    critic = policy.critic if critic is None else critic
    return autograd_q_and_gradient(lambda a: critic.q_actions(features, a).mean(dim=0))


@pytest.mark.parametrize(
    "env_id, net_arch, n_critics, activation_fn",
    [
        ("Pendulum-v1", [32], 1, nn.ReLU),
        ("Reacher-v4", [32, 16], 2, nn.ReLU),
        ("HalfCheetah-v4", [8, 8, 8], 3, nn.ReLU),
        ("Reacher-v4", [16], 2, nn.Tanh),
    ],
)
def test_the_hand_made_gradient_is_autograds(env_id, net_arch, n_critics, activation_fn):
    # Trained a little, so that some ReLUs are off, and in float64 so that only a wrong formula shows.
    policy_kwargs = dict(net_arch=net_arch, activation_fn=activation_fn, n_critics=n_critics)
    model = SAP("MlpPolicy", env_id, learning_starts=0, policy_kwargs={**policy_kwargs, "n_particles": 8}, seed=0)
    model.learn(200)
    critic = model.policy.critic.double()
    observations = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(64)]), dtype=th.float64)
    features = critic.extract_features(observations, critic.features_extractor).double()
    actions = th.rand(64, model.action_space.shape[0], dtype=th.float64) * 2 - 1
    q, gradient = critic.mean_q_and_gradient(features)(actions)
    q_reference, gradient_reference = autograd_q_and_gradient(lambda a: critic.q_actions(features, a).mean(dim=0))(actions)
    th.testing.assert_close(q, q_reference)
    th.testing.assert_close(gradient, gradient_reference)
    assert gradient.abs().min() < gradient.abs().max() and not q.requires_grad and not gradient.requires_grad
    if activation_fn is nn.ReLU:
        # Some units are off for some rows: the masks matter.
        first = critic.state_layers[0](features) + critic.action_layers[0](actions)
        assert 0 < (first > 0).double().mean() < 1


@pytest.mark.parametrize("net_arch, n_critics", [([32], 1), ([32, 16], 2), ([8, 8, 8], 3)])
def test_the_numpy_refinement_is_the_torch_one(net_arch, n_critics):
    policy_kwargs = dict(net_arch=net_arch, n_critics=n_critics)
    model = SAP("MlpPolicy", "Reacher-v4", learning_starts=0, policy_kwargs=policy_kwargs, seed=0)
    critic, arrays = model.policy.critic, CriticArrays(model.policy.critic)
    # Seeded: the observations are the space's own draws.
    model.observation_space.seed(0)
    rng = np.random.default_rng(0)
    parted = 0
    for _ in range(2):
        # The views share the weights' memory: after more training (every weight and bias moved), they still agree.
        model.learn(100)
        for _ in range(8):
            observation = th.as_tensor(model.observation_space.sample()[None])
            features = critic.extract_features(observation, critic.features_extractor)
            action = th.as_tensor(rng.uniform(-1, 1, size=(1, 2)), dtype=th.float32)
            assert arrays.applies(action)
            mean_q = NumpyMeanQ(arrays, features)
            q, activations = mean_q.forward(action.numpy()[0])
            q_reference, gradient_reference = critic.mean_q_and_gradient(features)(action)
            np.testing.assert_allclose(q, q_reference.numpy()[0], rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(mean_q.gradient(activations), gradient_reference.numpy()[0], rtol=1e-4, atol=1e-6)
            refined = th.from_numpy(refine_action(mean_q, action.numpy()[0], 6, 0.3)[None])
            reference = refine_actions(critic.mean_q_and_gradient(features), action, 6, 0.3)
            parted += not same_climb(refined, reference, critic.mean_q_and_gradient(features))
            assert not th.equal(refined, action)
    # Rounding parts one climb in hundreds; a wrong step rule would part most of these 16.
    assert parted <= 1
    # Batches, other dtypes and other activations take the torch path.
    assert not arrays.applies(th.zeros(2, 2)) and not arrays.applies(th.zeros(1, 2, dtype=th.float64))
    tanh = SAP("MlpPolicy", "Reacher-v4", policy_kwargs=dict(net_arch=[8], activation_fn=nn.Tanh))
    assert not CriticArrays(tanh.policy.critic).applies(th.zeros(1, 2))


def test_one_state_is_refined_in_numpy(monkeypatch):
    model = small_model(policy_kwargs=dict(refine_steps=5, refine_step_size=0.2))
    model.learn(64)
    calls = []
    monkeypatch.setattr(policies, "refine_action", lambda *args: calls.append(args) or refine_action(*args))
    observations = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(3)]))
    for row in range(3):
        with th.no_grad():
            features = model.critic.extract_features(observations[row : row + 1], model.critic.features_extractor)
            index = model.policy.particle_q_values(features, model.particles.means).argmax(dim=1)
            expected = refine_actions(acting_q(model.policy, features), model.particles.means[index], 5, 0.2)
        th.testing.assert_close(model.policy._predict(observations[row : row + 1], deterministic=True), expected)
    assert len(calls) == 3
    model.policy._predict(observations, deterministic=True)
    assert len(calls) == 3


@pytest.mark.parametrize("deterministic", [True, False])
def test_one_state_acts_in_numpy_as_the_batched_path_does(monkeypatch, deterministic):
    # Short steps keep the climbs inside the box, where the clip does not hide the noise.
    model = small_model(policy_kwargs=dict(refine_steps=5, refine_step_size=0.02, n_particles=6))
    model.learn(64)
    policy = model.policy
    model.observation_space.seed(0)
    parted, numpy_limit = 0, policies.MAX_NUMPY_PARTICLES
    for seed in range(12):
        observation = th.as_tensor(model.observation_space.sample()[None])
        actions = []
        for numpy_particles in (numpy_limit, 0):
            # With MAX_NUMPY_PARTICLES 0 the state takes the torch path; both draw from torch's generator.
            monkeypatch.setattr(policies, "MAX_NUMPY_PARTICLES", numpy_particles)
            th.manual_seed(seed)
            actions.append(policy._predict(observation, deterministic=deterministic))
        # Rounding may part a climb at a kink of a ReLU unit, rarely; a wrong choice or noise would part most.
        parted += not th.allclose(actions[0], actions[1], rtol=1e-5, atol=1e-5)
        assert actions[0].abs().max() < 1
    assert parted <= 1
    if not deterministic:
        # The numpy path samples: the same state gets different actions from different draws.
        draws = th.cat([policy._predict(observation, deterministic=False) for _ in range(8)])
        assert draws.unique(dim=0).shape[0] > 1


def test_one_state_acts_on_weights_that_replaced_the_critics():
    model, other = small_model(policy_kwargs=dict(refine_steps=5)), small_model(seed=1, policy_kwargs=dict(refine_steps=5))
    model.observation_space.seed(0)
    observations = [model.observation_space.sample() for _ in range(8)]
    before = [model.predict(observation, deterministic=True)[0] for observation in observations]  # views made here
    # assign=True puts the other model's tensors in place of the parameters, instead of copying into them.
    model.policy.critic.load_state_dict(other.policy.critic.state_dict(), assign=True)
    model.policy.particles.load_state_dict(other.policy.particles.state_dict())
    for observation, old in zip(observations, before, strict=True):
        expected = other.predict(observation, deterministic=True)[0]
        assert not np.allclose(old, expected)
        np.testing.assert_allclose(model.predict(observation, deterministic=True)[0], expected, rtol=1e-5, atol=1e-6)
        batch = model.predict(np.stack([observation, observation]), deterministic=True)[0]
        np.testing.assert_allclose(batch[0], expected, rtol=1e-5, atol=1e-6)


def small_model(**kwargs) -> SAP:
    defaults = {"learning_starts": 0, "policy_kwargs": dict(net_arch=[32, 32], n_particles=8), "seed": 0}
    return SAP("MlpPolicy", "Pendulum-v1", **sap_kwargs(defaults, kwargs))


def test_the_policy_refines_the_chosen_particle():
    model = small_model(policy_kwargs=dict(refine_steps=5, refine_step_size=0.2))
    policy = model.policy
    observations = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(16)]))
    with th.no_grad():
        deterministic = policy._predict(observations, deterministic=True)
    # The reference, one state at a time in float64: Q the mean of the critics as plain MLPs on [s; a], the best particle
    # mean by a loop over the particles, and the plain loop's climb from it.
    critic, means = copy.deepcopy(policy.critic).double(), policy.particles.means.detach().double()
    n_critics = len(critic.heads)
    for state, action in zip(observations.double(), deterministic, strict=True):

        def q(actions: th.Tensor, state: th.Tensor = state) -> th.Tensor:
            states = state[None].expand(len(actions), -1)
            with th.no_grad():
                return sum(q_concat(critic, k, states, actions) for k in range(n_critics)) / n_critics

        best = max(range(len(means)), key=lambda i: float(q(means[i : i + 1])[0]))
        np.testing.assert_allclose(action, reference_refinement(q, means[best].tolist(), 5, 0.2), atol=1e-4)
    # The action is now per-state: better than the best shared particle, and no longer one of them.
    with th.no_grad():
        features = policy.critic.extract_features(observations, policy.critic.features_extractor)
        q_means = policy.particle_q_values(features, policy.particles.means)
    q_refined = policy.critic.q_actions(features, deterministic).mean(dim=0)
    assert th.all(q_refined >= q_means.max(dim=1).values) and th.any(q_refined > q_means.max(dim=1).values)
    # Stochastic: the sampled particle's noise stays, around the refined mean. The draws are replayed by seed.
    th.manual_seed(1)
    stochastic = policy._predict(observations, deterministic=False)
    th.manual_seed(1)
    with th.no_grad():
        # One draw of the particle set per state.
        particle_sets, _ = policy.particles.sample(n_sets=observations.shape[0])
        probs = th.softmax(policy.particle_q_values(features, particle_sets) / policy.ent_coef_tensor, dim=-1)
        index = th.multinomial(probs, 1).squeeze(-1)
    sampled = particle_sets[th.arange(observations.shape[0]), index]
    means = policy.particles.means[index]
    refined = refine_actions(acting_q(policy, features), means, 5, 0.2)
    th.testing.assert_close(stochastic, (refined + sampled - means).clamp(-1.0, 1.0))
    assert not th.allclose(stochastic, sampled)


def test_the_logged_refinement_gain_is_what_acting_adds_to_q():
    model = small_model(policy_kwargs=dict(refine_steps=5, refine_step_size=0.2))
    model.observation_space.seed(0)
    # The reference: each of the batch's spread states alone, its best particle by a loop over the particles, the climb
    # from it (refine_actions, tied to a plain loop above), and Q's rise, averaged.
    observations = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(64)]))
    policy, gains = model.policy, []
    for state in observations[:: 64 // 8][:8]:
        with th.no_grad():
            features = policy.critic.extract_features(state[None], policy.critic.features_extractor)
            values = [float(policy.critic.q_actions(features, mean[None]).mean()) for mean in policy.particles.means]
        best = max(range(len(values)), key=values.__getitem__)
        q_and_gradient = autograd_q_and_gradient(lambda actions, f=features: policy.critic.q_actions(f, actions).mean(dim=0))
        refined = refine_actions(q_and_gradient, policy.particles.means[best][None].detach(), 5, 0.2)
        gains.append(float(q_and_gradient(refined)[0][0]) - values[best])
    gain = model._refine_gain(observations)["refine_gain"]
    assert float(gain) == pytest.approx(float(np.mean(gains)), abs=1e-5) and float(gain) >= 0
    # The particle step logs it, and only with refinement.
    model.learn(200)
    assert "train/refine_gain" in model.logger.name_to_value
    assert small_model(policy_kwargs=dict(refine_steps=0))._refine_gain(observations) == {}


def test_refinement_settings_are_the_policys_and_are_checked():
    model = small_model(policy_kwargs=dict(net_arch=[32], refine_steps=3))
    assert model.policy.refine_steps == 3 and model.policy.refine_step_size == 0.1
    for bad in ({"refine_steps": -1}, {"refine_steps": 1.5}, {"refine_step_size": 0.0}):
        with pytest.raises(ValueError, match=rf"policy_kwargs\['{next(iter(bad))}'\]"):
            small_model(policy_kwargs=bad)


def test_a_refining_model_saves_and_loads(tmp_path):
    model = small_model(policy_kwargs=dict(refine_steps=4, refine_step_size=0.05))
    model.learn(64)
    model.save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip")
    assert loaded.policy.refine_steps == 4 and loaded.policy.refine_step_size == 0.05
    observation = model.observation_space.sample()
    np.testing.assert_allclose(
        loaded.predict(observation, deterministic=True)[0], model.predict(observation, deterministic=True)[0]
    )


def test_export_refines_as_predict_does_and_refuses_a_critic_it_cannot_differentiate():
    from sb3_sap.export import DeterministicParticleActor

    model = small_model(policy_kwargs=dict(refine_steps=2))
    model.learn(64)
    observations = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(8)]))
    with th.no_grad():
        exported = DeterministicParticleActor(model.policy)(observations).numpy()
    np.testing.assert_allclose(exported, model.predict(observations.numpy(), deterministic=True)[0], atol=1e-6)
    # Refinement moved the actions off the particles, so the graph without it would act otherwise.
    model.policy.refine_steps = 0
    with th.no_grad():
        unrefined = DeterministicParticleActor(model.policy)(observations).numpy()
    assert not np.allclose(exported, unrefined)
    tanh = small_model(policy_kwargs=dict(net_arch=[32], activation_fn=nn.Tanh, refine_steps=2))
    with pytest.raises(ValueError, match="refine_steps=2"):
        DeterministicParticleActor(tanh.policy)
    tanh.policy.refine_steps = 0
    DeterministicParticleActor(tanh.policy)


def test_acting_switches_between_inference_mode_and_autograd():
    # A ReLU critic, or no refinement, acts in inference mode; refining a Tanh critic needs autograd. The
    # evaluator's buffers follow the mode, so turning refinement on and off between calls works either way.
    model = small_model(policy_kwargs=dict(net_arch=[32], activation_fn=nn.Tanh, refine_steps=0))
    observation = model.observation_space.sample()
    for refine_steps in (0, 2, 0):
        model.policy.refine_steps = refine_steps
        for deterministic in (True, False):
            model.predict(observation, deterministic=deterministic)
    # What _predict returns is an ordinary tensor: a caller may feed it to a computation that autograd tracks.
    relu = small_model(policy_kwargs=dict(refine_steps=2))
    observations = th.as_tensor(np.stack([observation] * 3))
    actions = relu.policy._predict(observations, deterministic=True)
    assert not actions.is_inference()
    relu.critic.q_actions(observations, actions).sum().backward()


def test_deterministic_acting_by_the_target_critic(tmp_path):
    model = small_model(policy_kwargs=dict(refine_steps=5, refine_step_size=0.2, deterministic_critic="target"))
    model.learn(200)
    policy, target = model.policy, model.policy.critic_target
    model.observation_space.seed(0)
    observations = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(16)]))
    # The reference: the paper's rule (argmax of the mean Q over the means, then the climb) on the target critic.
    with th.no_grad():
        features = target.extract_features(observations, target.features_extractor)
        q_means = target.q_particles(features, policy.particles.means).mean(dim=0)
    expected = refine_actions(acting_q(policy, features, target), policy.particles.means[q_means.argmax(dim=1)], 5, 0.2)
    with th.no_grad():
        th.testing.assert_close(policy._predict(observations, deterministic=True), expected)
        # One state at a time takes the numpy path, on views of the target critic's weights.
        for k, observation in enumerate(observations):
            # Where rounding parts the two climbs, same_climb checks that they reach the same Q.
            one_q = acting_q(policy, features[k : k + 1], target)
            same_climb(policy._predict(observation[None], deterministic=True), expected[k : k + 1], one_q)
        # After 200 steps the two critics rank or climb differently somewhere.
        policy.deterministic_critic = "critic"
        assert not th.allclose(policy._predict(observations, deterministic=True), expected)
        # Training acts by the critic whichever the setting: the same draws give the same actions.
        stochastic = []
        for setting in ("critic", "target"):
            policy.deterministic_critic = setting
            th.manual_seed(1)
            stochastic.append(policy._predict(observations, deterministic=False))
        th.testing.assert_close(*stochastic)
    # The setting saves with the model, and the export acts as predict does.
    from sb3_sap.export import DeterministicParticleActor

    model.save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip")
    assert loaded.policy.deterministic_critic == "target"
    with th.no_grad():
        exported = DeterministicParticleActor(loaded.policy)(observations).numpy()
    np.testing.assert_allclose(exported, loaded.predict(observations.numpy(), deterministic=True)[0], atol=1e-6)
    with pytest.raises(ValueError, match=r"policy_kwargs\['deterministic_critic'\]"):
        small_model(policy_kwargs=dict(deterministic_critic="online"))
