"""Each formula of sap-reference.md against a slow, obvious reference written here."""

import copy
import itertools
import math

import numpy as np
import pytest
import torch as th
from conftest import adam_first_step, joint_layer, q_concat, sap_kwargs, softmax_entropy_by_hand
from stable_baselines3.common.envs import IdentityEnvBox

from sb3_sap import SAP
from sb3_sap.sap.particles import (
    AUTO_D_MIN_NEIGHBOURS,
    DPP_BANDWIDTH,
    DPP_CANDIDATES_PER_PARTICLE,
    DPP_JITTER,
    ActionParticles,
    auto_d_min,
    crowded_mask,
    dpp_select,
    project_to_box,
    sequential_resample,
)
from sb3_sap.sap.policies import soft_value, softmax_entropy


def make_model(**kwargs) -> SAP:
    env = IdentityEnvBox(low=-2.0, high=2.0, ep_length=20)
    defaults = dict(learning_starts=0, batch_size=5, policy_kwargs=dict(net_arch=[16, 8], n_particles=7), seed=3)
    # The paper's policy (test_refinement.py checks refinement on top of it), on the exact path (test_fast_paths.py
    # checks the others against it).
    paper_policy = dict(target_precision="float32", policy_kwargs=dict(refine_steps=0, particle_init_range=1.0))
    return SAP("MlpPolicy", env, **sap_kwargs(defaults, paper_policy, kwargs))


# --- soft value and softmax policy ---------------------------------------------------------------


def test_soft_value_matches_its_definition():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4, 9)) * 3
    for alpha in (0.05, 0.5, 2.0):
        expected = [alpha * math.log(sum(math.exp(v / alpha) for v in row)) for row in q]
        got = soft_value(th.tensor(q), alpha)
        np.testing.assert_allclose(got.numpy(), expected, rtol=1e-10)


def test_soft_value_is_stable_at_tiny_alpha_and_large_q():
    q = th.tensor([[1e4, 1e4 - 1.0, -1e4], [-1e4, -1e4, -1e4]], dtype=th.float32)
    alpha = 1e-4
    v = soft_value(q, alpha)
    assert th.isfinite(v).all()
    # With one maximum the soft value is the max; with three equal ones it is max + alpha * log 3.
    np.testing.assert_allclose(v.numpy(), [1e4, -1e4 + alpha * math.log(3)], rtol=1e-6)


def test_softmax_entropy_matches_its_definition():
    q = th.tensor([[0.0, 1.0, 2.0], [5.0, 5.0, 5.0]])
    alpha = 0.7
    assert softmax_entropy(q, alpha).tolist() == pytest.approx(softmax_entropy_by_hand(q, alpha), rel=1e-5)


def test_soft_target_matches_reference():
    model = make_model(ent_coef=0.3, policy_kwargs=dict(n_critics=1))
    model.learn(40)
    data = model.replay_buffer.sample(6)
    # IdentityEnvBox never terminates, so the done = 1 rows are set here: both kinds of row, for sure.
    dones = th.tensor([[0.0], [1.0], [0.0], [1.0], [1.0], [0.0]])
    noise = th.randn(model.policy.n_particles, 1)
    with th.no_grad():
        target, _ = model.soft_target(data.rewards, dones, data.next_observations, model.gamma, noise=noise)
        particles = model.particles
        expected = []
        for b in range(6):
            q = []
            for i in range(model.policy.n_particles):
                action = th.clamp(particles.target_means[i] + particles.target_stds[i] * noise[i], -1, 1)
                q.append(q_concat(model.critic_target, 0, data.next_observations[b : b + 1], action[None]).item())
            v = 0.3 * math.log(sum(math.exp(x / 0.3) for x in q))
            expected.append(data.rewards[b].item() + model.gamma * (1 - dones[b].item()) * v)
    np.testing.assert_allclose(target.squeeze(-1).numpy(), expected, rtol=1e-5, atol=1e-5)
    # After a termination the target is the reward alone, exactly.
    assert th.equal(target[dones == 1], data.rewards[dones == 1])


