"""SAP through the SB3 API, in the way SB3's and sb3-contrib's own suites check their algorithms."""

import io
import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import sap_kwargs
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv, IdentityEnv, SimpleMultiObsEnv
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_sap import SAP, ActionParticlePolicy, CnnPolicy, MultiInputPolicy
from sb3_sap.sap.checks import check_action_space
from sb3_sap.sap.particles import ActionParticles

SMALL = dict(
    learning_starts=50, batch_size=16, policy_kwargs=dict(net_arch=[32, 32], n_particles=8), particle_update_interval=5
)


def small_sap(env="Pendulum-v1", **kwargs) -> SAP:
    return SAP("MlpPolicy", env, **sap_kwargs(SMALL, kwargs))


class LastStepEnv(gym.Env):
    """
    Random observations, reward 1 on the last step of an episode and 0 before it, actions in the asymmetric
    box [0, 2]^2. Episodes end after ``ep_length`` steps by termination, or never (``terminate=False``: wrap
    it in a TimeLimit). The actions it received are kept, in the env's own units.
    """

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
    action_space = gym.spaces.Box(0.0, 2.0, (2,), dtype=np.float32)

    def __init__(self, ep_length: int = 5, terminate: bool = True) -> None:
        self.ep_length = ep_length
        self.terminate = terminate
        self.received: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.n_steps = 0
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.received.append(np.array(action))
        self.n_steps += 1
        last = self.n_steps % self.ep_length == 0
        return self.observation_space.sample(), float(last), last and self.terminate, False, {}


def last_step_env(terminate: bool) -> gym.Env:
    """Episodes of 5 steps that end by a termination, or by gymnasium's time limit."""
    return LastStepEnv(terminate=True) if terminate else gym.wrappers.TimeLimit(LastStepEnv(terminate=False), 5)


@pytest.mark.parametrize(
    "particle_update, resampling",
    [("none", "none"), ("naive", "none"), ("naive", "random"), ("weighted", "random"), ("weighted", "dpp")],
)
def test_fig2_variants_train(particle_update: str, resampling: str, monkeypatch: pytest.MonkeyPatch) -> None:
    model = small_sap(particle_update=particle_update, resampling=resampling, d_min=0.3, seed=0)
    particles = model.particles
    names = ("means", "stds", "target_means", "target_stds")
    start = {name: getattr(particles, name).detach().clone() for name in names}
    # How many particles each resampling call re-drew: the set's values alone cannot tell a re-draw from a step.
    n_resampled: list[int] = []
    resample = particles.resample_

    def counting_resample(*args, **kwargs) -> th.Tensor:
        count = resample(*args, **kwargs)
        n_resampled.append(int(count))
        return count

    monkeypatch.setattr(particles, "resample_", counting_resample)
    model.learn(200)
    moved = {name: not th.equal(start[name], getattr(particles, name)) for name in names}
    # Fixed particles (the authors' ablation): neither the set nor its target copy changes.
    assert moved == {name: particle_update != "none" for name in names}
    # 8 means on [-1, 1] are far closer than d_min = 0.3, so every resampling variant has re-drawn some.
    assert (sum(n_resampled) > 0) == (resampling != "none")


def test_float_budget_and_progress_bar():
    model = small_sap()
    model.learn(1.5e2, progress_bar=True)
    assert model.num_timesteps == 150


def test_aliases():
    assert SAP.policy_aliases["MlpPolicy"] is ActionParticlePolicy
    assert SAP.policy_aliases["CnnPolicy"] is CnnPolicy
    assert SAP.policy_aliases["MultiInputPolicy"] is MultiInputPolicy


@pytest.mark.parametrize("train_freq", [4, (1, "episode")])
def test_train_freq(train_freq):
    model = small_sap(train_freq=train_freq, gradient_steps=-1)
    model.learn(420)
    assert model._n_updates > 0


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
def test_multiple_envs(vec_env_cls):
    env = make_vec_env("Pendulum-v1", n_envs=2, vec_env_cls=vec_env_cls, seed=0)
    model = small_sap(env, gradient_steps=-1)
    model.learn(200)
    obs = env.reset()
    for deterministic in (True, False):
        actions, _ = model.predict(obs, deterministic=deterministic)
        assert actions.shape == (2, 1) and np.all(np.abs(actions) <= 2.0)
    env.close()


