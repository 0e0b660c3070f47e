"""What an SB3 user may count on: every action inside the box, every load route keeps the state, bad input named."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import sap_kwargs
from stable_baselines3.common.envs import FakeImageEnv
from torch import nn

from sb3_sap import SAP
from sb3_sap.export import DeterministicParticleActor

SMALL = dict(learning_starts=20, batch_size=16, policy_kwargs=dict(net_arch=[16], n_particles=4), particle_update_interval=5)


class BoxCheckingEnv(gym.Env):
    """A one-step task that counts the actions it is given outside its action space, as a strict environment refuses."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)

    def __init__(self, low: float = -2.0, high: float = 0.7, dtype: type = np.float32) -> None:
        self.action_space = gym.spaces.Box(low, high, (1,), dtype=dtype)
        self.outside = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.outside += int(not self.action_space.contains(action))
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), float(action[0]), True, False, {}


def set_means(model: SAP, value: float) -> None:
    with th.no_grad():
        model.particles.means.fill_(value)
        model.particles.stds.zero_()


# --- every action inside the box -----------------------------------------------------------------


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("refine_steps", [0, 5])
def test_a_mean_on_the_bound_acts_inside_the_box(dtype, refine_steps):
    # low + (1 + 1) / 2 * (high - low) rounds one step above high for this box, in float32 and in float64.
    env = BoxCheckingEnv(dtype=dtype)
    model = SAP("MlpPolicy", env, **sap_kwargs(SMALL, dict(policy_kwargs=dict(refine_steps=refine_steps))))
    obs = np.stack([env.observation_space.sample() for _ in range(3)])
    for value in (1.0, -1.0):
        set_means(model, value)
        for deterministic in (True, False):
            for batch in (obs[:1], obs):
                actions, _ = model.predict(batch, deterministic=deterministic)
                assert all(env.action_space.contains(action) for action in actions), (value, deterministic, actions)


def test_unscaled_actions_stay_inside_any_box():
    rng = np.random.default_rng(0)
    for _ in range(200):
        low, high = np.sort(rng.uniform(-10, 10, 2)).astype(np.float32)
        env = BoxCheckingEnv(float(low), float(high))
        model = SAP("MlpPolicy", env, **SMALL)
        actions = model.policy.unscale_action(np.array([[-1.0], [1.0]], dtype=np.float32))
        assert all(env.action_space.contains(action) for action in actions), (low, high, actions)


def test_learn_sends_only_actions_inside_the_box():
    env = BoxCheckingEnv()
    # Means drawn in the whole box reach its bounds in the warm-up and after every projection.
    model = SAP("MlpPolicy", env, seed=0, **sap_kwargs(SMALL, dict(policy_kwargs=dict(particle_init_range=1.0))))
    set_means(model, 1.0)
    model.learn(300)
    assert env.outside == 0


def test_the_exported_policy_acts_inside_the_box():
    env = BoxCheckingEnv()
    model = SAP("MlpPolicy", env, **sap_kwargs(SMALL, dict(policy_kwargs=dict(refine_steps=0))))
    set_means(model, 1.0)
    actor = DeterministicParticleActor(model.policy)
    with th.no_grad():
        actions = actor(th.as_tensor(np.stack([env.observation_space.sample() for _ in range(4)]))).numpy()
    assert all(env.action_space.contains(action) for action in actions), actions


# --- every load route keeps the state ------------------------------------------------------------


def test_policy_load_state_dict_keeps_a_learned_alpha():
    source = SAP("MlpPolicy", "Pendulum-v1", **SMALL)
    with th.no_grad():
        source.log_ent_coef.fill_(math.log(0.663))
    source._apply_log_ent_coef()
    model = SAP("MlpPolicy", "Pendulum-v1", **SMALL)
    model.learn(30)
    model.policy.load_state_dict(source.policy.state_dict())
    assert model.policy.ent_coef_tensor.item() == pytest.approx(0.663)
    model.train(gradient_steps=1, batch_size=16)
    # One Adam step of log alpha at the learning rate, from 0.663: not from the alpha the model had before.
    assert model.policy.ent_coef_tensor.item() == pytest.approx(0.663, rel=2e-3)