def test_soft_target_draws_the_target_particles():
    model = make_model(ent_coef=0.2, policy_kwargs=dict(n_critics=2))
    model.learn(40)
    with th.no_grad():
        # Move the online particles away from their target copies, so that a draw of the online ones would differ.
        model.particles.means.mul_(-0.5)
    data = model.replay_buffer.sample(4)
    noise = th.randn(model.policy.n_particles, 1)
    with th.no_grad():
        target, _ = model.soft_target(data.rewards, data.dones, data.next_observations, 0.9, noise=noise)
        p = model.particles
        actions = th.clamp(p.target_means + p.target_stds * noise, -1, 1)
        expected = []
        for b in range(4):
            q = [
                min(q_concat(model.critic_target, k, data.next_observations[b : b + 1], a[None]).item() for k in range(2))
                for a in actions
            ]
            v = 0.2 * math.log(sum(math.exp(x / 0.2) for x in q))
            expected.append(data.rewards[b].item() + 0.9 * (1 - data.dones[b].item()) * v)
    np.testing.assert_allclose(target.squeeze(-1).numpy(), expected, rtol=1e-5, atol=1e-5)
    # Drawn by itself, eps is one (N, D) draw that the whole minibatch shares.
    with th.no_grad():
        th.manual_seed(7)
        drawn, _ = model.soft_target(data.rewards, data.dones, data.next_observations, 0.9)
        th.manual_seed(7)
        shared = th.randn(model.policy.n_particles, 1)
        given, _ = model.soft_target(data.rewards, data.dones, data.next_observations, 0.9, noise=shared)
    assert th.equal(drawn, given)


def first_steps_model(**kwargs) -> SAP:
    """A model whose learn() only fills the buffer (the warm-up outlasts it), so that its optimizers have taken no
    step: a gradient step of it is Adam's first."""
    model = make_model(learning_starts=1000, **kwargs)
    model.learn(40)
    return model


def test_critic_step_descends_the_squared_error_to_the_soft_target():
    # alpha fixed, no particle step: the critic's loss is all that the gradient step changes.
    model = first_steps_model(ent_coef=0.3, particle_update_interval=1000, policy_kwargs=dict(n_critics=2))
    batch = model.replay_buffer.sample(5)
    model.replay_buffer.sample = lambda *args, **kwargs: batch
    targets = []
    soft_target = model.soft_target

    def recorded_soft_target(*args, **kwargs):
        targets.append(soft_target(*args, **kwargs))
        return targets[-1]

    model.soft_target = recorded_soft_target
    before = copy.deepcopy(model.critic)
    model.train(gradient_steps=1, batch_size=5)
    y = targets[0][0].squeeze(-1)
    # The reference: each Q as a plain MLP on [s; a], its loss the mean squared error, summed over the critics.
    joints = [joint_layer(before, k) for k in range(2)]
    loss = th.zeros(())
    for k, joint in enumerate(joints):
        q = q_concat(before, k, batch.observations, batch.actions, joint)
        loss = loss + sum((q[b] - y[b]) ** 2 for b in range(5)) / 5
    assert model.logger.name_to_value["train/critic_loss"] == pytest.approx(loss.item(), rel=1e-5)
    loss.backward()
    # Each weight moves against its gradient, by Adam's first step.
    optimizer = model.critic.optimizer
    for k in range(2):
        joint, state_layer, action_layer = joints[k], model.critic.state_layers[k], model.critic.action_layers[k]
        split = state_layer.in_features
        pairs = [
            (joint.weight.grad[:, :split], before.state_layers[k].weight, state_layer.weight),
            (joint.weight.grad[:, split:], before.action_layers[k].weight, action_layer.weight),
            (joint.bias.grad, before.state_layers[k].bias, state_layer.bias),
        ]
        pairs += [
            (old.grad, old, new)
            for old, new in zip(before.heads[k].parameters(), model.critic.heads[k].parameters(), strict=True)
        ]
        for gradient, old, new in pairs:
            # Where the sign of a gradient is not down to rounding (units whose ReLU is off get none).
            clear = gradient.abs() > 1e-5
            assert clear.any()
            step = (new - old).detach()
            th.testing.assert_close(
                step[clear],
                adam_first_step(gradient, optimizer.param_groups[0]["lr"], optimizer.param_groups[0]["eps"])[clear],
                rtol=1e-3,
                atol=1e-8,
            )


@pytest.mark.parametrize("interval", [1, 2])
def test_target_critic_is_polyak_averaged_every_target_update_interval(interval):
    tau = 0.25  # far from 0 and 1, so that neither "no update" nor "copy" passes
    model = make_model(tau=tau, target_update_interval=interval, particle_update_interval=1000, ent_coef=0.3)
    model.learn(40)
    for _ in range(4):
        old_target = [w.detach().clone() for w in model.critic_target.parameters()]
        model.train(gradient_steps=1, batch_size=5)
        critic, target = list(model.critic.parameters()), list(model.critic_target.parameters())
        updated = model._n_updates % interval == 0
        for old, online, new in zip(old_target, critic, target, strict=True):
            # target <- (1 - tau) target + tau critic, with the critic *after* its step; between updates, unchanged.
            expected = (1 - tau) * old + tau * online.detach() if updated else old
            th.testing.assert_close(new.detach(), expected, rtol=1e-6, atol=1e-7)
        assert any(not th.equal(old, new) for old, new in zip(old_target, target, strict=True)) == updated