def test_predict_on_a_batch_and_in_env_bounds():
    model = small_sap(seed=1)
    obs = np.stack([model.observation_space.sample() for _ in range(33)])
    for deterministic in (True, False):
        actions, _ = model.predict(obs, deterministic=deterministic)
        assert actions.shape == (33, 1)
        assert np.all(actions >= -2.0) and np.all(actions <= 2.0)
    # A single observation gives a single action.
    assert model.predict(obs[0], deterministic=True)[0].shape == (1,)


def test_dict_observations():
    env = SimpleMultiObsEnv(random_start=False, discrete_actions=False)
    model = SAP("MultiInputPolicy", env, **SMALL)
    model.learn(120)
    obs, _ = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)


def test_image_observations():
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=1, discrete=False)
    model = SAP("CnnPolicy", env, buffer_size=500, **{**SMALL, "policy_kwargs": dict(net_arch=[16])})
    model.learn(80)
    obs, _ = env.reset()
    assert env.action_space.contains(model.predict(obs, deterministic=False)[0])


@pytest.mark.parametrize("device", ["cpu", "cuda", "auto"])
def test_device(device):
    model = small_sap(device=device)
    model.learn(60)
    expected = "cuda" if device != "cpu" and th.cuda.is_available() else "cpu"
    assert model.device.type == expected and model.particles.means.device.type == expected


def test_callbacks(tmp_path):
    eval_env = gym.make("Pendulum-v1")
    callbacks = [
        EvalCallback(eval_env, eval_freq=100, n_eval_episodes=1, log_path=str(tmp_path)),
        CheckpointCallback(save_freq=100, save_path=str(tmp_path), name_prefix="sap"),
    ]
    small_sap().learn(200, callback=callbacks)
    assert (tmp_path / "evaluations.npz").exists()
    assert (tmp_path / "sap_200_steps.zip").exists()