def test_policy_load_state_dict_keeps_a_fixed_alpha():
    source = SAP("MlpPolicy", "Pendulum-v1", ent_coef=0.663, **SMALL)
    model = SAP("MlpPolicy", "Pendulum-v1", ent_coef=0.1, **SMALL)
    model.policy.load_state_dict(source.policy.state_dict())
    assert model.policy.ent_coef_tensor.item() == pytest.approx(0.1)
    model.learn(30)
    assert model.policy.ent_coef_tensor.item() == pytest.approx(0.1)


def test_policy_load_state_dict_refreshes_the_bfloat16_target():
    # Two hidden layers: the product between them is the one that runs in bfloat16.
    kwargs = sap_kwargs(SMALL, dict(policy_kwargs=dict(net_arch=[16, 16]), target_precision="bfloat16"))
    source = SAP("MlpPolicy", "Pendulum-v1", seed=1, **kwargs)
    model = SAP("MlpPolicy", "Pendulum-v1", seed=2, **kwargs)
    model.policy.load_state_dict(source.policy.state_dict())
    features = th.randn(32, 3)
    particles, _ = model.particles.sample(target=True)
    with th.no_grad():
        exact = model.critic_target.q_particles(features, particles)
    th.testing.assert_close(model.target_evaluator(features, particles), exact, rtol=2e-2, atol=2e-2)


def test_a_policy_setting_changed_on_the_object_is_saved(tmp_path):
    model = SAP("MlpPolicy", "Pendulum-v1", **SMALL)
    model.learn(60)
    model.policy.refine_steps = 0
    obs = np.stack([model.observation_space.sample() for _ in range(5)])
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip")
    assert loaded.policy.refine_steps == 0
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)


# --- acting under any torch mode -----------------------------------------------------------------


@pytest.mark.parametrize("n_obs", [1, 4])
def test_predict_under_inference_mode_with_a_tanh_critic(n_obs):
    model = SAP("MlpPolicy", "Pendulum-v1", **sap_kwargs(SMALL, dict(policy_kwargs=dict(activation_fn=nn.Tanh))))
    obs = np.stack([model.observation_space.sample() for _ in range(n_obs)])
    expected, _ = model.predict(obs, deterministic=True)
    with th.inference_mode():
        actions, _ = model.predict(obs, deterministic=True)
        model.predict(obs, deterministic=False)
    np.testing.assert_array_equal(actions, expected)


# --- bad input, named ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(target_update_interval=0), "target_update_interval"),
        (dict(target_update_interval=1.5), "target_update_interval"),
        (dict(tau=-0.5), "tau"),
        (dict(tau=1.5), "tau"),
        (dict(tau=float("nan")), "tau"),
        (dict(gamma=1.5), "gamma"),
        (dict(gamma=-0.1), "gamma"),
        (dict(ent_coef=float("inf")), "ent_coef"),
        (dict(ent_coef=float("nan")), "ent_coef"),
        (dict(ent_coef=1e-46), "ent_coef"),
        (dict(ent_coef="auto_inf"), "ent_coef"),
        (dict(ent_coef="auto_1e-46"), "ent_coef"),
        (dict(policy_kwargs=dict(sigma_max=float("inf"))), "sigma_max"),
        (dict(policy_kwargs=dict(refine_step_size=float("inf"))), "refine_step_size"),
        (dict(d_min=float("inf")), "d_min"),
        (dict(target_entropy=float("nan")), "target_entropy"),
        (dict(batch_size=0), "batch_size"),
        (dict(learning_starts=-1), "learning_starts"),
        (dict(learning_rate="fast"), "learning_rate"),
        (dict(learning_rate=-1e-3), "learning_rate"),
        (dict(particle_learning_rate="fast"), "particle_learning_rate"),
        (dict(particle_learning_rate=float("nan")), "particle_learning_rate"),
    ],
)
def test_bad_values_are_named_at_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SAP("MlpPolicy", "Pendulum-v1", **kwargs)