def acting_q(model: SAP, obs: th.Tensor, action: th.Tensor) -> float:
    """The Q that acting ranks particles by: the mean over the critics."""
    return float(np.mean([q_concat(model.critic, k, obs, action).item() for k in range(model.policy.n_critics)]))


@pytest.mark.parametrize("n_critics", [1, 2])
def test_deterministic_predict_is_argmax_q_of_the_means(n_critics):
    model = make_model(policy_kwargs=dict(n_critics=n_critics))
    obs = np.linspace(-2, 2, 11, dtype=np.float32)[:, None]
    actions, _ = model.predict(obs, deterministic=True)
    means = model.particles.means.detach()
    for o, a in zip(obs, actions, strict=True):
        q = [acting_q(model, th.tensor(o)[None], m[None]) for m in means]
        best = means[int(np.argmax(q))].item()
        # predict() maps the scaled particle back to the env's [-2, 2] bounds.
        assert a[0] == pytest.approx(2.0 * best, rel=1e-6)


@pytest.mark.parametrize("n_critics", [1, 2])
def test_stochastic_predict_samples_the_softmax_policy(n_critics):
    model = make_model(ent_coef=0.05, policy_kwargs=dict(n_particles=4, n_critics=n_critics))
    with th.no_grad():
        model.particles.means.copy_(th.tensor([[-0.9], [-0.3], [0.2], [0.8]]))
        # Zero stds make every particle a single action, so each action names its particle.
        model.particles.stds.zero_()
    obs = th.tensor([[0.5]])
    q = th.tensor([acting_q(model, obs, m[None]) for m in model.particles.means.detach()])
    probs = th.softmax(q / 0.05, dim=0).numpy()
    n = 20_000
    actions, _ = model.predict(np.full((n, 1), 0.5, dtype=np.float32), deterministic=False)
    counts = np.array([(np.isclose(actions[:, 0], 2.0 * m)).sum() for m in (-0.9, -0.3, 0.2, 0.8)])
    assert counts.sum() == n
    # Four standard errors of a binomial proportion.
    np.testing.assert_allclose(counts / n, probs, atol=4 * np.sqrt(0.25 / n))


def test_stochastic_predict_weighs_the_drawn_particles_not_their_means(monkeypatch):
    model = make_model(ent_coef=0.02, policy_kwargs=dict(n_particles=4))
    model.learn(100)
    # A draw a_i far from each mean mu_i: the softmax must be over Q(s, a_i), and the action a_i itself.
    means = th.tensor([[-0.9], [-0.3], [0.2], [0.8]])
    drawn = th.tensor([[0.7], [-0.8], [0.1], [-0.2]])
    with th.no_grad():
        model.particles.means.copy_(means)
        model.particles.stds.fill_(0.3)
    monkeypatch.setattr(
        model.particles, "sample", lambda target=False, noise=None, n_sets=None: (drawn.expand(n_sets, 4, 1), None)
    )
    obs = th.tensor([[0.5]])
    probs = th.softmax(th.tensor([acting_q(model, obs, a[None]) for a in drawn]) / 0.02, dim=0).numpy()
    by_means = th.softmax(th.tensor([acting_q(model, obs, m[None]) for m in means]) / 0.02, dim=0).numpy()
    n = 20_000
    assert np.abs(probs - by_means).max() > 20 * np.sqrt(0.25 / n), "the two rules must differ for the test to tell them apart"
    actions, _ = model.predict(np.full((n, 1), 0.5, dtype=np.float32), deterministic=False)
    counts = np.array([(np.isclose(actions[:, 0], 2.0 * a)).sum() for a in drawn[:, 0].tolist()])
    assert counts.sum() == n
    np.testing.assert_allclose(counts / n, probs, atol=4 * np.sqrt(0.25 / n))


# --- particle gradients (eq. 7 and 8) -------------------------------------------------------------


