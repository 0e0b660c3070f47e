"""Nothing is lost on a reload or a transfer, and nothing turns NaN silently: alpha's range, odd action shapes, bad data."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import sap_kwargs
from stable_baselines3.common.envs import IdentityEnvBox

from sb3_sap import SAP
from sb3_sap.sap.checks import ENT_COEF_BOUNDS
from sb3_sap.sap.policies import soft_value

SMALL = dict(
    learning_starts=50, batch_size=16, policy_kwargs=dict(net_arch=[32, 32], n_particles=8), particle_update_interval=5
)


def trained(env="Pendulum-v1", steps: int = 400, **kwargs) -> SAP:
    """A model whose alpha has moved far from 1 (it starts at 0.05), with every optimizer in use."""
    model = SAP("MlpPolicy", env, **sap_kwargs(SMALL, {"ent_coef": "auto_0.05", "seed": 0}, kwargs))
    model.learn(steps)
    return model


def exact_target_q(model: SAP, observations: th.Tensor, noise: th.Tensor) -> th.Tensor:
    """The target critic's Q of the target particles, through the float32 reference."""
    with th.no_grad():
        features = model.critic_target.extract_features(observations, model.critic_target.features_extractor)
        actions, _ = model.particles.sample(target=True, noise=noise)
        return model.critic_target.q_particles(features, actions)


def evaluator_q(model: SAP, observations: th.Tensor, noise: th.Tensor) -> th.Tensor:
    """The same Q-values through the soft target's own evaluator (bfloat16 here)."""
    with th.no_grad():
        features = model.critic_target.extract_features(observations, model.critic_target.features_extractor)
        actions, _ = model.particles.sample(target=True, noise=noise)
        return model.target_evaluator(features, actions)


def assert_bf16_close(actual: th.Tensor, expected: th.Tensor) -> None:
    """bfloat16's stated tolerance: within 2% of the spread of Q over states and particles (about 0.1% typically)."""
    tolerance = 0.02 * (expected.amax() - expected.amin()).item()
    error = (actual - expected).abs().max().item()
    assert error <= tolerance, f"max |bf16 - exact| = {error:.4g} > {tolerance:.4g} (2% of Q's spread)"


