"""Each setting has one home: the policy's settings of the method in policy_kwargs, SAP's own as its arguments."""

import pytest

from sb3_sap import SAP


def test_the_policys_settings_come_from_policy_kwargs():
    # As SAC and TQC users (and rl-zoo3 files) write n_critics.
    model = SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(n_critics=3, n_particles=4, sigma_max=0.2))
    assert (model.policy.n_critics, model.policy.n_particles, model.policy.sigma_max) == (3, 4, 0.2)
    assert len(model.critic.heads) == 3 and model.particles.n_particles == 4 and model.particles.sigma_max == 0.2


def test_the_policys_defaults_fill_the_rest():
    model = SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(n_critics=1))
    assert (model.policy.n_critics, model.policy.n_particles, model.policy.sigma_max) == (1, 8, 0.058)
    assert model.policy.refine_steps == 5 and model.policy.particle_init_range == 0.5


def test_a_policy_setting_as_an_argument_of_sap_is_refused():
    with pytest.raises(TypeError, match="n_particles"):
        SAP("MlpPolicy", "Pendulum-v1", n_particles=4)


@pytest.mark.parametrize(
    "arguments, policy_kwargs, name",
    [
        (dict(), dict(ent_coef=0.5), "ent_coef"),
        (dict(ent_coef="auto"), dict(ent_coef=0.1), "ent_coef"),
        (dict(), dict(particle_learning_rate=0.5), "particle_learning_rate"),
    ],
)
def test_sap_arguments_in_policy_kwargs_are_sent_to_the_argument(arguments, policy_kwargs, name):
    with pytest.raises(ValueError, match=rf"policy_kwargs\['{name}'\]=.* give it as SAP\({name}=\.\.\.\)"):
        SAP("MlpPolicy", "Pendulum-v1", policy_kwargs=policy_kwargs, **arguments)


def test_a_models_own_policy_kwargs_build_another():
    model = SAP("MlpPolicy", "Pendulum-v1", ent_coef=0.5, policy_kwargs=dict(n_particles=4))
    other = SAP("MlpPolicy", "Pendulum-v1", ent_coef=0.5, policy_kwargs=model.policy_kwargs)
    assert other.policy.n_particles == 4 and other.policy.ent_coef_tensor.item() == 0.5


def test_a_model_built_from_policy_kwargs_saves_and_loads(tmp_path):
    model = SAP("MlpPolicy", "Pendulum-v1", learning_starts=10, policy_kwargs=dict(n_critics=2, n_particles=4, net_arch=[16]))
    model.learn(20)
    model.save(tmp_path / "sap.zip")
    loaded = SAP.load(tmp_path / "sap.zip")
    assert (loaded.policy.n_critics, loaded.policy.n_particles) == (2, 4) and len(loaded.critic.heads) == 2


def test_loading_checks_the_saved_settings_again(tmp_path):
    model = SAP("MlpPolicy", "Pendulum-v1", particle_update="none", resampling="none", policy_kwargs=dict(n_particles=4))
    # As a model saved before the combination was refused would hold it.
    model.resampling = "random"
    model.save(tmp_path / "old.zip")
    with pytest.raises(ValueError, match=r"particle_update.*resampling|resampling.*particle_update"):
        SAP.load(tmp_path / "old.zip")