@pytest.mark.parametrize("n_critics", [1, 2])
def test_weighted_particle_gradient_is_eq_7_and_8(n_critics):
    model = make_model(ent_coef=0.4, policy_kwargs=dict(n_critics=n_critics, n_particles=5))
    model.learn(30)
    obs = model.replay_buffer.sample(6).observations
    p = model.particles
    with th.no_grad():
        p.means.mul_(0.5)  # keep every sampled action inside the clip
    noise = th.randn(5, 1) * 0.5
    p.zero_grad()
    model.particle_objective(obs, noise=noise)[0].backward()

    # Reference 1: eq. 7/8 term by term, grad_a Q from autograd on the concatenated network.
    grad_means = th.zeros_like(p.means)
    grad_stds = th.zeros_like(p.stds)
    for s in obs:
        actions = (p.means + p.stds * noise).detach().requires_grad_(True)
        q = th.stack([sum(q_concat(model.critic, k, s[None], a[None]) for k in range(n_critics)) / n_critics for a in actions])
        pi = th.softmax(q.detach().squeeze(-1) / 0.4, dim=0)
        (grad_a,) = th.autograd.grad(q.sum(), actions)
        grad_means += pi[:, None] * grad_a
        grad_stds += pi[:, None] * grad_a * noise
    th.testing.assert_close(p.means.grad, grad_means, rtol=1e-4, atol=1e-6)
    th.testing.assert_close(p.stds.grad, grad_stds, rtol=1e-4, atol=1e-6)

    # Reference 2: autograd of the explicit objective sum_s V(s), V = alpha logsumexp(Q / alpha).
    means = p.means.detach().clone().requires_grad_(True)
    stds = p.stds.detach().clone().requires_grad_(True)
    total = 0.0
    for s in obs:
        q = th.stack(
            [
                sum(q_concat(model.critic, k, s[None], a[None]) for k in range(n_critics)) / n_critics
                for a in means + stds * noise
            ]
        )
        total = total + 0.4 * th.logsumexp(q.squeeze(-1) / 0.4, dim=0)
    total.backward()
    th.testing.assert_close(p.means.grad, means.grad, rtol=1e-4, atol=1e-6)
    th.testing.assert_close(p.stds.grad, stds.grad, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("n_critics", [1, 2])
def test_naive_particle_gradient_is_the_plain_q_gradient(n_critics):
    model = make_model(particle_update="naive", policy_kwargs=dict(n_particles=5, n_critics=n_critics))
    model.learn(30)
    obs = model.replay_buffer.sample(4).observations
    p = model.particles
    with th.no_grad():
        p.means.mul_(0.5)
    noise = th.randn(5, 1) * 0.5
    p.zero_grad()
    model.particle_objective(obs, noise=noise)[0].backward()
    expected = th.zeros_like(p.means)
    for s in obs:
        actions = (p.means + p.stds * noise).detach().requires_grad_(True)
        # The mean over the critics, as in the weighted update.
        n_critics = model.policy.n_critics
        q = sum(q_concat(model.critic, k, s[None], a[None]) for a in actions for k in range(n_critics)) / n_critics
        (grad_a,) = th.autograd.grad(q.sum(), actions)
        expected += grad_a
    th.testing.assert_close(p.means.grad, expected, rtol=1e-4, atol=1e-6)


def test_particle_gradient_vanishes_where_the_clip_is_active():
    model = make_model(policy_kwargs=dict(n_particles=3))
    p = model.particles
    with th.no_grad():
        p.means.copy_(th.tensor([[0.95], [0.0], [-0.95]]))
        p.stds.fill_(0.1)
    noise = th.tensor([[1.0], [1.0], [-1.0]])  # particles 0 and 2 land outside [-1, 1]
    p.zero_grad()
    model.particle_objective(th.zeros(4, 1), noise=noise)[0].backward()
    for grad in (p.means.grad, p.stds.grad):
        assert grad[0].item() == 0.0 and grad[2].item() == 0.0
        assert grad[1].item() != 0.0


def test_particle_step_leaves_the_critic_alone():
    model = make_model(particle_update_interval=1)
    model.learn(20)
    before = [w.detach().clone() for w in model.critic.parameters()]
    model.critic.optimizer.zero_grad()
    model._update_particles(model.replay_buffer.sample(5).observations)
    assert all(w.grad is None or not w.grad.any() for w in model.critic.parameters())
    assert all(th.equal(a, b) for a, b in zip(before, model.critic.parameters(), strict=True))


def particle_set(model: SAP) -> list[th.Tensor]:
    """A copy of everything a particle step may change: the online and the target means and stds."""
    p = model.particles
    return [t.detach().clone() for t in (p.means, p.stds, p.target_means, p.target_stds)]


def test_target_particles_are_polyak_averaged_after_each_particle_step():
    tau = 0.25  # far from 0 and 1, so that neither "no update" nor "copy" passes
    model = make_model(tau=tau, particle_update_interval=1, resampling="none", policy_kwargs=dict(n_particles=5))
    model.learn(20)
    p = model.particles
    for _ in range(3):
        _, _, target_means, target_stds = particle_set(model)
        online_means = p.means.detach().clone()
        model.train(gradient_steps=1, batch_size=5)
        assert not th.equal(p.means, online_means)  # the step moved the online set
        # target <- (1 - tau) target + tau online, with the online values *after* the step, element by element.
        for old, online, new in ((target_means, p.means, p.target_means), (target_stds, p.stds, p.target_stds)):
            for i, d in itertools.product(*map(range, old.shape)):
                expected = (1 - tau) * old[i, d].item() + tau * online[i, d].item()
                assert new[i, d].item() == pytest.approx(expected, rel=1e-6, abs=1e-7)


@pytest.mark.parametrize("particle_update", ["weighted", "naive"])
def test_particle_step_ascends_the_objective(particle_update):
    # A small step inside the box, with no resampling: what moves the particles is Adam's first step alone.
    model = first_steps_model(particle_update=particle_update, particle_learning_rate=1e-4, resampling="none", ent_coef=0.3)
    p = model.particles
    with th.no_grad():
        p.stds.clamp_(min=0.01)  # off the std's lower clip, which would cut a step down
    observations = model.replay_buffer.sample(5).observations
    noise = th.randn(model.policy.n_particles, 1)
    objective = model.particle_objective
    model.particle_objective = lambda obs, noise_=None: objective(obs, noise=noise)
    means, stds = p.means.detach().clone(), p.stds.detach().clone()
    before, _ = objective(observations, noise=noise)
    gradients = th.autograd.grad(before, [p.means, p.stds])
    model._update_particles(observations)
    for gradient, old, new in zip(gradients, (means, stds), (p.means, p.stds), strict=True):
        # Along the gradient: ascent, by Adam's first step.
        th.testing.assert_close(
            new.detach() - old,
            -adam_first_step(gradient, p.optimizer.param_groups[0]["lr"], p.optimizer.param_groups[0]["eps"]),
            rtol=1e-3,
            atol=1e-9,
        )
    assert objective(observations, noise=noise)[0] > before


@pytest.mark.parametrize("interval", [1, 3])
def test_particles_change_only_at_multiples_of_the_particle_update_interval(interval: int):
    # The warm-up outlasts the run, so learn() only fills the buffer: the gradient steps below are the first.
    model = make_model(particle_update_interval=interval, learning_starts=1000, resampling="none")
    model.learn(40)
    changed = []
    for _ in range(1, 10):
        before = particle_set(model)
        model.train(gradient_steps=1, batch_size=5)
        changed.append(any(not th.equal(a, b) for a, b in zip(before, particle_set(model), strict=True)))
    assert changed == [step % interval == 0 for step in range(1, 10)]


def test_training_keeps_the_particles_in_their_bounds():
    # A particle learning rate of 1000 throws every Adam step far out of the box and the std range.
    model = make_model(
        particle_learning_rate=1e3, particle_update_interval=1, resampling="none", policy_kwargs=dict(sigma_max=0.05)
    )
    model.learn(60)
    means, stds = model.particles.means.detach(), model.particles.stds.detach()
    assert (stds >= 0).all() and (stds <= 0.05).all()
    assert (means.abs() <= 1).all()
    # The bounds were active, or the test would not show that they hold.
    assert (means.abs() > 0.999).any() and ((stds == 0) | (stds == 0.05)).any()


# --- projection and resampling ---------------------------------------------------------------------


def test_projection_rescales_by_the_infinity_norm():
    rng = np.random.default_rng(1)
    means = rng.uniform(-2.5, 2.5, size=(50, 3))
    means[0] = 0.0
    expected = []
    for row in means:
        norm = max(abs(x) for x in row)
        expected.append([x / norm for x in row] if norm > 1 else list(row))
    got = project_to_box(th.tensor(means))
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12)
    # Direction is kept, unlike a clip.
    assert project_to_box(th.tensor([[2.0, 1.0]])).tolist() == [[1.0, 0.5]]