def test_bad_values_are_named_at_load(tmp_path):
    SAP("MlpPolicy", "Pendulum-v1", **SMALL).save(tmp_path / "sap.zip")
    with pytest.raises(ValueError, match="tau"):
        SAP.load(tmp_path / "sap.zip", tau=2.0)


@pytest.mark.parametrize("deterministic", [True, False])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_non_finite_observation_to_predict_is_named(deterministic, value):
    model = SAP("MlpPolicy", "Pendulum-v1", **SMALL)
    obs = np.array([[1.0, value, 0.0]], dtype=np.float32)
    with pytest.raises(ValueError, match="observation"):
        model.predict(obs, deterministic=deterministic)


# --- image policies export the environment's own layout -----------------------------------------


def image_model() -> SAP:
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=False)
    return SAP("CnnPolicy", env, buffer_size=100, learning_starts=10, batch_size=4, seed=0, policy_kwargs=dict(n_particles=4))


@pytest.mark.slow
def test_an_image_policy_exports_for_the_environments_images(tmp_path):
    onnxruntime = pytest.importorskip("onnxruntime")
    from sb3_sap.export import export_onnx, export_torchscript

    model = image_model()
    model.learn(20)
    # The environment's own (H, W, C) uint8 images, which predict() takes; SB3 trains on them transposed.
    obs = np.stack([model.get_env().unwrapped.envs[0].observation_space.sample() for _ in range(5)])
    assert obs.shape == (5, 36, 36, 1)
    expected, _ = model.predict(obs, deterministic=True)
    scripted = th.jit.load(str(export_torchscript(model, tmp_path / "sap.pt")))
    np.testing.assert_allclose(scripted(th.as_tensor(obs)).numpy(), expected, atol=1e-5)
    session = onnxruntime.InferenceSession(str(export_onnx(model, tmp_path / "sap.onnx")), providers=["CPUExecutionProvider"])
    np.testing.assert_allclose(session.run(None, {"observation": obs})[0], expected, atol=1e-5)


@pytest.mark.slow
def test_an_image_policy_without_its_env_asks_for_the_layout(tmp_path):
    from sb3_sap.export import export_torchscript

    image_model().save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip")
    with pytest.raises(ValueError, match="channels_last"):
        export_torchscript(loaded, tmp_path / "sap.pt")
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=False)
    obs = np.stack([env.observation_space.sample() for _ in range(3)])
    scripted = th.jit.load(str(export_torchscript(loaded, tmp_path / "sap.pt", channels_last=True)))
    np.testing.assert_allclose(scripted(th.as_tensor(obs)).numpy(), loaded.predict(obs, deterministic=True)[0], atol=1e-5)


def test_a_copied_model_hooks_its_own_policy_and_a_pickled_policy_loads():
    import copy
    import pickle

    model = SAP("MlpPolicy", "Pendulum-v1", **SMALL)
    copied = copy.deepcopy(model)
    with th.no_grad():
        copied.log_ent_coef.fill_(math.log(0.5))
    copied._apply_log_ent_coef()
    model.policy.load_state_dict(copied.policy.state_dict())
    assert model.log_ent_coef.exp().item() == pytest.approx(0.5)
    copied.policy.load_state_dict(SAP("MlpPolicy", "Pendulum-v1", **SMALL).policy.state_dict())
    assert copied.log_ent_coef.exp().item() == pytest.approx(1.0)
    policy = pickle.loads(pickle.dumps(model.policy))
    policy.load_state_dict(model.policy.state_dict())