# --- 1. alpha never collapses ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def collapsing_case() -> tuple[SAP, list[warnings.WarningMessage]]:
    """
    The "Grad" ablation (naive gradient, no resampling) on a 1-D action space, from particles that coincide (one
    mean, stds below float32's resolution at that mean): each gets the same gradient, nothing re-draws them, and they
    stay one action. The softmax's
    entropy is then log N whatever alpha is, above target_entropy = 0.5 log N, so log alpha falls at Adam's full
    rate, here 0.02 a step: past float32's exp underflow (-88) within 4,500 steps.
    """
    model = SAP(
        "MlpPolicy", "Pendulum-v1", particle_update="naive", resampling="none", learning_rate=2e-2,
        learning_starts=100, batch_size=32, policy_kwargs=dict(net_arch=[32, 32], n_particles=8, sigma_max=1e-9), seed=3,
    )  # fmt: skip
    with th.no_grad():
        model.particles.means.fill_(0.3)
        model.particles.update_targets_(1.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(6_000)
    return model, caught


def assert_sane(model: SAP) -> None:
    low, high = ENT_COEF_BOUNDS
    alpha = model.policy.ent_coef_tensor.item()
    assert math.isfinite(alpha) and low * (1 - 1e-6) <= alpha <= high * (1 + 1e-6), alpha
    for name, parameter in model.policy.named_parameters():
        assert th.isfinite(parameter).all(), name
    assert model.particles.means.abs().max() <= 1.0
    data = model.replay_buffer.sample(64)
    with th.no_grad():
        target, _ = model.soft_target(data.rewards, data.dones, data.next_observations, model.gamma)
    assert th.isfinite(target).all()


@pytest.mark.slow
def test_alpha_stays_in_its_range_when_the_target_entropy_cannot_be_reached(collapsing_case):
    model, caught = collapsing_case
    assert_sane(model)
    # It really is the collapsing case: alpha sits on its lower bound, and the logger and a warning say why.
    assert model.policy.ent_coef_tensor.item() == pytest.approx(ENT_COEF_BOUNDS[0], rel=1e-4)
    assert model.logger.name_to_value["train/ent_coef_at_bound"] > 0.5
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert any("cannot reach target_entropy" in message for message in messages), messages


@pytest.mark.slow
def test_alpha_set_far_below_its_range_comes_back_and_nothing_turns_nan(collapsing_case):
    model, _ = collapsing_case
    with th.no_grad():
        model.log_ent_coef.fill_(-90.0)
    model.learn(1_000, reset_num_timesteps=False)
    assert_sane(model)


def test_alpha_is_clamped_from_both_sides():
    model = trained(steps=100)
    for log_alpha, bound in ((-90.0, ENT_COEF_BOUNDS[0]), (90.0, ENT_COEF_BOUNDS[1])):
        with th.no_grad():
            model.log_ent_coef.fill_(log_alpha)
        model.train(gradient_steps=3, batch_size=16)
        # The first step starts from the bound; Adam's few steps after it move log alpha by about 1e-3 each.
        assert model.policy.ent_coef_tensor.item() == pytest.approx(bound, rel=1e-2)


# --- 2. any Box shape -----------------------------------------------------------------------------


class ShapedActionEnv(gym.Env):
    """Actions of any Box shape, with asymmetric bounds; the reward is the negative squared distance to 0.5."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.action_space = gym.spaces.Box(-1.0, 2.0, shape, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.n_steps = 0
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        assert action.shape == self.action_space.shape, action.shape
        self.n_steps += 1
        return self.observation_space.sample(), -float(np.square(action - 0.5).sum()), False, self.n_steps >= 10, {}


@pytest.mark.parametrize("shape", [(2, 2), (1,), (3, 1, 2)])
def test_actions_of_any_box_shape(shape, tmp_path):
    from sb3_sap.export import export_torchscript

    model = SAP("MlpPolicy", ShapedActionEnv(shape), **{**SMALL, "learning_starts": 30, "seed": 0})
    model.learn(80)  # warm-up, then the softmax policy and training
    obs = np.stack([model.observation_space.sample() for _ in range(7)])
    for deterministic in (True, False):
        actions, _ = model.predict(obs, deterministic=deterministic)
        assert actions.shape == (7, *shape)
        assert np.all(actions >= -1.0) and np.all(actions <= 2.0)
    single, _ = model.predict(obs[0], deterministic=True)
    assert single.shape == shape
    model.save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip", env=ShapedActionEnv(shape))
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    loaded.learn(20, reset_num_timesteps=False)
    scripted = th.jit.load(str(export_torchscript(model, tmp_path / "sap.pt")))
    exported = scripted(th.as_tensor(obs)).numpy()
    np.testing.assert_allclose(exported, model.predict(obs, deterministic=True)[0], atol=1e-5)


# --- 3. the bfloat16 target copy after a reload ---------------------------------------------------


def test_bf16_target_equals_the_exact_target_after_load_and_set_parameters(tmp_path):
    model = trained(target_precision="bfloat16")
    observations = model.replay_buffer.sample(64).next_observations
    noise = th.randn(model.policy.n_particles, 1)
    assert_bf16_close(evaluator_q(model, observations, noise), exact_target_q(model, observations, noise))

    model.save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip")
    assert_bf16_close(evaluator_q(loaded, observations, noise), exact_target_q(loaded, observations, noise))

    fresh = SAP("MlpPolicy", "Pendulum-v1", **{**SMALL, "target_precision": "bfloat16", "seed": 5})
    fresh.set_parameters(model.get_parameters())
    assert_bf16_close(evaluator_q(fresh, observations, noise), exact_target_q(model, observations, noise))


def test_the_bf16_check_fails_with_another_networks_weights():
    # The check above can fail: a copy that holds another critic's weights is far outside the tolerance.
    model = trained(target_precision="bfloat16")
    other = SAP("MlpPolicy", "Pendulum-v1", **{**SMALL, "target_precision": "bfloat16", "seed": 5})
    observations = model.replay_buffer.sample(64).next_observations
    noise = th.randn(model.policy.n_particles, 1)
    with th.no_grad():
        for copy, wrong in zip(model.target_evaluator._copies, other.target_evaluator._copies, strict=True):
            copy.copy_(wrong)
    with pytest.raises(AssertionError, match="max"):
        assert_bf16_close(evaluator_q(model, observations, noise), exact_target_q(model, observations, noise))


# --- 4. alpha survives set_parameters and load ----------------------------------------------------


def test_a_transferred_alpha_is_the_one_that_learns_on():
    model = trained()
    alpha = model.policy.ent_coef_tensor.item()
    assert alpha < 0.2, "the model must have an alpha far from 1"
    other = SAP("MlpPolicy", "Pendulum-v1", **{**SMALL, "seed": 1})
    other.set_parameters(model.get_parameters(), exact_match=True)
    assert other.policy.ent_coef_tensor.item() == pytest.approx(alpha)
    assert other.log_ent_coef.exp().item() == pytest.approx(alpha)
    other.learn(100)
    # A few Adam steps of about 1.66e-3 each move log alpha by well under 1.
    assert abs(math.log(other.policy.ent_coef_tensor.item() / alpha)) < 0.5


def test_load_with_a_fixed_ent_coef_fixes_it(tmp_path):
    model = trained()
    model.save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip", env=model.get_env(), ent_coef=0.2)
    assert loaded.ent_coef_optimizer is None and loaded.log_ent_coef is None
    assert loaded.policy.ent_coef_tensor.item() == pytest.approx(0.2)
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded.policy.ent_coef_tensor.item() == pytest.approx(0.2)
    # Saved again, it stays fixed.
    loaded.save(tmp_path / "fixed.zip")
    assert SAP.load(tmp_path / "fixed.zip").policy.ent_coef_tensor.item() == pytest.approx(0.2)


def test_load_of_a_fixed_model_with_auto_learns_from_its_alpha(tmp_path):
    model = SAP("MlpPolicy", "Pendulum-v1", **{**SMALL, "ent_coef": 0.05, "seed": 0})
    model.learn(100)
    model.save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip", env=model.get_env(), ent_coef="auto")
    assert loaded.ent_coef_optimizer is not None
    assert loaded.policy.ent_coef_tensor.item() == pytest.approx(0.05)
    loaded.learn(200, reset_num_timesteps=False)
    alpha = loaded.policy.ent_coef_tensor.item()
    assert alpha != pytest.approx(0.05) and abs(math.log(alpha / 0.05)) < 1.0


# --- 5. non-finite observations ----------------------------------------------------------------------


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_predict_refuses_a_non_finite_observation(value):
    # The argmax over NaN Q-values would still return a particle, as if nothing were wrong.
    model = SAP("MlpPolicy", "Pendulum-v1", **SMALL)
    observation = np.array([0.5, value, 0.0], dtype=np.float32)
    with pytest.raises(ValueError, match=r"predict\(\) got a non-finite observation: \[0.5, (nan|inf), 0.0\]"):
        model.predict(observation, deterministic=True)
    model.predict(np.zeros(3, dtype=np.float32), deterministic=True)


# --- 6. independent noise per row -----------------------------------------------------------------


def test_stochastic_predict_draws_each_row_on_its_own():
    model = SAP("MlpPolicy", "Pendulum-v1", **sap_kwargs(SMALL, {"policy_kwargs": {"n_particles": 4}, "seed": 0}))
    obs = np.repeat(model.observation_space.sample()[None], 64, axis=0)
    actions, _ = model.predict(obs, deterministic=False)
    # With one draw shared by the call there would be at most 4 distinct actions.
    assert len(np.unique(actions, axis=0)) > 32


# --- resuming picks up where it stopped -----------------------------------------------------------


def one_seeded_train(model: SAP, seed: int) -> dict[str, th.Tensor]:
    """Train with fixed draws (replay sampling and particle noise), and return what training moves."""
    np.random.seed(seed)
    th.manual_seed(seed)
    model.train(gradient_steps=12, batch_size=16)
    state = {f"policy.{key}": value.clone() for key, value in model.policy.state_dict().items()}
    state["critic_loss"] = th.tensor(model.logger.name_to_value["train/critic_loss"])
    return state


@pytest.mark.parametrize("route", ["load", "set_parameters"])
def test_resuming_continues_the_run_that_was_saved(route, tmp_path):
    # bfloat16 target, learned alpha far from 1, a particle update and target updates inside the 12 steps.
    model = trained(target_precision="bfloat16", steps=300)
    model.save(tmp_path / "sap.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    if route == "load":
        resumed = SAP.load(tmp_path / "sap.zip", env=model.get_env())
    else:
        resumed = SAP("MlpPolicy", "Pendulum-v1", **{**SMALL, "ent_coef": "auto", "target_precision": "bfloat16", "seed": 9})
        resumed.set_parameters(str(tmp_path / "sap.zip"))
        resumed._n_updates = model._n_updates
        resumed._current_progress_remaining = model._current_progress_remaining
    resumed.load_replay_buffer(tmp_path / "buffer.pkl")
    resumed.set_logger(model.logger)
    expected, actual = one_seeded_train(model, seed=4), one_seeded_train(resumed, seed=4)
    assert expected.keys() == actual.keys()
    for key in expected:
        th.testing.assert_close(actual[key], expected[key], msg=key)
    for copy, source in zip(resumed.target_evaluator._copies, resumed.target_evaluator._sources, strict=True):
        assert th.equal(copy, source.detach().to(th.bfloat16))


def test_soft_target_stays_finite_at_the_alpha_bounds():
    model = trained(steps=100)
    data = model.replay_buffer.sample(32)
    for alpha in ENT_COEF_BOUNDS:
        with th.no_grad():
            model.policy.ent_coef_tensor.fill_(alpha)
            target, q_values = model.soft_target(data.rewards, data.dones, data.next_observations, model.gamma)
        assert th.isfinite(target).all() and th.isfinite(soft_value(q_values * 1e4, alpha)).all()


def test_a_fixed_alpha_is_a_setting_that_set_parameters_keeps():
    # A fixed-alpha model keeps its own alpha under set_parameters: it is a setting, like gamma.
    env = IdentityEnvBox(low=-1.0, high=1.0, ep_length=20)
    model = SAP("MlpPolicy", env, **{**SMALL, "ent_coef": 0.3, "seed": 0})
    other = SAP("MlpPolicy", env, **{**SMALL, "ent_coef": 0.7, "seed": 1})
    other.set_parameters(model.get_parameters())
    assert other.policy.ent_coef_tensor.item() == pytest.approx(0.7)


# --- a stress test of each Fig. 2 variant with a learned alpha -------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "particle_update, resampling", [("none", "none"), ("naive", "none"), ("naive", "random"), ("weighted", "random")]
)
def test_each_fig2_variant_stays_finite_over_a_long_run(particle_update, resampling):
    # 8,000 steps at 12x the default learning rate: Adam moves log alpha by about the learning rate a step, so this
    # lets alpha drift as far as about 100,000 steps at the default would.
    model = SAP(
        "MlpPolicy", "Pendulum-v1", particle_update=particle_update, resampling=resampling, learning_rate=2e-2,
        learning_starts=500, batch_size=16, policy_kwargs=dict(net_arch=[16, 16], n_particles=8), seed=11,
    )  # fmt: skip
    model.learn(8_000)
    assert_sane(model)
    assert model.particles.stds.min() >= 0 and model.particles.stds.max() <= model.policy.sigma_max


class PointMass(gym.Env):
    """A 1-D point mass pushed towards 0 from the same start every episode: its resets draw nothing."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.array([1.0, 0.0])
        return self.state.astype(np.float32), {}

    def step(self, action):
        position, velocity = self.state
        velocity = 0.9 * velocity + 0.1 * float(np.clip(action[0], -1, 1))
        self.state = np.array([position + 0.1 * velocity, velocity])
        return self.state.astype(np.float32), -(position**2), False, False, {}


def test_save_load_and_learn_on_continue_the_run_as_the_same_model_would(tmp_path):
    # learn(k), then save, save_replay_buffer, SAP.load, load_replay_buffer and learn(rest, reset_num_timesteps=False)
    # against the same model going on in memory: the same parameters at the end, alpha, particles and their optimizers,
    # the learning rate schedule (linear over the run) and _n_updates included. k ends an episode, and the RNGs are
    # put back after the load, which draws as it builds the networks: what SB3's save does not hold.
    def env():
        return gym.wrappers.TimeLimit(PointMass(), max_episode_steps=50)

    settings = {**SMALL, "learning_rate": lambda progress: 1e-3 * progress, "particle_update_interval": 7}
    model = SAP("MlpPolicy", env(), **{**settings, "seed": 0})
    model.learn(150)
    model.save(tmp_path / "sap.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    rng = th.get_rng_state(), np.random.get_state()
    model.learn(100, reset_num_timesteps=False)

    resumed = SAP.load(tmp_path / "sap.zip", env=env())
    resumed.load_replay_buffer(tmp_path / "buffer.pkl")
    th.set_rng_state(rng[0])
    np.random.set_state(rng[1])
    resumed.learn(100, reset_num_timesteps=False)

    assert resumed.num_timesteps == model.num_timesteps == 250
    assert resumed._n_updates == model._n_updates == 200
    assert resumed._current_progress_remaining == model._current_progress_remaining
    assert resumed.logger.name_to_value["train/learning_rate"] == model.logger.name_to_value["train/learning_rate"]
    for name, expected in model.policy.state_dict().items():
        th.testing.assert_close(resumed.policy.state_dict()[name], expected, rtol=0, atol=0, msg=name)
    for optimizer in ("critic", "particles"):
        expected = getattr(model, optimizer).optimizer.state_dict()["state"]
        actual = getattr(resumed, optimizer).optimizer.state_dict()["state"]
        for key in expected:
            for name in expected[key]:
                th.testing.assert_close(actual[key][name], expected[key][name], rtol=0, atol=0)
    assert (
        resumed.ent_coef_optimizer.state_dict()["state"][0]["step"]
        == model.ent_coef_optimizer.state_dict()["state"][0]["step"]
    )