def reference_sweep(means: np.ndarray, candidates: np.ndarray, d_min: float) -> tuple[np.ndarray, list[bool]]:
    means = means.copy()
    moved = []
    for i in range(len(means)):
        close = any(np.linalg.norm(means[i] - means[j]) < d_min for j in range(len(means)) if j != i)
        if close:
            means[i] = candidates[i]
        moved.append(close)
    return means, moved


@pytest.mark.parametrize("seed", range(5))
def test_random_resampling_matches_the_sweep(seed):
    rng = np.random.default_rng(seed)
    means = rng.uniform(-1, 1, size=(30, 2))
    candidates = rng.uniform(-1, 1, size=(30, 2))
    expected_means, expected_mask = reference_sweep(means, candidates, 0.25)
    got_means, got_mask = sequential_resample(th.tensor(means), th.tensor(candidates), 0.25)
    assert got_mask.tolist() == expected_mask
    assert any(expected_mask) and not all(expected_mask)
    np.testing.assert_array_equal(got_means.numpy(), expected_means)


def test_resample_random_moves_one_of_each_close_pair_and_overwrites_targets():
    model = make_model(policy_kwargs=dict(n_particles=4, sigma_max=0.2))
    p = model.particles
    start = th.tensor([[0.5], [0.52], [-0.5], [-0.9]])
    with th.no_grad():
        p.means.copy_(start)
        p.target_means.fill_(0.0)
        p.target_stds.fill_(0.05)
    th.manual_seed(0)
    n = p.resample_("random", d_min=0.1).item()
    moved = (p.means != start).squeeze(-1).tolist()
    # The first of the close pair moves; once it has moved, the second is no longer crowded.
    assert n == 1 and moved == [True, False, False, False]
    assert p.target_means[0].item() == p.means[0].item() and p.target_stds[0].item() == p.stds[0].item()
    assert 0.0 <= p.stds[0].item() <= 0.2
    assert p.target_means[1:].eq(0.0).all() and p.target_stds[1:].eq(0.05).all()