def test_logger_records_the_paper_diagnostics(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = small_sap(tensorboard_log=str(tmp_path), verbose=0)
    model.learn(400, log_interval=1)
    keys = {
        "train/critic_loss",
        "train/ent_coef",
        "train/q_mean",
        "train/policy_entropy",
        "train/particle_mean_distance",
        "train/particle_close_pairs",
        "train/n_resampled",
        "train/sigma_mean",
        "train/particle_on_bound",
        "train/particle_mean_rms",
    }
    (run_dir,) = list(tmp_path.iterdir())
    events = EventAccumulator(str(run_dir))
    events.Reload()
    assert keys <= set(events.Tags()["scalars"])
    # The values of the paper's diagnostics lie where their definitions put them (8 particles in [-1, 1]).
    bounds = {
        "train/particle_mean_distance": (0.0, 2.0),
        "train/particle_close_pairs": (0, 8 * 7 // 2),
        "train/n_resampled": (0, 8),
        "train/sigma_mean": (0.0, model.policy.sigma_max),
        "train/particle_on_bound": (0.0, 1.0),
        "train/particle_mean_rms": (0.0, 1.0),
    }
    for key, (low, high) in bounds.items():
        values = [event.value for event in events.Scalars(key)]
        assert values and all(low <= value <= high for value in values), (key, values)
    # The last train() call recorded after the last dump, so its values are still pending in the logger.
    pending = model.logger.name_to_value
    assert model._n_updates > 0 and pending["train/n_updates"] == model._n_updates
    assert pending["train/ent_coef"] == pytest.approx(model.policy.ent_coef_tensor.item())


def test_same_seed_same_parameters():
    def run():
        model = small_sap(seed=7, device="cpu")
        model.learn(250)
        return model.get_parameters()["policy"]

    first, second = run(), run()
    assert first.keys() == second.keys()
    for key in first:
        assert th.equal(first[key], second[key]), key


def test_save_load_exact(tmp_path):
    # Trained, with an alpha far from the 1.0 that a fresh model starts from.
    model = small_sap(seed=2, ent_coef="auto_0.05")
    model.learn(250)
    assert model.policy.ent_coef_tensor.item() < 0.2
    obs = np.stack([model.observation_space.sample() for _ in range(20)])
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "sap.zip")

    loaded = SAP.load(tmp_path / "sap.zip", env=model.get_env())
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    for name in ("means", "stds", "target_means", "target_stds"):
        assert th.equal(getattr(model.particles, name), getattr(loaded.particles, name)), name
    for key, value in model.policy.state_dict().items():
        assert th.equal(value, loaded.policy.state_dict()[key]), key
    for name in ("critic", "particles"):
        saved = getattr(model, name).optimizer.state_dict()
        restored = getattr(loaded, name).optimizer.state_dict()
        for index, state in saved["state"].items():
            for key, value in state.items():
                assert th.equal(th.as_tensor(value), th.as_tensor(restored["state"][index][key])), (name, key)
    assert loaded.policy.n_particles == 8 and loaded.d_min == model.d_min and loaded._n_updates == model._n_updates
    assert loaded.policy.ent_coef_tensor.item() == model.policy.ent_coef_tensor.item()
    th.testing.assert_close(loaded.log_ent_coef, model.log_ent_coef)

    # A reloaded model goes on training.
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded.num_timesteps == 350


def test_policy_save_load(tmp_path):
    model = small_sap()
    model.learn(100)
    model.policy.save(tmp_path / "policy.pth")
    policy = ActionParticlePolicy.load(tmp_path / "policy.pth")
    obs = np.stack([model.observation_space.sample() for _ in range(5)])
    np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_replay_buffer_save_load(tmp_path):
    model = small_sap()
    model.learn(150)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = small_sap()
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    assert other.replay_buffer.size() == model.replay_buffer.size() == 150
    for field in ("observations", "actions", "rewards", "next_observations", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(other.replay_buffer, field), getattr(model.replay_buffer, field))


def test_get_set_parameters_and_set_env():
    model = small_sap(seed=0, ent_coef="auto_0.05")
    model.learn(250)
    other = small_sap(seed=1)
    other.set_parameters(model.get_parameters(), exact_match=True)
    obs = np.stack([model.observation_space.sample() for _ in range(10)])
    np.testing.assert_array_equal(other.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    for key, value in model.policy.state_dict().items():
        assert th.equal(value, other.policy.state_dict()[key]), key
    # The transferred alpha (far from 1) is the one that learns on, not the receiver's own log alpha.
    alpha = model.policy.ent_coef_tensor.item()
    assert alpha < 0.2
    other.learn(60)
    assert abs(math.log(other.policy.ent_coef_tensor.item() / alpha)) < 0.5
    model.set_env(make_vec_env("Pendulum-v1", n_envs=1))
    model.learn(60)
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        model.set_env(gym.make("MountainCarContinuous-v0"))


# --- bad input -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(policy_kwargs=dict(n_particles=0)), "n_particles"),
        (dict(policy_kwargs=dict(n_particles=2.5)), "n_particles"),
        (dict(policy_kwargs=dict(n_particles="many")), "n_particles"),
        (dict(d_min="far"), "d_min"),
        (dict(policy_kwargs=dict(sigma_max="wide")), "sigma_max"),
        (dict(ent_coef=0.0), "ent_coef"),
        (dict(ent_coef=-1.0), "ent_coef"),
        (dict(d_min=-0.1), "d_min"),
        (dict(policy_kwargs=dict(sigma_max=0.0)), "sigma_max"),
        (dict(particle_update_interval=0), "particle_update_interval"),
        (dict(particle_update="adam"), "particle_update"),
        (dict(resampling="uniform"), "resampling"),
        (dict(policy_kwargs=dict(n_critics=0)), "n_critics"),
        (dict(warmup_steps=-1), "warmup_steps"),
        (dict(warmup_steps=0.5), "warmup_steps"),
        (dict(policy_kwargs=dict(refine_steps="some")), "refine_steps"),
        (dict(policy_kwargs=dict(refine_step_size=-0.1)), "refine_step_size"),
        (dict(policy_kwargs=dict(particle_init_range=0.0)), "particle_init_range"),
        (dict(policy_kwargs=dict(particle_init_range=1.5)), "particle_init_range"),
        # Fixed particles are never re-drawn: the two settings contradict each other.
        (dict(particle_update="none", resampling="random"), "particle_update='none'.*resampling='random'"),
        (dict(particle_update="none", resampling="dpp"), "particle_update='none'.*resampling='dpp'"),
    ],
)
def test_bad_hyperparameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SAP("MlpPolicy", "Pendulum-v1", **kwargs)


