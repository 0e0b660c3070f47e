"""Each setting has one home: a value given both as an argument and in policy_kwargs must agree."""

import pytest
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env

from sb3_sap import SAP
from sb3_sap.common.deferred_buffer import DeferredReplayBufferMixin


def test_policy_kwargs_alone_are_honoured():
    # As SAC and TQC users (and rl-zoo3 files) write n_critics.
    model = SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(n_critics=2, n_particles=4, sigma_max=0.2))
    assert (model.n_critics, model.n_particles, model.sigma_max) == (2, 4, 0.2)
    assert len(model.critic.heads) == 2 and model.particles.n_particles == 4 and model.particles.sigma_max == 0.2


def test_arguments_alone_are_honoured_and_defaults_fill_the_rest():
    model = SAP("MlpPolicy", "Pendulum-v1", n_critics=3)
    assert (model.n_critics, model.n_particles, model.sigma_max) == (3, 8, 0.058)
    assert len(model.critic.heads) == 3 and model.particles.n_particles == 8


def test_both_routes_may_agree():
    model = SAP("MlpPolicy", "Pendulum-v1", n_particles=4, policy_kwargs=dict(n_particles=4))
    assert model.particles.n_particles == 4


@pytest.mark.parametrize(
    "arguments, policy_kwargs, name",
    [
        (dict(n_critics=1), dict(n_critics=2), "n_critics"),
        (dict(n_particles=16), dict(n_particles=4), "n_particles"),
        (dict(sigma_max=0.1), dict(sigma_max=0.3), "sigma_max"),
        (dict(particle_init_range=0.5), dict(particle_init_range=1.0), "particle_init_range"),
    ],
)
def test_disagreeing_routes_raise_naming_both(arguments, policy_kwargs, name):
    with pytest.raises(ValueError, match=rf"{name}=.* and policy_kwargs\['{name}'\]=.* disagree"):
        SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=policy_kwargs, **arguments)


@pytest.mark.parametrize(
    "arguments, policy_kwargs, name",
    [
        (dict(), dict(ent_coef=0.5), "ent_coef"),
        (dict(ent_coef="auto"), dict(ent_coef=0.1), "ent_coef"),
        (dict(), dict(particle_learning_rate=0.5), "particle_learning_rate"),
    ],
)
def test_sap_arguments_in_policy_kwargs_are_sent_to_the_argument(arguments, policy_kwargs, name):
    # The argument always has a value (its default where not given), so policy_kwargs can only repeat it; the error
    # names the argument to use, not a value the caller never wrote.
    with pytest.raises(ValueError, match=rf"policy_kwargs\['{name}'\]=.* give it as SAP\({name}=\.\.\.\)"):
        SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=policy_kwargs, **arguments)
    SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(ent_coef=0.5), ent_coef=0.5)


def test_a_model_built_from_policy_kwargs_saves_and_loads(tmp_path):
    model = SAP("MlpPolicy", "Pendulum-v1", learning_starts=10, policy_kwargs=dict(n_critics=2, n_particles=4, net_arch=[16]))
    model.learn(20)
    model.save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip")
    assert (loaded.n_critics, loaded.n_particles) == (2, 4) and len(loaded.critic.heads) == 2


class DeferredSAC(DeferredReplayBufferMixin, SAC):
    """The mixin knows nothing of SAP: any SB3 off-policy algorithm can take it."""


def test_the_deferred_buffer_mixin_serves_any_off_policy_algorithm(tmp_path):
    model = DeferredSAC("MlpPolicy", "Pendulum-v1", buffer_size=3000, learning_starts=10, policy_kwargs=dict(net_arch=[16]))
    assert model.replay_buffer.buffer_size == 3000
    model.learn(20)
    model.save(tmp_path / "sac.zip")
    loaded = DeferredSAC.load(tmp_path / "sac.zip")
    assert loaded.__dict__["_replay_buffer"].buffer_size == 1 and loaded.buffer_size == 3000
    loaded.save_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.buffer_size == 3000
    loaded.set_env(make_vec_env("Pendulum-v1"))
    loaded.learn(20)
    assert loaded.replay_buffer.size() == 20


def test_loading_checks_the_saved_settings_again(tmp_path):
    model = SAP("MlpPolicy", "Pendulum-v1", n_particles=4, particle_update="none", resampling="none")
    # As a model saved before the combination was refused would hold it.
    model.resampling = "random"
    model.save(tmp_path / "old.zip")
    with pytest.raises(ValueError, match=r"particle_update.*resampling|resampling.*particle_update"):
        SAP.load(tmp_path / "old.zip")