def test_crowded_mask_drops_one_of_each_pair():
    means = th.tensor([[0.0], [0.05], [0.5], [0.52], [0.54], [-0.8]])
    dropped: list[bool] = []
    for i in range(len(means)):
        kept_others = [j for j in range(len(means)) if j != i and not (j < i and dropped[j])]
        dropped.append(any(abs(means[i] - means[j]).item() < 0.1 for j in kept_others))
    assert dropped == [True, False, True, True, False, False]
    assert crowded_mask(means, 0.1).tolist() == dropped


@pytest.mark.parametrize("bandwidth", [0.5, DPP_BANDWIDTH])
def test_dpp_select_matches_brute_force_determinants(bandwidth):
    rng = np.random.default_rng(4)
    # Points within a few bandwidths of each other, so that the kernel does not vanish and the choice is not a tie.
    kept = rng.uniform(-2 * bandwidth, 2 * bandwidth, size=(6, 2))
    candidates = rng.uniform(-2 * bandwidth, 2 * bandwidth, size=(40, 2))

    def log_det(points):
        sq = ((points[:, None, :] - points[None, :, :]) ** 2).sum(-1)
        return np.linalg.slogdet(np.exp(-sq / bandwidth**2) + DPP_JITTER * np.eye(len(points)))[1]

    chosen, available, expected = kept, list(range(40)), []
    for _ in range(3):
        scores = [log_det(np.vstack([chosen, candidates[j]])) for j in available]
        best = available[int(np.argmax(scores))]
        expected.append(best)
        available.remove(best)
        chosen = np.vstack([chosen, candidates[best]])
    got = dpp_select(th.tensor(kept), th.tensor(candidates), 3, bandwidth=bandwidth)
    assert got.tolist() == expected


def test_resample_dpp_spreads_the_crowded_particles():
    model = make_model(resampling="dpp", policy_kwargs=dict(n_particles=5))
    p = model.particles
    with th.no_grad():
        p.means.copy_(th.tensor([[0.1], [0.11], [0.12], [-0.6], [0.7]]))
    n = p.resample_("dpp", d_min=0.05).item()
    assert n == 2
    assert p.means[[2, 3, 4]].squeeze(-1).tolist() == pytest.approx([0.12, -0.6, 0.7])
    assert (p.means.abs() <= 1).all()