def test_discrete_action_space_is_refused():
    with pytest.raises(ValueError, match="action_space"):
        SAP("MlpPolicy", IdentityEnv(3))


def test_unbounded_action_space_is_refused():
    class Unbounded(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (2,))
        action_space = gym.spaces.Box(-np.inf, np.inf, (2,))

    with pytest.raises(ValueError, match="infinite bounds"):
        SAP("MlpPolicy", Unbounded())


def test_observation_of_the_wrong_shape_is_refused():
    model = small_sap()
    with pytest.raises(ValueError, match="observation shape"):
        model.predict(np.zeros(5, dtype=np.float32))


def test_policy_kwargs_of_the_caller_are_not_changed():
    policy_kwargs = dict(net_arch=[16])
    SAP("MlpPolicy", "Pendulum-v1", policy_kwargs={**policy_kwargs, "n_particles": 4})
    assert policy_kwargs == dict(net_arch=[16])


def test_empty_net_arch_is_refused():
    with pytest.raises(ValueError, match="net_arch"):
        SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[]))


def test_net_arch_in_sacs_form_shapes_the_critic_and_an_actor_entry_is_refused():
    model = SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=dict(qf=[24, 16])))
    assert model.policy.net_arch == [24, 16] and model.critic.state_layers[0].out_features == 24
    for net_arch in (dict(pi=[64], qf=[64]), dict(pi=[64]), [64, "64"], [64, 0]):
        with pytest.raises(ValueError, match="net_arch"):
            SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=net_arch))


def test_q1_forward_is_the_first_critics_q_as_in_sb3():
    model = small_sap(policy_kwargs=dict(n_critics=2))
    observations = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(5)]))
    actions = th.rand(5, 1) * 2 - 1
    q_values = model.critic(observations, actions)
    th.testing.assert_close(model.critic.q1_forward(observations, actions), q_values[0])
    assert not th.allclose(q_values[0], q_values[1])


def test_env_check_accepts_the_test_envs():
    # Keep the suite honest about its own fixtures: SimpleMultiObsEnv and FakeImageEnv are valid envs.
    from stable_baselines3.common.env_checker import check_env

    multi_obs_env, image_env = SimpleMultiObsEnv(discrete_actions=False), FakeImageEnv(discrete=False)
    for env in (multi_obs_env, image_env):
        check_env(env, warn=False)
        # And they are the cases the tests above are about: bounded Box actions, which SAP accepts...
        check_action_space(env.action_space)
    # ...with Dict observations and image observations.
    assert isinstance(multi_obs_env.observation_space, gym.spaces.Dict)
    assert is_image_space(image_env.observation_space)