def test_resample_dpp_puts_the_picked_candidates_in_place_of_the_dropped():
    particles = ActionParticles(6, 2, sigma_max=0.2, init_range=0.5)
    start = th.tensor([[0.1, 0.1], [0.12, 0.1], [-0.3, 0.2], [-0.31, 0.21], [0.4, -0.4], [0.0, -0.2]])
    with th.no_grad():
        particles.means.copy_(start)
        particles.target_means.fill_(0.0)
        particles.target_stds.fill_(0.05)
    stds = particles.stds.detach().clone()
    th.manual_seed(5)
    particles.resample_("dpp", d_min=0.05)
    # The reference, with the same draws: 10 uniform candidates in the init box per dropped particle, then fresh stds.
    th.manual_seed(5)
    dropped = th.tensor([True, False, True, False, False, False])  # the first of each close pair
    candidates = th.empty(DPP_CANDIDATES_PER_PARTICLE * 2, 2).uniform_(-0.5, 0.5)
    new_stds = th.empty(6, 2).uniform_(0.0, 0.2)
    picked = candidates[dpp_select(start[~dropped], candidates, 2)]
    expected_means = start.clone()
    expected_means[dropped] = picked
    th.testing.assert_close(particles.means.detach(), expected_means)
    th.testing.assert_close(particles.stds.detach(), th.where(dropped[:, None], new_stds, stds))
    # The re-drawn particles overwrite their target copies; the others keep theirs.
    th.testing.assert_close(particles.target_means[dropped], expected_means[dropped])
    th.testing.assert_close(particles.target_stds[dropped], new_stds[dropped])
    assert particles.target_means[~dropped].eq(0.0).all() and particles.target_stds[~dropped].eq(0.05).all()


# --- factorised Q ------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_critics", [1, 3])
def test_factorised_q_is_the_concatenated_q(n_critics):
    model = make_model(policy_kwargs=dict(n_critics=n_critics, n_particles=9))
    obs = th.randn(13, 1)
    particles = th.rand(9, 1) * 2 - 1
    features = model.critic.extract_features(obs, model.critic.features_extractor)
    got = model.critic.q_particles(features, particles)
    assert got.shape == (n_critics, 13, 9)
    for k, b, i in itertools.product(range(n_critics), range(13), range(9)):
        expected = q_concat(model.critic, k, obs[b : b + 1], particles[i : i + 1]).item()
        assert got[k, b, i].item() == pytest.approx(expected, rel=1e-5, abs=1e-6)
    # forward() on (s, a) pairs is the same function too.
    pairs = model.critic(obs, particles[:1].expand(13, 1))
    for k in range(n_critics):
        th.testing.assert_close(pairs[k].squeeze(-1), got[k, :, 0], rtol=1e-5, atol=1e-6)


def test_particle_diagnostics_against_a_loop():
    """Fig. 1's two panels, and where the means sit in the box, from a plain double loop over the particles."""
    particles = ActionParticles(n_particles=5, action_dim=3, sigma_max=0.1)
    with th.no_grad():
        particles.means.copy_(
            th.tensor([[1.0, 0.2, -0.3], [0.1, -1.0, 0.0], [0.1, -0.95, 0.05], [0.5, 0.5, 0.5], [-0.2, 0.999999, 0.3]])
        )
    d_min = 0.2
    means = particles.means.detach().tolist()
    distances = [[math.dist(a, b) for b in means] for a in means]
    pairs = [(i, j) for i in range(5) for j in range(5) if i != j]
    expected_mean_distance = sum(distances[i][j] for i, j in pairs) / len(pairs)
    expected_close = sum(1 for i, j in pairs if i < j and distances[i][j] < d_min)
    expected_on_bound = sum(1 for mean in means if max(abs(x) for x in mean) >= 1.0 - 1e-5) / 5
    expected_rms = math.sqrt(sum(x * x for mean in means for x in mean) / 15)

    diagnostics = particles.diagnostics(d_min)
    assert diagnostics["particle_mean_distance"].item() == pytest.approx(expected_mean_distance, rel=1e-5)
    assert diagnostics["particle_close_pairs"].item() == expected_close == 1
    assert diagnostics["particle_on_bound"].item() == pytest.approx(expected_on_bound) and expected_on_bound == 0.6
    assert diagnostics["particle_mean_rms"].item() == pytest.approx(expected_rms, rel=1e-5)
    assert diagnostics["sigma_mean"].item() == pytest.approx(particles.stds.detach().mean().item())


# --- d_min="auto" ---------------------------------------------------------------------------------