def test_a_her_model_resumes_from_its_saved_buffer(tmp_path):
    env = BitFlippingEnv(n_bits=4, continuous=True, max_steps=4)
    her = dict(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(n_sampled_goal=2), buffer_size=1000)
    model = SAP("MultiInputPolicy", env, **{**SMALL, **her}, seed=0)
    model.learn(100)
    model.save(tmp_path / "sap.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    # The HER buffer loads back as it was saved, and training goes on from it.
    resumed = SAP.load(tmp_path / "sap.zip", env=env)
    resumed.load_replay_buffer(tmp_path / "buffer.pkl")
    assert isinstance(resumed.replay_buffer, HerReplayBuffer) and resumed.replay_buffer.size() == 100
    for key, values in model.replay_buffer.observations.items():
        np.testing.assert_array_equal(resumed.replay_buffer.observations[key], values)
    resumed.learn(20, reset_num_timesteps=False)
    assert resumed.num_timesteps == 120


# --- warm-up, episode ends, asymmetric bounds -------------------------------------------------------------


def test_warm_up_samples_the_gaussian_of_a_uniformly_picked_particle():
    env = LastStepEnv(ep_length=50)
    model = SAP("MlpPolicy", env, learning_starts=10_000, policy_kwargs=dict(net_arch=[8], n_particles=4), seed=0)
    means = th.tensor([[-0.8, 0.6], [-0.2, -0.9], [0.3, 0.1], [0.9, -0.4]])
    with th.no_grad():
        model.particles.means.copy_(means)
        model.particles.stds.fill_(1e-3)
    n = 1000
    model.learn(n)
    # The env's actions in [0, 2]^2 are the scaled ones in [-1, 1]^2 plus 1.
    actions = th.as_tensor(np.stack(env.received)) - 1.0
    distances, nearest = th.cdist(actions, means).min(dim=1)
    # Each action lies within ten stds of a particle mean: a particle's Gaussian, not a uniform action...
    assert distances.max() < 1e-2
    # ...and the particle is picked uniformly: four binomial standard errors around 1/4.
    frequencies = th.bincount(nearest, minlength=4) / n
    assert th.all((frequencies - 0.25).abs() < 4 * math.sqrt(0.25 * 0.75 / n)), frequencies
    # The replay buffer holds the same actions in the policy's scaled space.
    np.testing.assert_allclose(model.replay_buffer.actions[:n, 0], actions.numpy(), atol=1e-6)


@pytest.mark.parametrize("warmup_steps", [None, 300, 100])
def test_warmup_steps_decide_how_to_explore_and_learning_starts_when_to_learn(warmup_steps, monkeypatch) -> None:
    # learning_starts 200: the authors' setting is a warm-up that outlasts it (300), so that training starts during it.
    model = SAP(
        "MlpPolicy", LastStepEnv(ep_length=50), learning_starts=200, warmup_steps=warmup_steps,
        particle_update_interval=10, policy_kwargs=dict(net_arch=[8], n_particles=4), seed=0,
    )  # fmt: skip
    warm_up_at, updates_at, means_during_warm_up = [], [], []

    def sample_random_particle(n_actions: int) -> th.Tensor:
        warm_up_at.append(model.num_timesteps)
        means_during_warm_up.append(model.particles.means.detach().clone())
        return ActionParticles.sample_random_particle(model.particles, n_actions)

    monkeypatch.setattr(model.particles, "sample_random_particle", sample_random_particle)
    train = model.train

    def counted_train(*args, **kwargs) -> None:
        updates_at.append(model.num_timesteps)
        train(*args, **kwargs)

    monkeypatch.setattr(model, "train", counted_train)
    model.learn(400)
    expected_warm_up = 200 if warmup_steps is None else warmup_steps
    # The uniformly picked particle acts for exactly the warm-up; the softmax policy acts after it...
    assert warm_up_at == list(range(expected_warm_up))
    # ...and the gradient steps start at learning_starts either way (SB3 trains once a step has passed it).
    assert updates_at[0] == 201 and len(updates_at) == 200
    # With the authors' setting the particles move during the warm-up; otherwise nothing learns in it.
    moved = not th.equal(means_during_warm_up[-1], means_during_warm_up[0])
    assert moved == (warmup_steps == 300)
    saved = io.BytesIO()
    model.save(saved)
    saved.seek(0)
    assert SAP.load(saved).warmup_steps == warmup_steps


@pytest.mark.parametrize("loaded", [False, True], ids=["new", "loaded-without-env"])
@pytest.mark.parametrize("terminate", [True, False], ids=["termination", "time-limit"])
def test_a_time_limit_is_bootstrapped_and_a_termination_is_not(terminate: bool, loaded: bool, tmp_path) -> None:
    # The exact target path: the check below compares with a formula to float32 rounding.
    kwargs = dict(learning_starts=1000, gamma=0.9, policy_kwargs=dict(net_arch=[16], n_particles=6))
    kwargs["target_precision"] = "float32"
    model = SAP("MlpPolicy", last_step_env(terminate), **kwargs)
    if loaded:
        # A model loaded without an env builds its replay buffer later, when it is trained (rl-zoo3's enjoy).
        model.save(tmp_path / "sap.zip")
        model = SAP.load(tmp_path / "sap.zip")
        model.set_env(make_vec_env(lambda: last_step_env(terminate)))
    model.learn(50)  # the warm-up only: ten episodes in the buffer
    data = model.replay_buffer.sample(256)
    rewards = data.rewards.squeeze(-1)
    last = rewards == 1.0
    assert last.any() and not last.all()
    noise = th.randn(6, 2)
    alpha = model.policy.ent_coef_tensor
    with th.no_grad():
        target, _ = model.soft_target(data.rewards, data.dones, data.next_observations, model.gamma, noise=noise)
        # The soft value of s' from the critics' plain (s, a) forward, one target particle at a time, each Q the
        # minimum over the critics.
        particles = model.particles
        actions = th.clamp(particles.target_means + particles.target_stds * noise, -1, 1)
        q_values = (
            th.stack([th.cat(model.critic_target(data.next_observations, a.expand(len(rewards), -1)), dim=1) for a in actions])
            .min(dim=-1)
            .values
        )
        value = alpha * th.logsumexp(q_values / alpha, dim=0)
    bootstrapped = rewards + model.gamma * value
    # Only a true termination drops the bootstrap term; a time limit keeps it.
    expected = th.where(last & terminate, rewards, bootstrapped)
    th.testing.assert_close(target.squeeze(-1), expected, rtol=1e-5, atol=1e-5)
    assert (target.squeeze(-1)[last] != 1.0).all() == (not terminate)


def test_predict_with_asymmetric_bounds():
    env = LastStepEnv()
    # The paper's policy, which acts on the means themselves (test_refinement.py refines on top of it).
    model = SAP("MlpPolicy", env, policy_kwargs=dict(net_arch=[16], n_particles=5, n_critics=2, refine_steps=0), seed=0)
    means = th.tensor([[-1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [0.5, -0.25], [0.0, 0.0]])
    with th.no_grad():
        model.particles.means.copy_(means)
        # Wide enough that the stochastic samples reach the bounds and are clipped there.
        model.particles.stds.fill_(0.5)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, size=(64, 3)).astype(np.float32)
    actions, _ = model.predict(obs, deterministic=True)
    with th.no_grad():
        obs_tensor = th.as_tensor(obs)
        # The policy acts on the mean of its critics.
        q_values = th.stack([th.stack(model.critic(obs_tensor, m.expand(64, -1))).mean(dim=0) for m in means], dim=1)
    best = means[q_values.squeeze(-1).argmax(dim=1)]
    # The best mean, unscaled from [-1, 1] to [0, 2]: low + (mu + 1) / 2 * (high - low) = mu + 1.
    np.testing.assert_allclose(actions, best.numpy() + 1.0, rtol=1e-6, atol=1e-6)
    # One particle draw serves a whole batch, so the draws come from separate calls.
    actions = np.concatenate([model.predict(obs, deterministic=False)[0] for _ in range(20)])
    assert actions.shape == (64 * 20, 2)
    assert actions.min() >= 0.0 and actions.max() <= 2.0
    # Samples clipped at the particle set's corners land on the env's bounds, not inside them.
    assert actions.min() == 0.0 and actions.max() == 2.0