@pytest.mark.parametrize("n_particles, action_dim", [(8, 6), (8, 2), (8, 3), (16, 1), (64, 6)])
def test_auto_d_min_keeps_the_expected_number_of_close_means(n_particles, action_dim):
    # Reference: uniform means on the box wrapped around (a torus, so no edges), counted by brute force.
    d_min = auto_d_min(n_particles, action_dim)
    assert d_min < 1.0, "the wrapped box holds the ball only for radii below 1"
    generator = th.Generator().manual_seed(0)
    draws = max(200, 256_000 // n_particles**2)
    means = th.rand(draws, n_particles, action_dim, generator=generator, dtype=th.float64) * 2 - 1
    offsets = (means.unsqueeze(1) - means.unsqueeze(2)).abs()
    distances = th.minimum(offsets, 2 - offsets).square().sum(dim=-1).sqrt()
    neighbours = (distances.lt(d_min).sum(dim=-1) - 1).double().mean().item()
    assert neighbours == pytest.approx(AUTO_D_MIN_NEIGHBOURS, rel=0.05)


def test_auto_d_min_is_the_default_on_six_dimensions_and_follows_n_and_d():
    assert auto_d_min(8, 6) == pytest.approx(0.95)
    assert auto_d_min(128, 6) < auto_d_min(64, 6) < auto_d_min(8, 6) < auto_d_min(8, 8)
    assert auto_d_min(8, 2) < auto_d_min(8, 3) < auto_d_min(8, 6)
    assert auto_d_min(1, 6) == 0.0


def test_sap_resolves_d_min_auto_and_keeps_the_rule_on_load(tmp_path, monkeypatch):
    model = SAP("MlpPolicy", "Pendulum-v1", d_min="auto", learning_starts=20, batch_size=16,
                particle_update_interval=5, policy_kwargs=dict(net_arch=[16], n_particles=16))  # fmt: skip
    # It scales with particle_init_range.
    assert model.d_min == "auto" and model.d_min_ == pytest.approx(auto_d_min(16, 1) * model.policy.particle_init_range)
    # The logged count is of the set the re-draw sees, before it: record that set at each re-draw.
    before_redraw = []
    resample = model.particles.resample_

    def recording_resample(method, d_min):
        before_redraw.append(int(model.particles.diagnostics(model.d_min_)["particle_close_pairs"]))
        return resample(method, d_min)

    monkeypatch.setattr(model.particles, "resample_", recording_resample)
    model.learn(60)
    assert before_redraw and model.logger.name_to_value["train/particle_close_pairs"] == before_redraw[-1]
    model.save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip")
    assert loaded.d_min == "auto" and loaded.d_min_ == model.d_min_
    assert SAP.load(tmp_path / "sap.zip", d_min=0.3).d_min_ == 0.3


# --- particle_init_range --------------------------------------------------------------------------


@pytest.mark.parametrize("resampling", ["random", "dpp"])
def test_means_start_and_are_redrawn_inside_the_init_range(resampling):
    th.manual_seed(0)
    particles = ActionParticles(64, 3, sigma_max=0.1, init_range=0.25)
    start = particles.means.detach().clone()
    assert start.abs().max() <= 0.25 and start.abs().max() > 0.2, "uniform in [-0.25, 0.25]^3, not a smaller box"
    # d_min 2 exceeds every distance in the range: all particles but the kept ones are re-drawn.
    assert int(particles.resample_(resampling, d_min=2.0)) > 0
    redrawn = ~th.isclose(particles.means, start).all(dim=-1)
    assert redrawn.any() and particles.means[redrawn].abs().max() <= 0.25


def test_particles_start_uniform_with_their_targets_equal():
    th.manual_seed(0)
    particles = ActionParticles(4000, 2, sigma_max=0.3, init_range=0.5)
    means, stds = particles.means.detach(), particles.stds.detach()
    # Uniform in [-0.5, 0.5] and [0, 0.3]: the range, and the mean and variance within 5 standard errors.
    for values, low, high in ((means, -0.5, 0.5), (stds, 0.0, 0.3)):
        assert values.min() >= low and values.max() <= high
        n, mean, variance = values.numel(), (low + high) / 2, (high - low) ** 2 / 12
        assert abs(values.mean().item() - mean) < 5 * math.sqrt(variance / n)
        assert abs(values.var().item() - variance) < 5 * variance * math.sqrt(0.8 / n)  # var of U's sample variance
    assert th.equal(particles.target_means, means) and th.equal(particles.target_stds, stds)


def test_d_min_auto_scales_with_the_init_range():
    model = SAP("MlpPolicy", "Pendulum-v1", d_min="auto", policy_kwargs=dict(n_particles=16, particle_init_range=0.5))
    assert model.d_min_ == pytest.approx(0.5 * auto_d_min(16, 1))
    assert model.particles.means.abs().max() <= 0.5
    assert SAP("MlpPolicy", "Pendulum-v1", d_min=0.3, policy_kwargs=dict(particle_init_range=0.5)).d_min_ == 0.3
